#!/usr/bin/env python3
"""Checks the ROS 2 Jazzy Python environment of scripts/ros2-jazzy-env.sh.

    eval "$(scripts/ros2-jazzy-env.sh)"
    python3 tests/python/ros2_env_check.py [--msg-dir DIR] [--timeout S]

1. rclpy imports, and its RMW is rmw_fastrtps_cpp (RMW_IMPLEMENTATION).
2. ftc_msgs.msg has every type of msgs/msg/*.msg, and each type's
   get_fields_and_field_types() and constants equal what its .msg file
   declares (the .msg files are parsed here, independently of rosidl).
3. The standard definitions the Rust side copies (msgs/deps/<pkg>/msg/*.msg)
   equal the installed Jazzy packages' types.
4. An ftc_msgs/AgentOutput makes a publish/subscribe round trip through DDS
   inside this process, in domain ROS_DOMAIN_ID (default 77).

Exit status 0 when all pass (one line per check), 1 on the first failure
with a message saying what differs, 2 on bad usage.
"""

import argparse
import importlib
import math
import os
import re
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

EXPECTED_TYPES = [
    "AgentOutput", "AgentState", "Estimate", "TriggerPacket", "TriggerStatus",
    "ControlSequence", "PacketDelivery", "ControlDelivery", "LinkStats",
    "LinkStatsArray", "StepDone", "FaultCommand",
]

# .msg primitive type -> the name rosidl's get_fields_and_field_types() uses.
PRIMITIVES = {
    "bool": "boolean", "byte": "octet", "char": "uint8",
    "float32": "float", "float64": "double",
    "int8": "int8", "uint8": "uint8", "int16": "int16", "uint16": "uint16",
    "int32": "int32", "uint32": "uint32", "int64": "int64", "uint64": "uint64",
    "string": "string", "wstring": "wstring",
}
INTEGER_TYPES = {"byte", "char", "int8", "uint8", "int16", "uint16", "int32",
                 "uint32", "int64", "uint64"}


class CheckError(Exception):
    pass


def fail(msg):
    raise CheckError(msg)


def introspection_type(msg_type, pkg):
    """The get_fields_and_field_types() spelling of a .msg field type."""
    m = re.fullmatch(r"([^\[\]]+?)(\[(<=)?(\d*)\])?", msg_type)
    if not m:
        fail(f"cannot parse field type {msg_type!r}")
    base, arr, bounded, size = m.group(1), m.group(2), m.group(3), m.group(4)
    sm = re.fullmatch(r"(w?string)<=(\d+)", base)
    if sm:
        b = f"{sm.group(1)}<{sm.group(2)}>"
    elif base in PRIMITIVES:
        b = PRIMITIVES[base]
    elif "/" in base:
        parts = base.split("/")
        b = f"{parts[0]}/{parts[-1]}"  # pkg/Type or pkg/msg/Type
    else:
        b = f"{pkg}/{base}"
    if arr is None:
        return b
    if bounded:
        return f"sequence<{b}, {size}>"
    if size == "":
        return f"sequence<{b}>"
    return f"{b}[{size}]"


def parse_msg(path, pkg):
    """Fields (name -> introspection type, in order) and constants of a .msg."""
    fields, constants = {}, {}
    with open(path, encoding="utf-8") as f:
        for lineno, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            cm = re.fullmatch(r"(\S+)\s+([A-Za-z][A-Za-z0-9_]*)\s*=\s*(.*)", line)
            if cm:
                ty, name, value = cm.groups()
                if ty not in ("string", "wstring"):
                    value = value.split("#", 1)[0].strip()
                constants[name] = (ty, value)
                continue
            line = line.split("#", 1)[0].strip()  # no string defaults here
            parts = line.split(None, 2)
            if len(parts) < 2:
                fail(f"{path}:{lineno}: cannot parse {raw.rstrip()!r}")
            ty, name = parts[0], parts[1]
            if name in fields:
                fail(f"{path}:{lineno}: field {name} declared twice")
            fields[name] = introspection_type(ty, pkg)
    return fields, constants


