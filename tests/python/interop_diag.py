#!/usr/bin/env python3
"""Diagnostics and logs probe: what rclpy receives on /diagnostics
(diagnostic_msgs/DiagnosticArray) and /rosout (rcl_interfaces/msg/Log) from
the suite's nodes during a run.

    interop_diag.py --scenario params/paper.yaml --nodes /netsim,... --steps N \
        --fqn /interop_diag --result FILE

Started once the nodes are up, as an --expect-node of the run (READY once
its readers matched); stop it (SIGTERM) after the launch exits
(every node publishes its final diagnostics as it finishes). Checks: a
status named after each node, from that node's hardware (agent name or
node name), OK or WARN, with key-values messages_out and last_step that
never go back and end at the run's last step, stamped at that step; the
agents' "up" log on /rosout at INFO, its name field the node's logger name
as rcl writes it (<namespace>.<name>, e.g. follower_1.agent).
"""

import argparse
import os
import sys
import time
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from ftc_msgs.msg import StepDone  # noqa: E402


def level(b):
    return b[0] if isinstance(b, (bytes, bytearray)) else int(b)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--nodes", required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--fqn", default="/interop_diag")
    ap.add_argument("--result")
    a = ap.parse_args()
    sc = ic.load_scenario(a.scenario)
    nf = int(sc["topology.followers"])
    sns = ic.sample_ns(sc)
    nodes = a.nodes.split(",")

    stop = ic.Stop()
    node, ex = ic.start_node(a.fqn)
    act = ic.Activity()
    diags = defaultdict(list)  # node -> [(header, status)]
    logs = []
    t_start = time.time()

    def on_diag(m):
        act.hit()
        for st in m.status:
            diags[st.name].append((m.header, st))

    def on_log(m):
        act.hit()
        logs.append(m)
    s1 = node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, ic.DEEP_VOLATILE)
    s2 = node.create_subscription(Log, "/rosout", on_log, ic.qos(depth=1000))
    # An --expect-node of the run: READY once matched, so it sees every step.
    member = ic.Member(node, a.fqn, announce=False)
    node.create_subscription(StepDone, "/ftc/step_closed", lambda m: member.step(m.step), ic.DEEP)
    unmatched = ic.wait_matched(ex, [(s1, len(nodes), "/diagnostics"),
                                     (s2, len(nodes), "/rosout")], 60, stop)
    member.start()
    while not stop.requested:
        ex.spin_once(timeout_sec=0.1)
    member.stop()
    ic.drain(ex, act, idle=1.5, limit=30)

    c = ic.Checks("interop_diag")
    c.check(not unmatched, "matched every node's /diagnostics and /rosout writers", f"{unmatched}")
    missing = [n for n in nodes if len(diags.get(n, [])) < 2]
    c.check(not missing, "/diagnostics: several DiagnosticArrays with a status named after each "
            "suite node", f"fewer than 2 from {missing}" if missing else
            ", ".join(f"{n}: {len(diags[n])}" for n in nodes[:3]) + " ...")
    bad_hw, bad_kv, back, bad_final, bad_stamp, bad_level = [], [], [], [], [], []
    for n in nodes:
        agent = n.split("/")[1] if n.count("/") == 2 else None
        want_hw = agent if agent else n.strip("/")
        prev = (-1, -1)
        for hdr, st in diags.get(n, []):
            kv = {x.key: x.value for x in st.values}
            if st.hardware_id != want_hw:
                bad_hw.append((n, st.hardware_id))
            if level(st.level) not in (0, 1):
                bad_level.append((n, level(st.level), st.message))
            if "messages_out" not in kv or "last_step" not in kv \
                    or not kv["messages_out"].isdigit():
                bad_kv.append((n, sorted(kv)))
                continue
            out = int(kv["messages_out"])
            ls = int(kv["last_step"]) if kv["last_step"].isdigit() else -1
            if out < prev[0] or ls < prev[1]:
                back.append((n, prev, (out, ls)))
            prev = (out, ls)
            if ic.stamp_ns(hdr.stamp) != max(ls, 0) * sns or hdr.frame_id != want_hw:
                bad_stamp.append((n, ic.stamp_ns(hdr.stamp), ls, hdr.frame_id))
        if prev[1] != a.steps - 1 or prev[0] < 1:
            bad_final.append((n, prev))
    c.check(not bad_hw, "/diagnostics: hardware_id is the agent's name (or the node's)",
            f"{bad_hw[:4]}")
    c.check(not bad_level, "/diagnostics: level OK or WARN", f"{bad_level[:4]}")
    c.check(not bad_kv, "/diagnostics: key-values include messages_out (a count) and last_step",
            f"{bad_kv[:4]}" if bad_kv else "keys e.g. " +
            str(sorted(x.key for x in diags[nodes[1]][-1][1].values)) if len(nodes) > 1 and
            diags.get(nodes[1]) else "")
    c.check(not back, "/diagnostics: messages_out and last_step never go back", f"{back[:4]}")
    c.check(not bad_final, f"/diagnostics: the last status of every node has last_step = "
            f"{a.steps - 1} and messages_out >= 1", f"(node, (messages_out, last_step)) {bad_final[:5]}")
    c.check(not bad_stamp, "/diagnostics: header.stamp = last_step * sample_time, frame_id = "
            "the agent's name", f"{bad_stamp[:4]}")

    # /rosout: the agents' "up" messages
    now = time.time()
    ups = {}
    for m in logs:
        for i in range(nf + 1):
            if f"agent {ic.agent_name(i)} up" in m.msg:
                ups[i] = m
    c.check(len(ups) == nf + 1, "/rosout: every agent's 'agent <name> up' message arrives",
            f"from {sorted(ic.agent_name(i) for i in ups)}; {len(logs)} logs in all")
    c.check(ups and all(m.level == 20 for m in ups.values()), "/rosout: at level INFO (20)",
            f"{[(m.level, m.msg) for m in ups.values()]}")
    stamps_ok = all(t_start - 120 <= m.stamp.sec <= now + 5 for m in ups.values())
    c.check(ups and stamps_ok, "/rosout: stamped with the wall-clock time of the run",
            f"{[m.stamp.sec for m in ups.values()]} vs {int(t_start)}")
    names = {ic.agent_name(i): m.name for i, m in ups.items()}
    want = {ic.agent_name(i): f"{ic.agent_name(i)}.agent" for i in ups}
    c.check(ups and names == want,
            "/rosout: Log.name is the node's logger name, <namespace>.<name> as rcl writes it",
            f"got {names}, want {want}")
    c.note(f"/rosout names seen: {sorted({m.name for m in logs})}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
