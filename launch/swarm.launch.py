"""The whole swarm under ``ros2 launch`` (a full ROS 2 Jazzy install, ``launch_ros``):

    ros2 launch launch/swarm.launch.py robots:=8 steps:=100 controller:=dcvt formulation:=fair out:=runs/swarm

The same processes, node names, namespaces (robot_<i>), params files and FastDDS loopback profile as
``scripts/launch_swarm.py`` for the same options: both come from ``scripts.swarm.spec.resolve`` and
``scripts.swarm.launch_description.describe``.  The launch arguments are the launcher's flags
(``--external 1,3`` is ``external:=1,3``, a switch is ``realtime:=true``), checked the same way; at
launch the run folder gets config.toml and params/<process>.yaml as the launcher writes them.
``dds_profile:=none`` keeps the shell's DDS settings (no loopback profile, no LOCALHOST);
``ROS_DOMAIN_ID`` is the shell's.  What only the launcher does: claim a free domain and check it is
empty, --spawn fork, --respawn, the progress bar, the summary and plot, stopping every PID at the end.

``launch``/``launch_ros`` are imported only inside the functions: the repo never imports this file.
"""


def _setup(context, *args, **kwargs):
    from launch.actions import SetEnvironmentVariable
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from scripts.swarm.launch_description import describe, launch_arguments, spec_from_launch_arguments
    from scripts.swarm.spec import prepare_out, resolve

    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in launch_arguments()}
    r = resolve(spec_from_launch_arguments(values))   # every option and file checked, as the launcher does
    swarm = describe(r, values["dds_profile"])
    prepare_out(r)                                     # config.toml and params/<process>.yaml
    actions = [SetEnvironmentVariable(k, v) for k, v in swarm.environment.items()]
    for n in swarm.nodes:
        kwargs = dict(package=n.package, executable=n.executable, name=n.name, arguments=n.arguments,
                      additional_env=n.env)
        if n.namespace:
            kwargs["namespace"] = n.namespace
        if n.ros_parameters():
            kwargs["parameters"] = n.ros_parameters()
        actions.append(Node(**kwargs))
    return actions


def generate_launch_description():
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    from scripts.swarm.launch_description import launch_arguments

    declared = [DeclareLaunchArgument(name, description=text, **({} if default is None else
                                                                  {"default_value": default}))
                for name, default, text in launch_arguments()]
    return LaunchDescription(declared + [OpaqueFunction(function=_setup)])
