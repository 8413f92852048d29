"""The ROS 2 package dual_coordinator (ament_python, built by colcon): this folder is the Python package.

The repo root's pyproject.toml installs the same modules for `pip install -e .`; this file is only
for `colcon build`.  pip's tree holds this file too, as the module dual_coordinator.setup: imported, it does nothing.
"""
from setuptools import setup

if __name__ != "dual_coordinator.setup":          # colcon runs it as a script (runpy, setup.py ...)
    setup(
        name="dual_coordinator",
        version="0.1.0",
        packages=['dual_coordinator'],
        package_dir={'dual_coordinator': '.'},
        package_data={},
        data_files=[
            ("share/ament_index/resource_index/packages", ["resource/dual_coordinator"]),
            ("share/dual_coordinator", ["package.xml"]),
            ("share/dual_coordinator/config", ["../config/dual_coordinator.params.yaml"]),
        ],
        install_requires=["setuptools"],
        zip_safe=False,
        maintainer="coverage",
        maintainer_email="coverage@example.com",
        description="Primal-dual re-weighting of the importance fields (fair and constrained coverage)",
        license="Apache-2.0",
        entry_points={"console_scripts": [
            "dual_coordinator = dual_coordinator.node:entry",
        ]},
    )
