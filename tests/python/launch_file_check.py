#!/usr/bin/env python3
"""Runs launch/ftc.launch.py against stand-ins for `launch` and `launch_ros`
(which are not on PyPI) and prints the graph it would start, as JSON:
[{"fqn", "binary", "args"}], the same shape as `ftc launch --dry-run`.

usage: launch_file_check.py SCENARIO [MODE] [PERIOD_MS]
"""

import importlib.util
import json
import sys
import types


class _Config:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


class _Node:
    def __init__(self, package, executable, name, namespace, arguments, respawn=False, output=None):
        self.package, self.executable, self.name, self.namespace = package, executable, name, namespace
        self.arguments = list(arguments)


def _stub_modules():
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda entities: entities
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = lambda name, default_value=None, description=None: ("arg", name, default_value)
    actions.OpaqueFunction = lambda function: ("fn", function)
    subs = types.ModuleType("launch.substitutions")
    subs.LaunchConfiguration = _Config
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Node
    for name, mod in [("launch", launch), ("launch.actions", actions), ("launch.substitutions", subs),
                      ("launch_ros", launch_ros), ("launch_ros.actions", ros_actions)]:
        sys.modules[name] = mod


def main(argv):
    scenario = argv[1]
    mode = argv[2] if len(argv) > 2 else "lockstep"
    period = argv[3] if len(argv) > 3 else "10"
    _stub_modules()
    spec = importlib.util.spec_from_file_location("ftc_launch", sys.path[0] + "/../../launch/ftc.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    entities = mod.generate_launch_description()
    context = {"respawn": "false", "mode": mode, "period_ms": period, "scenario": scenario}
    for e in entities:
        if e[0] == "arg" and e[1] not in context:
            context[e[1]] = e[2]
    fn = [e[1] for e in entities if e[0] == "fn"][0]
    out = []
    for n in fn(context):
        fqn = ("/" + n.name) if n.namespace == "/" else "%s/%s" % (n.namespace, n.name)
        # launch_ros appends the name and namespace remappings itself.
        args = n.arguments + ["--ros-args", "-r", "__node:=%s" % n.name, "-r", "__ns:=%s" % n.namespace]
        out.append({"fqn": fqn, "binary": n.executable, "package": n.package, "args": args})
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv)
