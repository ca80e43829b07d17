"""Start the ftc-mas graph with launch_ros (ROS 2 Jazzy, colcon-ros-cargo).

    ros2 launch launch/ftc.launch.py scenario:=params/paper.yaml [mode:=realtime period_ms:=10] [respawn:=true]

The same nodes, names, namespaces and parameters as `ftc launch`
(launcher/src/launch.rs, `graph`): the relay /netsim, and for every agent i
(/leader, /follower_i) the nodes agent and observer, plus controller for
followers. In lockstep mode the relay is the step clock, so no launcher
process is needed; `ftc launch` adds the collector that writes
trajectory.csv and summary.json, and exact resume of respawned nodes
(a node respawned by launch_ros starts afresh). In realtime mode the relay
fixes step 0 once every node is READY and publishes it on /ftc/start_time;
the agents wait for it.

This file cannot be run on machines without a ROS 2 install (PyPI has no
ros2launch); it is kept in step with `ftc launch` by tests/tests/launch_file.rs.
"""

import os

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _followers(scenario_path):
    with open(scenario_path) as f:
        doc = yaml.safe_load(f)
    params = doc["/**"]["ros__parameters"]
    return int(params["topology"]["followers"])


def _agent_namespace(i):
    return "/leader" if i == 0 else "/follower_%d" % i


def _graph(context):
    scenario = os.path.abspath(LaunchConfiguration("scenario").perform(context))
    mode = LaunchConfiguration("mode").perform(context)
    period_ms = float(LaunchConfiguration("period_ms").perform(context) or "10")
    respawn = LaunchConfiguration("respawn").perform(context).lower() in ("1", "true", "yes")
    common = ["--ros-args", "--params-file", scenario, "-p", "mode:=%s" % mode, "-p", "period_ms:=%s" % period_ms]
    nodes = [
        Node(package="netsim_node", executable="netsim_node", name="netsim", namespace="/",
             arguments=common, respawn=respawn, output="screen"),
    ]
    for i in range(_followers(scenario) + 1):
        ns = _agent_namespace(i)
        roles = [("agent_node", "agent"), ("observer_node", "observer")]
        if i > 0:
            roles.append(("controller_node", "controller"))
        for package, name in roles:
            nodes.append(Node(
                package=package, executable=package, name=name, namespace=ns,
                arguments=common + ["-p", "agent:=%d" % i],
                respawn=respawn, output="screen"))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", description="scenario file (ROS 2 params format)"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep or realtime"),
        DeclareLaunchArgument("period_ms", default_value="10", description="realtime period"),
        DeclareLaunchArgument("respawn", default_value="false", description="restart nodes that die"),
        OpaqueFunction(function=_graph),
    ])
