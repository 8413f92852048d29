"""The ROS 2 package world_sim (ament_python, built by colcon): this folder is the Python package.

The repo root's pyproject.toml installs the same modules for `pip install -e .`; this file is only
for `colcon build`.  pip's tree holds this file too, as the module world_sim.setup: imported, it does nothing.
"""
from setuptools import setup

if __name__ != "world_sim.setup":          # colcon runs it as a script (runpy, setup.py ...)
    setup(
        name="world_sim",
        version="0.1.0",
        packages=['world_sim'],
        package_dir={'world_sim': '.'},
        package_data={},
        data_files=[
            ("share/ament_index/resource_index/packages", ["resource/world_sim"]),
            ("share/world_sim", ["package.xml"]),
            ("share/world_sim/config", ["../config/world_sim.params.yaml", "../config/fastdds_loopback.xml",
                                         "../config/swarm.rviz", "../config/foxglove_layout.json"]),
        ],
        install_requires=["setuptools"],
        zip_safe=False,
        maintainer="coverage",
        maintainer_email="coverage@example.com",
        description="The coverage world",
        license="Apache-2.0",
        entry_points={"console_scripts": [
            "world_sim = world_sim.node:entry",
            "recorder = world_sim.recorder_node:entry",
            "standin_driver = world_sim.standin_node:entry",
            "bag_recorder = world_sim.bag_node:entry",
        ]},
    )
