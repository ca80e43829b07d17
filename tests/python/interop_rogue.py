#!/usr/bin/env python3
"""A rogue rclpy publisher (issue 6): during a lockstep run it sends, on
every input topic of every suite node, messages the suite must refuse, and
copies of the genuine ones.

    interop_rogue.py --scenario params/paper.yaml --fqn /interop_rogue \
        --dims n,m,p,qa,tau_bar,followers --from-step 20 --to-step 400 --every 10 \
    --up FILE --result FILE

Per batch (every --every closed steps, for the step about to run) and per
agent: wrong vector lengths, NaN and inf, steps from the far future and the
past, unknown agent ids and receivers, malformed fault commands; on
/ftc/step_done unknown nodes and far steps; on /clock a time far ahead; on
/ftc/step_closed a step closed by someone else; and a std_msgs/String on
the same topic names as suite topics. Every genuine output, packet,
control sequence and delivery it receives is published again (duplicates).

It is an --expect-node of the run: READY once every rogue publisher has
matched its suite readers, so the run starts with the rogue in place.
--result gets JSON: what was sent, and per node the least number of
rejections of each reason the suite must have counted.
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

import rclpy  # noqa: E402
import rclpy.signals  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402
from ftc_msgs.msg import (AgentOutput, ControlDelivery, ControlSequence, FaultCommand,  # noqa: E402
                          PacketDelivery, StepDone, TriggerPacket)

FAR = 10 ** 6
NAN = float("nan")
INF = float("inf")


class Expect:
    """Least rejections per node and reason."""

    def __init__(self):
        self.by_node = {}

    def add(self, node, reason, n=1):
        d = self.by_node.setdefault(node, {})
        d[reason] = d.get(reason, 0) + n


def header(frame, k, sample_ns):
    h = Header()
    t = k * sample_ns
    h.stamp = Time(sec=int(t // 10 ** 9), nanosec=int(t % 10 ** 9))
    h.frame_id = frame
    return h


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--dims", required=True, help="n,m,p,qa,tau_bar,followers of the scenario")
    ap.add_argument("--fqn", default="/interop_rogue")
    ap.add_argument("--from-step", type=int, default=20)
    ap.add_argument("--to-step", type=int, default=400)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--before", type=int, default=10, help="batches sent before the run")
    ap.add_argument("--up")
    ap.add_argument("--result", required=True)
    a = ap.parse_args()
    sc = ic.load_scenario(a.scenario)
    n, m, p, qa, tau, nf = (int(x) for x in a.dims.split(","))
    sns = ic.sample_ns(sc)
    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn)
    member = ic.Member(node, a.fqn, announce=False)
    exp_pre = Expect()   # sent before the run starts: every one must be counted
    exp_run = Expect()   # sent during the run (some may reach a node as it stops)
    sent = {}

    def count(topic, what):
        sent.setdefault(topic, {})
        sent[topic][what] = sent[topic].get(what, 0) + 1

    pubs = {}       # topic -> (publisher, readers it must match)
    for i in range(nf + 1):
        s = ic.agent_ns(i)
        pubs[f"{s}/output"] = (node.create_publisher(AgentOutput, f"{s}/output", ic.STEP_PUB), 2)
        pubs[f"{s}/packet"] = (node.create_publisher(TriggerPacket, f"{s}/packet", ic.STEP_PUB), 1)
        pubs[f"{s}/fault_inject"] = (node.create_publisher(FaultCommand, f"{s}/fault_inject",
                                                           ic.COMMAND_PUB), 1)
        if i > 0:
            pubs[f"{s}/control"] = (node.create_publisher(ControlSequence, f"{s}/control",
                                                          ic.STEP_PUB), 1)
            pubs[f"{s}/packets_in"] = (node.create_publisher(PacketDelivery, f"{s}/packets_in",
                                                             ic.DELIVERIES_PUB), 1)
            pubs[f"{s}/control_in"] = (node.create_publisher(ControlDelivery, f"{s}/control_in",
                                                             ic.DELIVERIES_PUB), 1)
    pubs["/ftc/step_done"] = (node.create_publisher(StepDone, "/ftc/step_done", ic.STEP_PUB), 1)
    pubs["/ftc/step_closed"] = (node.create_publisher(StepDone, "/ftc/step_closed", ic.STEP_PUB), 1)
    pubs["/clock"] = (node.create_publisher(Clock, "/clock", ic.CLOCK_PUB), 1)
    # The same topic names with another type, from a participant of its own
    # (one participant cannot hold two types under one name).
    ctx2 = rclpy.Context()
    rclpy.init(context=ctx2, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node2 = rclpy.create_node(node.get_name() + "_wrong_type", namespace=node.get_namespace(), context=ctx2)
    wrong_type = [node2.create_publisher(String, t, ic.STEP_PUB)
                  for t in ("/follower_1/output", "/follower_1/control_in", "/ftc/step_done")]

    # Progress, and copies of genuine messages.
    closed = [None]
    copying = [False]

    def on_closed(msg):
        if msg.node == "/netsim" and msg.step < FAR:  # not our own far-future one
            closed[0] = msg.step if closed[0] is None else max(closed[0], msg.step)
            member.step(msg.step)
    node.create_subscription(StepDone, "/ftc/step_closed", on_closed, ic.DEEP)

    def copier(topic):
        pub = pubs[topic][0]

        def cb(raw):
            # The serialized message as received, published again.
            if copying[0]:
                pub.publish(raw)
                count(topic, "duplicate")
        return cb
    for i in range(nf + 1):
        s = ic.agent_ns(i)
        topics = [(AgentOutput, "output"), (TriggerPacket, "packet")]
        if i > 0:
            topics += [(ControlSequence, "control"), (PacketDelivery, "packets_in"),
                       (ControlDelivery, "control_in")]
        for ty, t in topics:
            node.create_subscription(ty, f"{s}/{t}", copier(f"{s}/{t}"), ic.DEEP, raw=True)

    ic.touch(a.up)
    # Every rogue publisher matched by the suite's readers, then READY.
    end = time.monotonic() + 90
    while time.monotonic() < end and not stop.requested:
        short = [t for t, (pb, want) in pubs.items() if pb.get_subscription_count() < want]
        if not short:
            break
        ex.spin_once(timeout_sec=0.05)
    short = [(t, pb.get_subscription_count(), want) for t, (pb, want) in pubs.items()
             if pb.get_subscription_count() < want]
    if short:
        print(f"rogue: publishers not matched: {short}", flush=True)
        sys.exit(1)
    def batch(t, running):
        """Bad messages for step t. Before the run (running False) nothing
        can be stale yet: the messages from the past are left out."""
        past = max(0, t - 100)
        exp = exp_run if running else exp_pre

        def items(rows):
            return [r for r in rows if running or r[0] != "past"]
        for i in range(nf + 1):
            s = ic.agent_ns(i)
            fr = ic.agent_name(i)
            obs, ag = f"{s}/observer", f"{s}/agent"
            # Observer input (and the launcher's): the agent's output.
            out = pubs[f"{s}/output"][0]
            for what, step, y, u, reason in items([
                ("wrong_length", t, [0.0] * (p + 1), [0.0] * m, "wrong_length"),
                ("not_finite", t, [NAN] * p, [INF] * m, "not_finite"),
                ("far_future", t + FAR, [0.0] * p, [0.0] * m, "from_future"),
                ("past", past, [0.5] * p, [0.5] * m, "stale"),
            ]):
                out.publish(AgentOutput(header=header(fr, step, sns), step=step, y=y, u=u,
                                        control_stamp=-1, control_index=0))
                count(f"{s}/output", what)
                exp.add(obs, reason)
                exp.add("/ftc_launch", "collector_rejected")
            # Relay input: trigger packets.
            pk = pubs[f"{s}/packet"][0]
            for what, agent, stamp, xh, reason in items([
                ("wrong_length", i, t, [0.0] * (n + 1), "wrong_length"),
                ("not_finite", i, t, [NAN] * n, "not_finite"),
                ("far_future", i, t + FAR, [0.0] * n, "from_future"),
                ("past", i, past, [0.5] * n, "stale"),
                ("unknown_agent", 99, t, [0.0] * n, "unknown_agent"),
            ]):
                pk.publish(TriggerPacket(header=header(fr, stamp, sns), agent=agent,
                                         stamp_step=stamp, x_hat=xh, f_a_hat=[0.0] * qa,
                                         u=[0.0] * m))
                count(f"{s}/packet", what)
                exp.add("/netsim", reason)
            # Agent input: fault commands, each malformed in one field.
            fc = pubs[f"{s}/fault_inject"][0]
            for what, kw in [
                ("unknown_agent", dict(agent=99)),
                ("component", dict(component=99)),
                ("not_finite", dict(amplitude=NAN)),
                ("shape", dict(shape="zigzag")),
            ]:
                c = FaultCommand(header=header(fr, t, sns), agent=i, kind="actuator",
                                 component=0, shape="step", onset=-1, end=-1, amplitude=0.5,
                                 frequency=0.0, phase=0.0, offset=0.0, period=20, duty=0.5,
                                 tau=10.0)
                for k, v in kw.items():
                    setattr(c, k, v)
                fc.publish(c)
                count(f"{s}/fault_inject", what)
                exp.add(ag, "bad_field")
            if i == 0:
                continue
            ctl = f"{s}/controller"
            # Relay input: control sequences.
            cs = pubs[f"{s}/control"][0]
            good_u = [0.0] * ((tau + 1) * m)
            for what, agent, gen, u, reason in items([
                ("wrong_length", i, t, good_u + [0.0], "wrong_length"),
                ("not_finite", i, t, [NAN] * len(good_u), "not_finite"),
                ("far_future", i, t + FAR, good_u, "from_future"),
                ("past", i, past, [0.5] * len(good_u), "stale"),
                ("unknown_agent", 99, t, good_u, "unknown_agent"),
            ]):
                cs.publish(ControlSequence(header=header(fr, gen, sns), agent=agent,
                                           generation_step=gen, horizon=tau, m=m, u=u))
                count(f"{s}/control", what)
                exp.add("/netsim", reason)
            # Controller input: packet deliveries.
            src = ic.sources(sc, i)[0]
            stamp = max(0, t - 1)

            def packet(agent, xh):
                return TriggerPacket(header=header(fr, stamp, sns), agent=agent,
                                     stamp_step=stamp, x_hat=xh, f_a_hat=[0.0] * qa,
                                     u=[0.0] * m)
            pi = pubs[f"{s}/packets_in"][0]
            for what, step, recv, packets, reason in items([
                ("wrong_receiver", t, 99, [], "wrong_receiver"),
                ("wrong_length", t, i, [packet(src, [0.0] * (n + 1))], "wrong_length"),
                ("not_finite", t, i, [packet(src, [INF] * n)], "not_finite"),
                ("unknown_agent", t, i, [packet(99, [0.0] * n)], "unknown_agent"),
                ("far_future", t + FAR, i, [], "from_future"),
                ("past", past, i, [], "stale"),
            ]):
                pi.publish(PacketDelivery(header=header(fr, step, sns), step=step, receiver=recv,
                                          packets=packets))
                count(f"{s}/packets_in", what)
                exp.add(ctl, reason)
            # Agent input: control deliveries.
            ci = pubs[f"{s}/control_in"][0]

            def seq(agent, u):
                return ControlSequence(header=header(fr, stamp, sns), agent=agent,
                                       generation_step=stamp, horizon=tau, m=m, u=u)
            for what, step, recv, seqs, reason in items([
                ("wrong_receiver", t, 99, [], "wrong_receiver"),
                ("wrong_length", t, i, [seq(i, good_u[:-1])], "wrong_length"),
                ("not_finite", t, i, [seq(i, [NAN] * len(good_u))], "not_finite"),
                ("unknown_agent", t, i, [seq(99, good_u)], "unknown_agent"),
                ("far_future", t + FAR, i, [], "from_future"),
                ("past", past, i, [], "stale"),
            ]):
                ci.publish(ControlDelivery(header=header(fr, step, sns), step=step,
                                           receiver=recv, sequences=seqs))
                count(f"{s}/control_in", what)
                exp.add(ag, reason)
        # Relay input: step reports from an unknown node and from the far future.
        sd = pubs["/ftc/step_done"][0]
        sd.publish(StepDone(header=header("", t, sns), node="/follower_99/observer", step=t,
                            sent=0))
        count("/ftc/step_done", "unknown_node")
        exp.add("/netsim", "unknown_agent")
        sd.publish(StepDone(header=header("", t, sns), node="/follower_1/observer",
                            step=t + FAR, sent=3))
        count("/ftc/step_done", "far_future")
        exp.add("/netsim", "from_future")
        # Leader input (lockstep): a /clock far ahead.
        far = (t + FAR) * sns
        pubs["/clock"][0].publish(Clock(clock=Time(sec=far // 10 ** 9, nanosec=far % 10 ** 9)))
        count("/clock", "far_future")
        exp.add("/leader/agent", "from_future")
        # Launcher input: a step closed by someone else, and one beyond the run.
        scp = pubs["/ftc/step_closed"][0]
        scp.publish(StepDone(header=header("", t, sns), node="/rogue", step=t, sent=0))
        scp.publish(StepDone(header=header("", t, sns), node="/netsim", step=t + FAR, sent=0))
        count("/ftc/step_closed", "not_the_relay")
        count("/ftc/step_closed", "far_future")
        exp.add("/ftc_launch", "collector_rejected", 2)
        for w in wrong_type:
            w.publish(String(data=f"rogue {t}"))
            count(w.topic_name, "wrong_type")

    # Before the run: the nodes are up and wait for step 0.
    for _ in range(a.before):
        batch(0, False)
        ex.spin_once(timeout_sec=0.01)
    ic.spin_for(ex, 1.0)
    print(f"rogue: every publisher matched, {a.before} batches sent before the run; READY",
          flush=True)
    member.start()
    batches = 0
    last = None
    t_end = time.monotonic() + 300
    while not stop.requested and time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.01)
        k = closed[0]
        if k is None:
            continue
        copying[0] = a.from_step <= k <= a.to_step
        if k > a.to_step:
            break
        if k >= a.from_step and (last is None or k >= last + a.every):
            batch(k + 1, True)
            batches += 1
            last = k
    copying[0] = False
    member.stop()
    # The run goes on; keep the node (and its writers' history) until told to stop.
    res = {"before": a.before, "batches": batches, "sent": sent,
           "expect_before": exp_pre.by_node, "expect_during": exp_run.by_node,
           "last_batch_step": None if last is None else last + 1}
    ic.touch(a.result, json.dumps(res, indent=1, sort_keys=True))
    print(f"rogue: {batches} batches up to step {last}", flush=True)
    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
    node2.destroy_node()
    node.destroy_node()
    rclpy.shutdown(context=ctx2)
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
