#!/usr/bin/env python3
"""An rclpy node that exists before the suite's nodes start (as a user's
`ros2 topic echo` or rqt would): does it discover all of their endpoints?

    interop_early.py --fqn /interop_early --nodes /netsim,... --go FILE \
        --grace 15 --up FILE --result FILE

Subscribes to /ftc/ready, /diagnostics and /rosout (one writer per suite
node each) and to every agent's /state, then waits for FILE (the test
writes it once the launcher has READY from every suite node) and gives
discovery --grace seconds more. Then it publishes READY (it is an
--expect-node of the run, so the run goes on) and checks what it found.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from ftc_msgs.msg import AgentState, StepDone  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fqn", default="/interop_early")
    ap.add_argument("--nodes", required=True)
    ap.add_argument("--followers", type=int, default=4)
    ap.add_argument("--go", required=True)
    ap.add_argument("--grace", type=float, default=15.0)
    ap.add_argument("--up")
    ap.add_argument("--result")
    a = ap.parse_args()
    nodes = a.nodes.split(",")
    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn)
    member = ic.Member(node, a.fqn, announce=False)
    ready_from = set()

    def on_ready(m):
        ready_from.add(m.node)
    wanted = [
        (node.create_subscription(StepDone, "/ftc/ready", on_ready, ic.DEEP), len(nodes),
         "/ftc/ready"),
        (node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: None,
                                  ic.DEEP_VOLATILE), len(nodes), "/diagnostics"),
        (node.create_subscription(Log, "/rosout", lambda m: None, ic.qos(depth=100)), len(nodes),
         "/rosout"),
    ]
    node.create_subscription(StepDone, "/ftc/step_closed", lambda m: member.step(m.step), ic.DEEP)
    for i in range(a.followers + 1):
        wanted.append((node.create_subscription(AgentState, f"{ic.agent_ns(i)}/state",
                                                lambda m: None, ic.DEEP), 1,
                       f"{ic.agent_ns(i)}/state"))
    ic.touch(a.up)
    ic.spin_until(ex, lambda: os.path.exists(a.go), 120, stop)
    t0 = time.monotonic()
    unmatched = ic.wait_matched(ex, wanted, a.grace, stop)
    took = time.monotonic() - t0
    graph = {lab: len(node.get_publishers_info_by_topic(lab)) for _, _, lab in wanted}

    def graph_nodes():
        return {f"/{n}" if s == "/" else f"{s}/{n}" for n, s in node.get_node_names_and_namespaces()}
    # Node names come from ros_discovery_info, which may arrive a little
    # after the endpoints: wait for them within the same grace period.
    ic.spin_until(ex, lambda: set(nodes) <= graph_nodes(),
                  max(0.0, a.grace - (time.monotonic() - t0)), stop)
    have = graph_nodes()
    member.start()
    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
    c = ic.Checks("interop_early")
    c.check(not unmatched, f"an rclpy node started before the suite matched every suite writer "
            f"within {a.grace:.0f} s of the suite being up",
            f"(topic, matched, suite writers): {unmatched}; graph knows {graph}"
            if unmatched else f"after {took:.1f} s")
    c.check(set(nodes) <= have, "it sees every suite node in the graph",
            f"missing {sorted(set(nodes) - have)}")
    c.check(set(nodes) <= ready_from, "it received READY from every suite node",
            f"missing {sorted(set(nodes) - ready_from)}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
