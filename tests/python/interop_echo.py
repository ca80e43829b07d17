#!/usr/bin/env python3
"""Echo probe: subscribes, with the generated ftc_msgs types, to every topic
the suite publishes during a lockstep run, and compares what arrived with
the run's trajectory.csv (values exactly, stamps, frame ids) and with
itself (packets vs trigger firings, deliveries vs packets, step-done
counts, link statistics).

    interop_echo.py --scenario params/paper.yaml --fqn /interop_echo \
        --up FILE --result FILE --out RUN_DIR

Run it before `ftc launch ... --expect-node /interop_echo --out RUN_DIR`;
stop it (SIGTERM) once the launch has exited: it drains, then checks.
"""

import os
import sys
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from ftc_msgs.msg import (AgentOutput, AgentState, ControlDelivery, ControlSequence,  # noqa: E402
                          Estimate, LinkStatsArray, PacketDelivery, StepDone, TriggerPacket,
                          TriggerStatus)


def main():
    ap = ic.probe_parser(fqn="/interop_echo")
    ap.add_argument("--out", required=True, help="the run's --out directory")
    ap.add_argument("--nodes", help="the graph's nodes (ftc launch --dry-run), comma-separated")
    a = ap.parse_args()

    sc = ic.load_scenario(a.scenario)
    nf = int(sc["topology.followers"])
    steps = int(sc["steps"])
    sns = ic.sample_ns(sc)
    tau_bar = int(sc.get("network.tau_bar", 1))
    suite = a.nodes.split(",") if a.nodes else ic.suite_nodes(nf)

    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn)
    act = ic.Activity()
    got = defaultdict(list)  # (topic, agent or None) -> [msg]

    def keep(key):
        def cb(m):
            act.hit()
            got[key].append(m)
        return cb

    subs = []
    wanted = []  # (subscription, publishers it must have matched before READY, label)
    per_agent = [("output", AgentOutput), ("state", AgentState), ("estimate", Estimate),
                 ("trigger", TriggerStatus), ("packet", TriggerPacket)]
    per_follower = [("control", ControlSequence, ic.DEEP), ("packets_in", PacketDelivery, ic.DEEP),
                    ("control_in", ControlDelivery, ic.DEEP)]
    for i in range(nf + 1):
        for t, ty in per_agent:
            topic = f"{ic.agent_ns(i)}/{t}"
            subs.append(node.create_subscription(ty, topic, keep((t, i)), ic.DEEP))
            wanted.append((subs[-1], 1, topic))
        if i > 0:
            for t, ty, q in per_follower:
                topic = f"{ic.agent_ns(i)}/{t}"
                subs.append(node.create_subscription(ty, topic, keep((t, i)), q))
                wanted.append((subs[-1], 1, topic))
    member = ic.Member(node, a.fqn, announce=False)
    n_senders = sum(1 for n in suite if n.endswith(("/observer", "/controller")))
    n_agents_nodes = len([n for n in suite if n.rsplit("/", 1)[-1] in
                          ("agent", "observer", "controller", "netsim")])
    minimum = {"/netsim/link_stats": 1, "/ftc/step_done": n_senders, "/ftc/step_closed": 1,
               "/ftc/ready": n_agents_nodes, "/clock": 1, "/diagnostics": n_agents_nodes,
               "/rosout": n_agents_nodes}

    def on_closed(m):
        act.hit()
        got[("step_closed", None)].append(m)
        member.step(m.step)

    for topic, ty, cb, q in [
        ("/netsim/link_stats", LinkStatsArray, keep(("link_stats", None)), ic.DEEP),
        ("/ftc/step_done", StepDone, keep(("step_done", None)), ic.DEEP),
        ("/ftc/step_closed", StepDone, on_closed, ic.DEEP),
        ("/ftc/ready", StepDone, keep(("ready", None)), ic.DEEP),
        ("/clock", Clock, keep(("clock", None)), ic.DEEP),
        ("/diagnostics", DiagnosticArray, keep(("diagnostics", None)), ic.DEEP_VOLATILE),
        ("/rosout", Log, keep(("rosout", None)), ic.qos(depth=1000)),
    ]:
        subs.append(node.create_subscription(ty, topic, cb, q))
        wanted.append((subs[-1], minimum[topic], topic))
    ic.touch(a.up)
    # READY only once every reader has matched the suite's writers: then
    # nothing of step 0 on can be missed (the relay waits for this READY).
    unmatched = ic.wait_matched(ex, wanted, 90, stop)
    member.start()
    print(f"echo probe {a.fqn}: {len(subs)} subscriptions matched, READY published", flush=True)

    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
    member.stop()
    ic.drain(ex, act, idle=1.5, limit=60)
    n_msgs = act.count

    c = ic.Checks("interop_echo")
    c.check(not unmatched, "every subscription matched the suite's publishers before READY",
            f"unmatched (topic, matched, wanted): {unmatched}" if unmatched else
            f"{len(wanted)} subscriptions")
    c.note(f"received {n_msgs} messages on {len(got)} (topic, agent) keys")
    traj_path = os.path.join(a.out, "trajectory.csv")
    if not c.check(os.path.exists(traj_path), "the run wrote trajectory.csv", traj_path):
        return c.finish(a.result)
    rows, header = ic.load_trajectory(traj_path)
    c.check(len(rows) == steps * (nf + 1), "trajectory.csv has every step and agent",
            f"{len(rows)} rows, want {steps * (nf + 1)}")

    # ---- per-step agent topics against the CSV
    def by_step(msgs, field="step"):
        d = defaultdict(list)
        for m in msgs:
            d[getattr(m, field)].append(m)
        return d

    def deliveries(topic, i, missing):
        """The first of /follower_i/TOPIC's messages of each step, by step; the
        steps without one are added to `missing` as (i, steps)."""
        d = by_step(got[(topic, i)])
        miss = [k for k in range(steps) if k not in d]
        if miss:
            missing.append((i, ic.short(miss)))
        return {k: ms[0] for k, ms in d.items()}

    def fields(m, names):
        return tuple(tuple(getattr(m, f)) if hasattr(getattr(m, f), "__len__")
                     and not isinstance(getattr(m, f), str) else getattr(m, f) for f in names)

    specs = {
        "state": (["x", "f_a", "f_s"], lambda m, r: [
            ("x", list(m.x), ic.cols(r, "x")), ("f_a", list(m.f_a), ic.cols(r, "f_a")),
            ("f_s", list(m.f_s), ic.cols(r, "f_s"))]),
        "output": (["y", "u", "control_stamp", "control_index"], lambda m, r: [
            ("y", list(m.y), ic.cols(r, "y")), ("u", list(m.u), ic.cols(r, "u"))]),
        "estimate": (["x_hat", "f_a_hat", "f_s_hat", "residual"], lambda m, r: [
            ("x_hat", list(m.x_hat), ic.cols(r, "x_hat")),
            ("f_a_hat", list(m.f_a_hat), ic.cols(r, "f_a_hat")),
            ("f_s_hat", list(m.f_s_hat), ic.cols(r, "f_s_hat"))]),
        "trigger": (["fired", "err_norm", "threshold", "sigma", "silent_steps", "stall"],
                    lambda m, r: [
            ("fired", [1.0 if m.fired else 0.0], [float(r["triggered"])]),
            ("sigma", [m.sigma], [float(r["sigma"])]),
            ("err_norm", [m.err_norm], [float(r["err_norm"])])]),
    }
    for topic, (names, compare) in specs.items():
        missing, value_bad, stamp_bad, frame_bad, dup_differ, compared = [], [], [], [], [], 0
        for i in range(nf + 1):
            d = by_step(got[(topic, i)])
            for k in range(steps):
                ms = d.get(k)
                if not ms:
                    missing.append((k, i))
                    continue
                if len({fields(m, names) for m in ms}) > 1:
                    dup_differ.append((k, i))
                m = ms[0]
                r = rows.get((k, i))
                if r is None:
                    continue
                compared += 1
                for fname, have, want in compare(m, r):
                    if not ic.same_floats(have, want):
                        value_bad.append((k, i, fname, have, want))
                for mm in ms:
                    if ic.stamp_ns(mm.header.stamp) != k * sns:
                        stamp_bad.append((k, i, ic.stamp_ns(mm.header.stamp)))
                    if mm.header.frame_id != ic.agent_name(i):
                        frame_bad.append((k, i, mm.header.frame_id))
            extra = [k for k in d if not (0 <= k < steps)]
            if extra:
                missing.append(("steps outside the run", i, extra[:5]))
        c.check(not missing, f"/<agent>/{topic}: a message for every step and agent",
                f"missing {ic.short(missing)}" if missing else f"{compared} (step, agent) pairs")
        c.check(compared > 0 and not value_bad,
                f"/<agent>/{topic}: {LABELS[topic]} equal trajectory.csv exactly",
                f"{len(value_bad)} differ, first {value_bad[:3]}" if value_bad
                else f"{compared} rows compared")
        c.check(compared > 0 and not stamp_bad, f"/<agent>/{topic}: header.stamp == step * {sns} ns",
                f"first bad {stamp_bad[:3]}" if stamp_bad else "")
        c.check(compared > 0 and not frame_bad,
                f"/<agent>/{topic}: header.frame_id == 'leader' / 'follower_i'",
                f"first bad {frame_bad[:3]}" if frame_bad else "")
        c.check(not dup_differ, f"/<agent>/{topic}: repeated copies of a step are identical",
                f"{ic.short(dup_differ)}" if dup_differ else "")

    # ---- packets exactly when the trigger fired, carrying that step's estimate
    pk_bad, pk_count = [], 0
    packets = {}  # (agent, stamp) -> packet
    for i in range(nf + 1):
        fired = {k for k in range(steps) if rows.get((k, i), {}).get("triggered") == "1"}
        d = by_step(got[("packet", i)], "stamp_step")
        if set(d) != fired:
            pk_bad.append((i, "packet steps != triggered steps",
                           sorted(set(d) - fired)[:5], sorted(fired - set(d))[:5]))
        for k, ms in d.items():
            r = rows.get((k, i))
            for m in ms:
                pk_count += 1
                packets[(i, k)] = m
                if r is None:
                    pk_bad.append((i, k, "no row"))
                    continue
                if m.agent != i:
                    pk_bad.append((i, k, "agent", m.agent))
                if not ic.same_floats(m.x_hat, ic.cols(r, "x_hat")):
                    pk_bad.append((i, k, "x_hat", list(m.x_hat), ic.cols(r, "x_hat")))
                if not ic.same_floats(m.f_a_hat, ic.cols(r, "f_a_hat")):
                    pk_bad.append((i, k, "f_a_hat"))
                if not ic.same_floats(m.u, ic.cols(r, "u")):
                    pk_bad.append((i, k, "u"))
                if ic.stamp_ns(m.header.stamp) != k * sns or m.header.frame_id != ic.agent_name(i):
                    pk_bad.append((i, k, "header", ic.stamp_ns(m.header.stamp), m.header.frame_id))
    c.check(pk_count > 0 and not pk_bad,
            "/<agent>/packet: a packet exactly at the steps with triggered=1, with that row's "
            "x_hat, f_a_hat, u, agent id and stamp",
            f"{pk_bad[:3]}" if pk_bad else f"{pk_count} packets")

    # ---- control sequences
    seqs = {}
    cs_bad = []
    for i in range(1, nf + 1):
        for m in got[("control", i)]:
            seqs[(i, m.generation_step)] = m
            if (m.agent != i or m.horizon != tau_bar or m.m != int(sc["system.m"])
                    or len(m.u) != (tau_bar + 1) * m.m
                    or ic.stamp_ns(m.header.stamp) != m.generation_step * sns
                    or m.header.frame_id != ic.agent_name(i)):
                cs_bad.append((i, m.generation_step, m.agent, m.horizon, m.m, len(m.u)))
    c.check(seqs and not cs_bad,
            "/follower_i/control: agent, horizon = tau_bar, m, (tau_bar+1)*m controls, stamp, frame",
            f"{cs_bad[:3]}" if cs_bad else f"{len(seqs)} sequences")

    # ---- the relay's deliveries: every packet to every subscriber once, within tau_bar
    subscribers = defaultdict(list)
    for i in range(1, nf + 1):
        for j in ic.sources(sc, i):
            subscribers[j].append(i)
    dl_bad, dl_missing, delivered_pk = [], [], defaultdict(int)
    for i in range(1, nf + 1):
        seen = defaultdict(int)
        for k, m in deliveries("packets_in", i, dl_missing).items():
            if m.receiver != i or ic.stamp_ns(m.header.stamp) != k * sns:
                dl_bad.append((i, k, "receiver/stamp", m.receiver))
            for p in m.packets:
                seen[(p.agent, p.stamp_step)] += 1
                src = packets.get((p.agent, p.stamp_step))
                if src is None:
                    dl_bad.append((i, k, "unknown packet", p.agent, p.stamp_step))
                elif not (ic.same_floats(p.x_hat, src.x_hat) and ic.same_floats(p.u, src.u)
                          and ic.same_floats(p.f_a_hat, src.f_a_hat)):
                    dl_bad.append((i, k, "packet altered", p.agent, p.stamp_step))
                if not (1 <= k - p.stamp_step <= tau_bar):
                    dl_bad.append((i, k, "delay outside 1..tau_bar", p.agent, p.stamp_step))
                if p.agent not in ic.sources(sc, i):
                    dl_bad.append((i, k, "not a source", p.agent))
        for (j, s), n in seen.items():
            delivered_pk[(j, i)] += n
            if n != 1:
                dl_bad.append((i, "delivered", n, "times", j, s))
        for (j, s) in packets:
            if i in subscribers[j] and s + tau_bar < steps and (j, s) not in seen:
                dl_bad.append((i, "never delivered", j, s))
    c.check(not dl_missing, "/follower_i/packets_in: a PacketDelivery for every step",
            f"{dl_missing}" if dl_missing else "")
    c.check(not dl_bad,
            "/follower_i/packets_in: every packet reaches each of its subscribers once, unaltered, "
            "1..tau_bar steps later",
            f"{len(dl_bad)} problems, first {dl_bad[:4]}" if dl_bad
            else f"{sum(delivered_pk.values())} packet deliveries")
    ca_bad, ca_missing, delivered_cs = [], [], defaultdict(int)
    for i in range(1, nf + 1):
        seen = defaultdict(int)
        for k, m in deliveries("control_in", i, ca_missing).items():
            if m.receiver != i:
                ca_bad.append((i, k, "receiver", m.receiver))
            for s in m.sequences:
                seen[s.generation_step] += 1
                src = seqs.get((i, s.generation_step))
                if src is None or not ic.same_floats(src.u, s.u) or s.agent != i:
                    ca_bad.append((i, k, "unknown or altered sequence", s.generation_step))
                if not (1 <= k - s.generation_step <= tau_bar):
                    ca_bad.append((i, k, "delay", s.generation_step))
        delivered_cs[i] = sum(seen.values())
        for g, n in seen.items():
            if n != 1:
                ca_bad.append((i, "delivered", n, "times", g))
        for (ii, g) in seqs:
            if ii == i and g + tau_bar < steps and g not in seen:
                ca_bad.append((i, "never delivered", g))
    c.check(not ca_missing, "/follower_i/control_in: a ControlDelivery for every step",
            f"{ca_missing}" if ca_missing else "")
    c.check(not ca_bad, "/follower_i/control_in: every sequence reaches its agent once, unaltered",
            f"{ca_bad[:4]}" if ca_bad else f"{sum(delivered_cs.values())} sequence deliveries")

    # ---- /ftc/step_done: every observer and controller, every step, with `sent` right
    done = defaultdict(dict)
    sd_bad = []
    for m in got[("step_done", None)]:
        prev = done[m.node].get(m.step)
        if prev is not None and prev != m.sent:
            sd_bad.append((m.node, m.step, "sent changed", prev, m.sent))
        done[m.node][m.step] = m.sent
    senders = [f"{ic.agent_ns(i)}/observer" for i in range(nf + 1)] + \
              [f"{ic.agent_ns(i)}/controller" for i in range(1, nf + 1)]
    for n in senders:
        i = 0 if n.startswith("/leader") else int(n.split("/")[1].split("_")[1])
        for k in range(steps):
            if k not in done[n]:
                sd_bad.append((n, k, "missing"))
                continue
            if n.endswith("/observer"):
                want = 1 if rows.get((k, i), {}).get("triggered") == "1" else 0
            else:
                want = 1 if (i, k) in seqs else 0
            if done[n][k] != want:
                sd_bad.append((n, k, "sent", done[n][k], "want", want))
    others = sorted(set(done) - set(senders))
    c.check(not sd_bad,
            "/ftc/step_done: every observer and controller reports every step, `sent` = packets "
            "(observers) / sequences (controllers) published that step",
            f"{len(sd_bad)} problems, first {sd_bad[:4]}" if sd_bad else f"{len(senders)} nodes")
    if others:
        c.note(f"/ftc/step_done also carried messages from {others}")
    closed = got[("step_closed", None)]
    closed_steps = sorted({m.step for m in closed})
    c.check(closed_steps == list(range(steps)) and all(m.node == "/netsim" for m in closed)
            and all(ic.stamp_ns(m.header.stamp) == m.step * sns for m in closed),
            "/ftc/step_closed: /netsim closes steps 0..N-1 (stamp = step * sample_time)",
            f"{ic.short(closed_steps)}")
    ready_from = {m.node for m in got[("ready", None)] if m.step == ic.READY}
    c.check(set(suite) | {a.fqn} <= ready_from,
            "/ftc/ready: READY (step = 2^64-1) from every suite node and this probe",
            f"missing {sorted(set(suite) | {a.fqn} - ready_from)}" if not set(suite) <= ready_from
            else f"{len(ready_from)} nodes")

    # ---- /clock
    clocks = [ic.stamp_ns(m.clock) for m in got[("clock", None)]]
    csteps = [t // sns for t in clocks]
    ok = (clocks and all(t % sns == 0 for t in clocks)
          and all(b >= a_ for a_, b in zip(clocks, clocks[1:]))
          and max(csteps) == steps - 1 and min(csteps) >= 0)
    c.check(ok, "/clock (rosgraph_msgs/Clock): k * sample_time, non-decreasing, up to the last step",
            f"{len(set(csteps))} of {steps} steps seen, first {clocks[:3]}, last {clocks[-1:]}")

    # ---- /netsim/link_stats against the packets and sequences seen
    stats = got[("link_stats", None)]
    ls_bad = []
    if stats:
        last = max(stats, key=lambda m: m.step)
        if last.step != steps - 1:
            ls_bad.append(("last step", last.step))
        fired_n = {i: sum(1 for k in range(steps) if rows.get((k, i), {}).get("triggered") == "1")
                   for i in range(nf + 1)}
        seq_n = {i: sum(1 for (ii, _) in seqs if ii == i) for i in range(1, nf + 1)}
        links = {(l.channel, l.from_agent, l.to_agent): l for l in last.links}
        want_links = {("sensor", j, i) for j, lst in subscribers.items() for i in lst} | \
                     {("actuator", i, i) for i in range(1, nf + 1)}
        if set(links) != want_links:
            ls_bad.append(("links", sorted(set(links) ^ want_links)))
        for key, l in links.items():
            ch, j, i = key
            want_sent = fired_n.get(j, 0) if ch == "sensor" else seq_n.get(i, 0)
            want_deliv = delivered_pk[(j, i)] if ch == "sensor" else delivered_cs.get(i, 0)
            if l.sent != want_sent or l.delivered != want_deliv or l.dropped != 0 \
                    or l.duplicated != 0:
                ls_bad.append((key, "sent", l.sent, want_sent, "delivered", l.delivered,
                               want_deliv, "dropped", l.dropped))
            if sum(l.delay_histogram) != l.sent - l.dropped + l.duplicated:
                ls_bad.append((key, "histogram total", sum(l.delay_histogram)))
    c.check(stats and not ls_bad,
            "/netsim/link_stats: the final counters equal the packets/sequences seen "
            "(sent, delivered, no drops)", f"{ls_bad[:3]}" if ls_bad else
            f"{len(stats)} messages, steps {sorted({m.step for m in stats})}")

    diag_from = {st.name for m in got[("diagnostics", None)] for st in m.status}
    c.check(set(suite) <= diag_from, "/diagnostics: a DiagnosticArray from every suite node",
            f"missing {sorted(set(suite) - diag_from)}" if not set(suite) <= diag_from else "")
    logs = got[("rosout", None)]
    c.check(logs, "/rosout: rcl_interfaces/Log messages arrive", f"{len(logs)} messages, names "
            f"{sorted({m.name for m in logs})}")
    return c.finish(a.result, {"messages": n_msgs})


LABELS = {
    "state": "x, f_a, f_s",
    "output": "y, u",
    "estimate": "x_hat, f_a_hat, f_s_hat",
    "trigger": "fired (= triggered), sigma, err_norm",
}


if __name__ == "__main__":
    sys.exit(main())
