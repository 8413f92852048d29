"""One robot's node on the robot's own computer (a full ROS 2 Jazzy install, ``launch_ros``):

    ros2 launch launch/robot.launch.py robot_id:=3 params_file:=robot_3.yaml
    ros2 launch launch/robot.launch.py robot_id:=3 config:=run.toml controller:=dcvt

The node ``robot_node`` in namespace robot_<i> (package robot_node, executable robot_node: the
colcon-built ``lib/robot_node/robot_node``), as the launcher starts robot_<i>: ``params_file`` (e.g. the
swarm host's ``OUT/params/robot_<i>.yaml``) gives its parameters, ``config`` the config defaults
(``--config``), and ``controller``, ``model``, ``run_dir`` override the file. ``external:=true``
(default: a real robot) puts robot_id into ``runtime.external_robots``: the pose comes from the robot's
driver (docs/ros_stack.md, "Real robots"). The DDS environment is the launcher's loopback profile unless
``dds_profile:=none`` (a robot that talks to the swarm across hosts) or another profile path. Overridden
parameters are written to a params file in a temporary folder. ``launch``/``launch_ros`` are imported
only inside the functions. It runs from the repo checkout with the repo pip-installed (it reads the
launch spec of ``scripts/swarm``, which no ROS package installs); without it, ``ros2 run robot_node
robot_node --ros-args --params-file robot_3.yaml``.
"""

ARGUMENTS = (("robot_id", None, "robot index i (namespace robot_<i>)"),
             ("params_file", "", "params file of this robot ('' = none)"),
             ("config", "", "TOML config for the parameters' defaults ('' = the schema's)"),
             ("controller", "", "lpac or dcvt ('' = the params file's, else dcvt)"),
             ("model", "", "LPAC checkpoint ('' = the params file's, else the shipped one)"),
             ("run_dir", "", "folder for the per-step trace ('' = the params file's, else none)"),
             ("external", "true", "true: the pose comes from the robot's driver (runtime.external_robots)"),
             ("dds_profile", "", "'' = the repo's loopback profile and LOCALHOST, 'none' = neither, else a path"))


def _setup(context, *args, **kwargs):
    import tempfile

    from launch.actions import SetEnvironmentVariable
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from scripts.swarm.launch_description import (LaunchError, dds_environment, read_params_file,
                                                  parse_bool, robot_node_launch, write_params)

    v = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    try:
        robot_id = int(v["robot_id"])
    except ValueError:
        raise LaunchError(f"robot_id: an integer, got {v['robot_id']!r}") from None
    params = read_params_file(v["params_file"]) if v["params_file"] else {}
    node = robot_node_launch(robot_id, v["params_file"], v["config"], v["controller"], v["model"], v["run_dir"],
                             parse_bool("external", v["external"]), params)
    files = node.ros_parameters()
    if node.params_file is None and node.parameters:
        files = [write_params(node, tempfile.mkdtemp(prefix=f"coverage_robot_{robot_id}_"))]
    actions = [SetEnvironmentVariable(k, val) for k, val in dds_environment(v["dds_profile"]).items()]
    return actions + [Node(package=node.package, executable=node.executable, name=node.name, namespace=node.namespace,
                           parameters=files, arguments=node.arguments, additional_env=node.env)]


def generate_launch_description():
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    declared = [DeclareLaunchArgument(name, description=text, **({} if default is None else
                                                                  {"default_value": default}))
                for name, default, text in ARGUMENTS]
    return LaunchDescription(declared + [OpaqueFunction(function=_setup)])
