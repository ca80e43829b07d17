#!/usr/bin/env python3
"""A forger (issue 13): during a realtime run it learns the current step from
/<agent>/state and the run's clock (/ftc/start_time) and publishes, with
the topics' own QoS, well-formed deliveries as the relay would: on
/<agent>/control_in a ControlDelivery for the agent (receiver, one control
sequence of the right length, every u = --u) and on /<agent>/packets_in a
PacketDelivery for its controller (one packet from a source agent, finite
values of the right lengths). It does not know the run's token (run_token
stays 0), as a node outside the suite would not.

    interop_forger.py --scenario params/paper.yaml --agent 1 --u 5.0 \
        --ahead 2 --from-step 100 --to-step 600 --result FILE

For every step k the run reaches (from --from-step to --to-step) it
forges the deliveries of step k + --ahead. --result gets JSON: how many of
each it sent and the steps they were for. Exits 0 once done (1 if its
publishers never matched the suite's readers).
"""

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

import rclpy  # noqa: E402

from builtin_interfaces.msg import Time  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from ftc_msgs.msg import (AgentState, ControlDelivery, ControlSequence,  # noqa: E402
                          PacketDelivery, TriggerPacket)


def main():
    ap = ic.probe_parser("/interop_forger")
    ap.add_argument("--agent", type=int, default=1)
    ap.add_argument("--u", type=float, default=5.0)
    ap.add_argument("--ahead", type=int, default=2)
    ap.add_argument("--from-step", type=int, default=100)
    ap.add_argument("--to-step", type=int, default=600)
    a = ap.parse_args()
    sc = ic.load_scenario(a.scenario)
    n, m, qa = int(sc["system.n"]), int(sc["system.m"]), int(sc["system.qa"])
    tau = int(sc.get("network.tau_bar", 1))
    ns = ic.agent_ns(a.agent)
    frame = ic.agent_name(a.agent)
    sns = ic.sample_ns(sc)
    source = ic.sources(sc, a.agent)[0]  # a sender the controller uses
    node, ex = ic.start_node(a.fqn)
    stop = ic.Stop()
    c = ic.Checks("interop_forger")
    control = node.create_publisher(ControlDelivery, f"{ns}/control_in", ic.DELIVERIES_PUB)
    packets = node.create_publisher(PacketDelivery, f"{ns}/packets_in", ic.DELIVERIES_PUB)
    last = [None]

    def on_state(msg):
        last[0] = msg.step if last[0] is None else max(last[0], msg.step)
    sub = node.create_subscription(AgentState, f"{ns}/state", on_state, ic.DEEP)
    # The current step is the later of the newest one the agent reported and
    # the run's clock (the reports reach a starved probe late: ic.RunClock).
    clock = ic.RunClock(node, sc)
    ic.touch(a.up)
    matched = ic.spin_until(ex, lambda: control.get_subscription_count() >= 1
                            and packets.get_subscription_count() >= 1
                            and sub.get_publisher_count() >= 1
                            and clock.sub.get_publisher_count() >= 1, 60, stop)
    if not c.check(matched, f"{ns}/control_in and packets_in matched by the suite's readers",
                   f"{control.get_subscription_count()}, {packets.get_subscription_count()}"):
        return c.finish(a.result)

    def header(k):
        t = k * sns
        return Header(stamp=Time(sec=t // 10 ** 9, nanosec=t % 10 ** 9), frame_id=frame)
    sent = {"control_in": 0, "packets_in": 0}
    steps = []
    done = -1
    while not stop.requested:
        ex.spin_once(timeout_sec=0.002)
        k = max((s for s in (last[0], clock.step()) if s is not None), default=None)
        if k is None or k < a.from_step or k <= done:
            if k is not None and k > a.to_step:
                break
            continue
        if k > a.to_step:
            break
        for j in range(max(done + 1, k), k + 1):
            t = j + a.ahead
            seq = ControlSequence(header=header(j), agent=a.agent, generation_step=j,
                                  horizon=tau, m=m, u=[a.u] * ((tau + 1) * m))
            control.publish(ControlDelivery(header=header(t), step=t, receiver=a.agent,
                                            sequences=[seq]))
            pk = TriggerPacket(header=header(j), agent=source, stamp_step=j,
                               x_hat=[a.u] * n, f_a_hat=[0.0] * qa, u=[a.u] * m,
                               control_stamp=-1, control_sequence=[])
            packets.publish(PacketDelivery(header=header(t), step=t, receiver=a.agent,
                                           packets=[pk]))
            sent["control_in"] += 1
            sent["packets_in"] += 1
            steps.append(t)
        done = k
    c.check(sent["control_in"] > 0, "forged deliveries sent", f"{sent}")
    # Keep the writers (their history) until every forgery is acknowledged.
    ic.spin_for(ex, 1.0)
    ok = c.finish(a.result, {"sent": sent, "first_step": min(steps, default=None),
                             "last_step": max(steps, default=None)})
    node.destroy_node()
    rclpy.shutdown()
    return ok


if __name__ == "__main__":
    sys.exit(main())
