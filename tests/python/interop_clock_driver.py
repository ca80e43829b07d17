#!/usr/bin/env python3
"""Sim-time driver (rclpy -> suite): publishes READY as --fqn, then
rosgraph_msgs/Clock k * sample_time for k = 0..steps at its own pace, for
`ftc launch ... --mode realtime --use-sim-time --expect-node /clock_driver`.

    interop_clock_driver.py --scenario params/paper.yaml --steps 200 \
        --period 0.02 --min-readers 6 --up FILE --result FILE

It publishes the first tick only once --min-readers Clock subscriptions (the
agents and the relay) have matched. Meanwhile it listens to every agent's
state: no step k may arrive before this driver has published k *
sample_time (the suite follows this clock, not its own); and every step
0..steps-1 of every agent must arrive. Stop it with SIGTERM after the launch.
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from rosgraph_msgs.msg import Clock  # noqa: E402
from ftc_msgs.msg import AgentState  # noqa: E402


def main():
    ap = ic.probe_parser(fqn="/clock_driver")
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--period", type=float, default=0.02, help="wall seconds per tick")
    ap.add_argument("--min-readers", type=int, default=6)
    a = ap.parse_args()
    sc = ic.load_scenario(a.scenario)
    nf = int(sc["topology.followers"])
    sns = ic.sample_ns(sc)

    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn)
    act = ic.Activity()
    pub = node.create_publisher(Clock, "/clock", ic.CLOCK_PUB)
    member = ic.Member(node, a.fqn, announce=False)
    published = {"ns": -1, "k": -1}
    early, states = [], {}

    def on_state(i):
        def cb(m):
            act.hit()
            states.setdefault(i, set()).add(m.step)
            if m.step * sns > published["ns"]:
                early.append((i, m.step, published["ns"]))
        return cb
    subs = [(node.create_subscription(AgentState, f"{ic.agent_ns(i)}/state", on_state(i), ic.DEEP),
             1, f"{ic.agent_ns(i)}/state") for i in range(nf + 1)]
    ic.touch(a.up)
    unmatched = ic.wait_matched(ex, subs, 60, stop)
    readers = ic.spin_until(ex, lambda: pub.get_subscription_count() >= a.min_readers, 60, stop)
    member.start()

    def tick():
        k = published["k"] + 1
        if k > a.steps:
            return
        m = Clock()
        m.clock.sec, m.clock.nanosec = divmod(k * sns, 1_000_000_000)
        published["ns"], published["k"] = k * sns, k
        pub.publish(m)
        member.step(k)
    t0 = time.monotonic()
    timer = node.create_timer(a.period, tick)
    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
        if published["k"] >= a.steps and timer is not None:
            timer.cancel()
            timer = None
            print(f"published /clock 0 .. {a.steps} x {sns} ns in {time.monotonic() - t0:.2f} s",
                  flush=True)
    member.stop()
    ic.drain(ex, act, idle=1.0, limit=30)

    c = ic.Checks("interop_clock_driver")
    c.check(not unmatched, "subscribed to every agent's state", f"{unmatched}")
    c.check(readers, f"/clock: at least {a.min_readers} rosgraph_msgs/Clock readers matched "
            f"(agents and relay with use_sim_time)", f"{pub.get_subscription_count()}")
    c.check(published["k"] == a.steps, f"published /clock for k = 0..{a.steps}",
            f"last k {published['k']}")
    missing = {i: sorted(set(range(a.steps)) - states.get(i, set()))[:5] for i in range(nf + 1)
               if set(range(a.steps)) - states.get(i, set())}
    c.check(not missing, f"every agent's state of steps 0..{a.steps - 1} arrived",
            f"missing {missing}")
    c.check(not early, "no agent ran a step before this driver's /clock reached it",
            f"{len(early)} early, first (agent, step, clock ns) {early[:5]}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