def constant_value(ty, text):
    if ty in INTEGER_TYPES:
        return int(text, 0)
    if ty in ("float32", "float64"):
        return float(text)
    if ty == "bool":
        return text.strip().lower() in ("true", "1")
    if ty in ("string", "wstring"):
        t = text.strip()
        if len(t) >= 2 and t[0] == t[-1] and t[0] in "'\"":
            t = t[1:-1]
        return t
    fail(f"constant of unsupported type {ty}")


def check_type(pkg, name, path):
    """Compares pkg.msg.<name> with the .msg file at path."""
    try:
        mod = importlib.import_module(f"{pkg}.msg")
    except ImportError as e:
        fail(f"cannot import {pkg}.msg: {e}")
    cls = getattr(mod, name, None)
    if cls is None:
        fail(f"{pkg}.msg has no type {name} (declared by {path})")
    want_fields, want_consts = parse_msg(path, pkg)
    got = cls.get_fields_and_field_types()
    if list(got.items()) != list(want_fields.items()):
        lines = [f"{pkg}/msg/{name}: fields differ from {os.path.relpath(path, REPO)}"]
        names = list(dict.fromkeys(list(want_fields) + list(got)))
        for n in names:
            w, g = want_fields.get(n, "<absent>"), got.get(n, "<absent>")
            mark = "  " if w == g else "!="
            lines.append(f"    {mark} {n}: .msg {w}, python {g}")
        if list(got) != list(want_fields) and set(got) == set(want_fields):
            lines.append(f"    field order: .msg {list(want_fields)}, python {list(got)}")
        fail("\n".join(lines))
    for cname, (cty, ctext) in want_consts.items():
        if not hasattr(cls, cname):
            fail(f"{pkg}/msg/{name}: constant {cname} of the .msg is missing")
        want = constant_value(cty, ctext)
        g = getattr(cls, cname)
        if isinstance(g, bytes) and len(g) == 1:  # byte constants are bytes
            g = g[0]
        if g != want:
            fail(f"{pkg}/msg/{name}: constant {cname} = {g!r}, the .msg says {want!r}")
    # Instantiating checks the C typesupport is loadable too.
    cls()
    return cls, len(want_fields), len(want_consts)


def check_rclpy():
    try:
        import rclpy  # noqa: F401
        import rclpy.serialization  # noqa: F401
    except ImportError as e:
        fail(f"cannot import rclpy: {e} (did you eval \"$(scripts/ros2-jazzy-env.sh)\"?)")
    try:
        from importlib.metadata import version
        ver = version("ros-rclpy")
    except Exception:  # a system install has no wheel metadata
        ver = "?"
    rmw = rclpy.get_rmw_implementation_identifier()
    want = os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if rmw != want:
        fail(f"rclpy uses {rmw}, RMW_IMPLEMENTATION asks for {want}")
    if rmw != "rmw_fastrtps_cpp":
        print(f"note: RMW is {rmw}, not rmw_fastrtps_cpp", file=sys.stderr)
    print(f"ok   rclpy {ver} from {os.path.dirname(rclpy.__file__)}, rmw {rmw}, "
          f"ROS_DISTRO={os.environ.get('ROS_DISTRO', '?')}")


def check_msgs(msg_dir):
    files = sorted(f for f in os.listdir(msg_dir) if f.endswith(".msg"))
    names = [f[:-4] for f in files]
    missing = [n for n in EXPECTED_TYPES if n not in names]
    if missing:
        fail(f"{msg_dir} has no .msg for {missing}")
    for f in files:
        _, nf, nc = check_type("ftc_msgs", f[:-4], os.path.join(msg_dir, f))
        extra = f", {nc} constant(s)" if nc else ""
        print(f"ok   ftc_msgs/msg/{f[:-4]}: {nf} fields{extra} as in msg/{f}")
    extra = sorted(set(names) - set(EXPECTED_TYPES))
    if extra:
        print(f"note: types not in this script's list (checked all the same): {extra}")


def check_deps(deps_dir):
    if not os.path.isdir(deps_dir):
        print(f"skip {deps_dir}: absent")
        return
    for pkg in sorted(os.listdir(deps_dir)):
        mdir = os.path.join(deps_dir, pkg, "msg")
        if not os.path.isdir(mdir):
            continue
        for f in sorted(os.listdir(mdir)):
            if f.endswith(".msg"):
                _, nf, _ = check_type(pkg, f[:-4], os.path.join(mdir, f))
                print(f"ok   {pkg}/msg/{f[:-4]}: {nf} fields as in deps/{pkg}/msg/{f}")


