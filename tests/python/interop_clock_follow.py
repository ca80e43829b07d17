#!/usr/bin/env python3
"""Sim-time probe (suite -> rclpy): an rclpy node with use_sim_time=True
follows the /clock the suite's relay publishes during a lockstep run.

    interop_clock_follow.py --scenario params/paper.yaml --fqn /interop_sim_time \
        --up FILE --result FILE

Run with `ftc launch ... --expect-node /interop_sim_time`; stop with SIGTERM
after the launch exits. After every callback the probe samples
node.get_clock().now(): each value must be k * sample_time for a step k the
probe also received on /clock (and a step of the run), never a wall-clock
time, non-decreasing, and finally the run's last step.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from rclpy.clock import ClockType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from ftc_msgs.msg import AgentState, StepDone  # noqa: E402


def main():
    ap = ic.probe_parser(fqn="/interop_sim_time")
    a = ap.parse_args()
    sc = ic.load_scenario(a.scenario)
    steps = int(sc["steps"])
    sns = ic.sample_ns(sc)

    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn, parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    act = ic.Activity()
    clocks, leader = [], set()
    member = ic.Member(node, a.fqn, announce=False)

    def on_clock(m):
        act.hit()
        clocks.append(ic.stamp_ns(m.clock))

    def on_closed(m):
        act.hit()
        member.step(m.step)

    def on_state(m):
        act.hit()
        leader.add(m.step)
    s1 = node.create_subscription(Clock, "/clock", on_clock, ic.DEEP)
    s2 = node.create_subscription(StepDone, "/ftc/step_closed", on_closed, ic.DEEP)
    s3 = node.create_subscription(AgentState, "/leader/state", on_state, ic.DEEP)
    clk = node.get_clock()
    samples = [clk.now().nanoseconds]
    ic.touch(a.up)
    unmatched = ic.wait_matched(ex, [(s1, 1, "/clock"), (s2, 1, "/ftc/step_closed"),
                                     (s3, 1, "/leader/state")], 60, stop)
    member.start()
    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
        t = clk.now().nanoseconds
        if t != samples[-1]:
            samples.append(t)
    member.stop()
    ic.drain(ex, act, idle=1.0, limit=30)
    samples.append(clk.now().nanoseconds)

    c = ic.Checks("interop_clock_follow")
    c.check(not unmatched, "subscriptions matched before READY", f"{unmatched}")
    c.check(clk.clock_type == ClockType.ROS_TIME and clk.ros_time_is_active,
            "the node's clock is ROS time with sim time active (use_sim_time=True)",
            f"{clk.clock_type}, active {clk.ros_time_is_active}")
    c.check(samples[0] == 0, "before any /clock, now() is 0 (not the wall clock)", f"{samples[0]}")
    got = set(clocks)
    seen = [t for t in samples if t != 0]
    not_clock = [t for t in seen if t not in got]
    not_step = [t for t in seen if t % sns != 0 or not (0 <= t // sns < steps)
                or t // sns not in leader]
    c.check(len(set(seen)) >= 50,
            "now() took many values during the run", f"{len(set(seen))} distinct values, "
            f"{len(got)} /clock messages received")
    c.check(seen and not not_clock, "every value of now() is a time received on /clock",
            f"not on /clock: {not_clock[:5]}")
    c.check(seen and not not_step,
            f"every value of now() is k * {sns} ns for a step k of the run (seen on /leader/state)",
            f"bad: {not_step[:5]}" if not_step else
            f"steps {seen[0] // sns} .. {seen[-1] // sns}")
    c.check(all(b >= x for x, b in zip(seen, seen[1:])), "now() never goes back", "")
    c.check(samples[-1] == (steps - 1) * sns,
            "after the run, now() is the last step's time", f"{samples[-1]} vs {(steps - 1) * sns}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
