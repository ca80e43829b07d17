#!/usr/bin/env python3
"""Graph probe: what the ROS 2 graph API of rclpy shows of a running suite,
against the topic table `ftc topics` prints (the README's table).

    interop_graph.py --scenario params/paper.yaml --table topics.md \
        --nodes /netsim,/leader/agent,... --mode realtime --result FILE

The probe subscribes to every suite topic (with the table's type, reliable
and volatile, which matches every QoS the suite offers), then polls the
graph until it equals what the table says or the timeout passes.

Counting rule (how a table cell becomes a set of nodes):
  * a per-agent topic (/<agent>/x) exists for every agent, or only for the
    followers when its content says "(followers only)";
  * "agent", "observer", "controller" on a per-agent topic: that agent's
    node; on an absolute topic, and the plurals "agents", "observers",
    "controllers": every such node of the graph;
  * "leader agent": /leader/agent; "netsim": /netsim; "recorder": /recorder
    if the run has one; "launcher": the launcher's own node /ftc_launch
    (its collector); "every node": every node of the graph as
    `ftc launch --dry-run` lists them (not the launcher); "(users)": nobody;
  * clauses separated by ';' may end in "(lockstep)" / "(realtime)" or
    "with use_sim_time": they count only in that mode;
  * then the probe itself: +1 subscriber on every suite topic (it subscribes
    to all of them) and +1 publisher on /rosout and on /parameter_events
    (rclpy's own publishers there).
/clock is counted like every other topic: the suite's nodes turn off
ros2-client's own /clock reader (typed builtin_interfaces/msg/Time), so
every endpoint on /clock is a rosgraph_msgs/msg/Clock one.
"""

import argparse
import importlib
import os
import re
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: E402

UNKNOWN = ("_NODE_NAME_UNKNOWN_", "_CREATED_BY_BARE_DDS_APP_")


def fqn_of(ns, name):
    if name in UNKNOWN or ns in ("_NODE_NAMESPACE_UNKNOWN_", "_CREATED_BY_BARE_DDS_APP_"):
        return None
    return f"/{name}" if ns in ("/", "") else f"{ns}/{name}"


class Ctx:
    def __init__(self, nodes, mode, use_sim_time, launcher):
        self.nodes = list(nodes)
        self.mode = mode
        self.use_sim_time = use_sim_time
        self.launcher = launcher


def term(it, agent, ctx):
    it = it.strip().lower()
    roles = {"agent": "agent", "observer": "observer", "controller": "controller"}
    plural = {"agents": "agent", "observers": "observer", "controllers": "controller"}
    if it in ("(users)", "users", "nobody", "none"):
        return set()
    if it in ("every node", "all nodes", "each node"):
        return set(ctx.nodes)
    if it == "launcher":
        return {ctx.launcher}
    if it in ("netsim", "relay"):
        return {"/netsim"}
    if it == "recorder":
        return {"/recorder"} & set(ctx.nodes)
    m = re.fullmatch(r"leader (agent|observer)", it)
    if m:
        return {f"/leader/{m.group(1)}"}
    if it in roles:
        if agent is not None:
            return {f"{ic.agent_ns(agent)}/{roles[it]}"} & set(ctx.nodes)
        return {n for n in ctx.nodes if n.endswith("/" + roles[it])}
    if it in plural:
        return {n for n in ctx.nodes if n.endswith("/" + plural[it])}
    return None


def expand(phrase, agent, ctx):
    """(set of node FQNs, unknown terms) of a publishers/subscribers cell."""
    out, unknown = set(), []
    phrase = phrase.strip()
    if phrase in ("", "-"):
        return out, unknown
    for clause in phrase.split(";"):
        clause = clause.strip()
        applies = True
        m = re.search(r"\((lockstep|realtime)\)\s*$", clause)
        if m:
            applies = ctx.mode == m.group(1)
            clause = clause[:m.start()].strip()
        m = re.search(r"\bwith(out)? use_sim_time\s*$", clause)
        if m:
            applies = applies and (ctx.use_sim_time != bool(m.group(1)))
            clause = clause[:m.start()].strip()
        for it in re.split(r",|\band\b", clause):
            if not it.strip():
                continue
            nodes = term(it, agent, ctx)
            if nodes is None:
                unknown.append(it.strip())
            elif applies:
                out |= nodes
    return out, unknown