def same_value(a, b):
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def check_pubsub(domain_id, timeout):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy
    from ftc_msgs.msg import AgentOutput

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = rclpy.create_node("ftc_ros2_env_check", context=ctx)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST,
                         durability=DurabilityPolicy.VOLATILE)
        topic = f"/ftc_env_check_{os.getpid()}/agent_output"
        got = []
        node.create_subscription(AgentOutput, topic, got.append, qos)
        pub = node.create_publisher(AgentOutput, topic, qos)
        msg = AgentOutput()
        msg.header.stamp.sec = 12
        msg.header.stamp.nanosec = 345000000
        msg.header.frame_id = "follower_1"
        msg.step = 2**64 - 2
        msg.y = [1.0 / 3.0, -0.0, 1e-310, 6.02e23]
        msg.u = [-2.5]
        msg.control_stamp = -1
        msg.control_index = -(2**31)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        t0 = time.monotonic()
        deadline = t0 + timeout
        last_pub = 0.0
        while not got and time.monotonic() < deadline:
            now = time.monotonic()
            if now - last_pub > 0.2:  # until discovery has matched the pair
                pub.publish(msg)
                last_pub = now
            ex.spin_once(timeout_sec=0.05)
        if not got:
            fail(f"no AgentOutput came back on {topic} within {timeout} s "
                 f"(domain {domain_id}; publisher matched {pub.get_subscription_count()} "
                 f"subscription(s))")
        r = got[0]
        checks = [
            ("header.stamp.sec", r.header.stamp.sec, msg.header.stamp.sec),
            ("header.stamp.nanosec", r.header.stamp.nanosec, msg.header.stamp.nanosec),
            ("header.frame_id", r.header.frame_id, msg.header.frame_id),
            ("step", r.step, msg.step),
            ("control_stamp", r.control_stamp, msg.control_stamp),
            ("control_index", r.control_index, msg.control_index),
        ]
        for name, a, b in checks:
            if a != b:
                fail(f"round trip changed {name}: sent {b!r}, got {a!r}")
        for name in ("y", "u"):
            a, b = list(getattr(r, name)), list(getattr(msg, name))
            if len(a) != len(b) or not all(
                    same_value(x, y) and math.copysign(1, x) == math.copysign(1, y)
                    for x, y in zip(a, b)):
                fail(f"round trip changed {name}: sent {b!r}, got {a!r}")
        print(f"ok   ftc_msgs/msg/AgentOutput publish/subscribe round trip on {topic}, "
              f"domain {domain_id}, {1000 * (time.monotonic() - t0):.0f} ms")
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--msg-dir", default=os.path.join(REPO, "msgs", "msg"))
    ap.add_argument("--deps-dir", default=os.path.join(REPO, "msgs", "deps"))
    ap.add_argument("--timeout", type=float, default=15.0,
                    help="seconds to wait for the round trip (default 15)")
    args = ap.parse_args()
    dom = os.environ.get("ROS_DOMAIN_ID", "77")
    try:
        domain_id = int(dom)
    except ValueError:
        print(f"FAIL ROS_DOMAIN_ID={dom!r} is not an integer", file=sys.stderr)
        return 2
    if not 0 <= domain_id <= 232:  # Fast DDS's port formula overflows above
        print(f"FAIL ROS_DOMAIN_ID={domain_id} is outside 0..232", file=sys.stderr)
        return 2
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    if not os.path.isdir(args.msg_dir):
        print(f"FAIL no message directory {args.msg_dir}", file=sys.stderr)
        return 2
    try:
        check_rclpy()
        check_msgs(args.msg_dir)
        check_deps(args.deps_dir)
        check_pubsub(domain_id, args.timeout)
    except CheckError as e:
        print(f"FAIL {e}", file=sys.stderr)
        return 1
    except Exception as e:  # rclpy/rmw errors: say so in one line, not a traceback
        print(f"FAIL unexpected {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    print("ros2 env check: all passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
