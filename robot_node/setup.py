"""The ROS 2 package robot_node (ament_python, built by colcon): this folder is the Python package.

The repo root's pyproject.toml installs the same modules for `pip install -e .`; this file is only
for `colcon build`.  pip's tree holds this file too, as the module robot_node.setup: imported, it does nothing.
"""
from setuptools import setup

if __name__ != "robot_node.setup":          # colcon runs it as a script (runpy, setup.py ...)
    setup(
        name="robot_node",
        version="0.1.0",
        packages=['robot_node', 'robot_node.models'],
        package_dir={'robot_node': '.', 'robot_node.models': 'models'},
        package_data={'robot_node.models': ['*.pt', '*.md', '*.csv']},
        data_files=[
            ("share/ament_index/resource_index/packages", ["resource/robot_node"]),
            ("share/robot_node", ["package.xml"]),
            ("share/robot_node/config", ["../config/robot_node.params.yaml"]),
        ],
        install_requires=["setuptools"],
        zip_safe=False,
        maintainer="coverage",
        maintainer_email="coverage@example.com",
        description="One robot's coverage node",
        license="Apache-2.0",
        entry_points={"console_scripts": [
            "robot_node = robot_node.node:entry",
        ]},
    )