def msg_type(ros_type):
    pkg, _, name = ros_type.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--table", required=True, help="the output of `ftc topics`")
    ap.add_argument("--nodes", required=True)
    ap.add_argument("--mode", default="realtime")
    ap.add_argument("--use-sim-time", action="store_true")
    ap.add_argument("--launcher", default="/ftc_launch")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--result")
    a = ap.parse_args()

    sc = ic.load_scenario(a.scenario)
    nf = int(sc["topology.followers"])
    nodes = a.nodes.split(",")
    ctx = Ctx(nodes, a.mode, a.use_sim_time, a.launcher)
    with open(a.table, encoding="utf-8") as f:
        table = ic.parse_topic_table(f.read())

    c = ic.Checks("interop_graph")
    c.check(len(table) >= 10, "`ftc topics` prints a table", f"{len(table)} rows")
    # The suite's topics, expanded, with what the table expects.
    topics = {}
    unknown_terms = []
    for row in table:
        per_agent = row["name"].startswith("/<agent>/")
        if per_agent:
            first = 1 if "followers only" in row["what"] else 0
            names = [(row["name"].replace("/<agent>", ic.agent_ns(i)), i)
                     for i in range(first, nf + 1)]
        else:
            names = [(row["name"], None)]
        for name, agent in names:
            pubs, u1 = expand(row["publishers"], agent, ctx)
            subs, u2 = expand(row["subscribers"], agent, ctx)
            unknown_terms += [(row["name"], t) for t in u1 + u2]
            topics[name] = {"type": row["type"], "pubs": pubs, "subs": subs, "qos": row["qos"]}
    c.check(not unknown_terms, "every publishers/subscribers cell can be read with the counting rule",
            f"unknown terms {unknown_terms}" if unknown_terms else f"{len(topics)} topics")

    node, ex = ic.start_node("interop_graph")
    me = node.get_fully_qualified_name()
    subs = []
    for name, t in sorted(topics.items()):
        try:
            ty = msg_type(t["type"])
        except Exception as e:  # noqa: BLE001
            c.check(False, f"{name}: type {t['type']} importable", str(e))
            continue
        subs.append(node.create_subscription(ty, name, lambda m: None,
                                             ic.qos(transient=False, depth=10)))

    def evaluate():
        """[(ok, what, detail)] of the whole graph, now."""
        res = []
        have = set(node.get_node_names_and_namespaces())
        have_fqn = {fqn_of(ns, n) for n, ns in have}
        missing = [n for n in nodes if n not in have_fqn]
        res.append((not missing,
                    "get_node_names_and_namespaces() lists every suite node with its namespace",
                    f"missing {missing}" if missing else
                    f"{len(nodes)} nodes, e.g. {sorted((ns, n) for n, ns in have)[:3]}"))
        names_types = dict(node.get_topic_names_and_types())
        bad_types, absent = [], []
        clock_types = names_types.get("/clock", [])
        for name, t in sorted(topics.items()):
            if name not in names_types:
                absent.append(name)
                continue
            types = names_types[name]
            if types != [t["type"]]:
                bad_types.append((name, types))
        res.append((not absent, "get_topic_names_and_types() lists every suite topic",
                    f"absent {absent}" if absent else f"{len(topics)} topics"))
        res.append((not bad_types, "each suite topic has the table's type, and only it",
                    f"{bad_types}" if bad_types else f"/clock types {clock_types}"))
        count_bad, who_bad, qos_bad = [], [], []
        for name, t in sorted(topics.items()):
            want_pub = len(t["pubs"]) + (1 if name in ("/rosout", "/parameter_events") else 0)
            want_sub = len(t["subs"]) + 1
            pinfo = node.get_publishers_info_by_topic(name)
            sinfo = node.get_subscriptions_info_by_topic(name)
            npub, nsub = node.count_publishers(name), node.count_subscribers(name)
            if npub != want_pub or nsub != want_sub:
                count_bad.append(f"{name}: publishers {npub} (table {want_pub}), "
                                 f"subscribers {nsub} (table {want_sub})")
            pw = {fqn_of(i.node_namespace, i.node_name) for i in pinfo} - {me}
            sw = {fqn_of(i.node_namespace, i.node_name) for i in sinfo} - {me}
            if pw != t["pubs"] or sw != t["subs"]:
                who_bad.append(f"{name}: publishers +{sorted(pw - t['pubs'], key=str)} "
                               f"-{sorted(t['pubs'] - pw)}, subscribers "
                               f"+{sorted(sw - t['subs'], key=str)} -{sorted(t['subs'] - sw)}")
            q = t["qos"].lower()
            if name != "/rosout" and ("reliable" in q or "volatile" in q or "transient" in q):
                want_rel = ReliabilityPolicy.RELIABLE if "reliable" in q else ReliabilityPolicy.BEST_EFFORT
                want_dur = DurabilityPolicy.TRANSIENT_LOCAL if "transient" in q \
                    else DurabilityPolicy.VOLATILE
                for i in pinfo:
                    f = fqn_of(i.node_namespace, i.node_name)
                    if f == me:
                        continue
                    if i.qos_profile.reliability != want_rel or i.qos_profile.durability != want_dur:
                        qos_bad.append((name, f, i.qos_profile.reliability.name,
                                        i.qos_profile.durability.name))
        res.append((not count_bad,
                    "count_publishers / count_subscribers of every suite topic equal the table "
                    "(counting rule in interop_graph.py)",
                    "; ".join(count_bad) if count_bad else f"{len(topics)} topics"))
        res.append((not who_bad, "the publishing / subscribing nodes are the ones the table names",
                    "; ".join(who_bad) if who_bad else ""))
        res.append((not qos_bad, "every suite publisher offers the table's reliability and durability",
                    f"{qos_bad[:5]}" if qos_bad else ""))
        services = dict(node.get_service_names_and_types())
        sv_bad = []
        for n in nodes:
            for s, ty in [("get_parameters", "GetParameters"), ("set_parameters", "SetParameters"),
                          ("list_parameters", "ListParameters"),
                          ("describe_parameters", "DescribeParameters")]:
                if services.get(f"{n}/{s}") != [f"rcl_interfaces/srv/{ty}"]:
                    sv_bad.append((f"{n}/{s}", services.get(f"{n}/{s}")))
        res.append((not sv_bad, "every suite node offers the rcl_interfaces parameter services",
                    f"{sv_bad[:4]}" if sv_bad else f"{4 * len(nodes)} services"))
        return res

    t0 = time.monotonic()
    res = evaluate()
    while not all(ok for ok, _, _ in res) and time.monotonic() - t0 < a.timeout:
        ic.spin_for(ex, 0.5)
        res = evaluate()
    c.note(f"graph evaluated after {time.monotonic() - t0:.1f} s")
    for ok, what, detail in res:
        c.check(ok, what, detail)

    # What the table does not list (reported, not a failure).
    have = sorted(node.get_node_names_and_namespaces(), key=lambda x: (x[1], x[0]))
    c.note(f"nodes: {[fqn_of(ns, n) for n, ns in have]}")
    extra = sorted(set(dict(node.get_topic_names_and_types())) - set(topics))
    c.note(f"topics not in the table: {extra}")
    for x in extra:
        c.note(f"  {x}: {node.count_publishers(x)} publishers, {node.count_subscribers(x)} subscribers")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
