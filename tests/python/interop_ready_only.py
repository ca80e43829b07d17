#!/usr/bin/env python3
"""A node named in `ftc launch --expect-node` that does only what the
launcher documents ("it must publish READY on /ftc/ready"): READY every
second until the run starts, nothing on /diagnostics. It follows the run
on /ftc/step_closed and reports the last step closed.

    interop_ready_only.py --fqn /interop_ready --steps N --result FILE
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from ftc_msgs.msg import StepDone  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fqn", default="/interop_ready")
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--result")
    a = ap.parse_args()
    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn)
    member = ic.Member(node, a.fqn, diagnostics=False, announce=False)
    closed = []

    def on_closed(m):
        closed.append(m.step)
        member.step(m.step)
    sub = node.create_subscription(StepDone, "/ftc/step_closed", on_closed, ic.DEEP)
    unmatched = ic.wait_matched(ex, [(sub, 1, "/ftc/step_closed")], 60, stop)
    member.start()
    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
    c = ic.Checks("interop_ready_only")
    c.check(not unmatched, "matched /ftc/step_closed before READY", f"{unmatched}")
    c.check(member.ready_sent >= 1 and member.diag_sent == 0,
            "published READY, and nothing on /diagnostics", f"{member.ready_sent} READY")
    c.check(sorted(set(closed)) == list(range(a.steps)), f"the relay closed steps 0..{a.steps - 1}",
            f"{len(set(closed))} steps, last {max(closed) if closed else None}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
