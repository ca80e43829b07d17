#!/usr/bin/env python3
"""Parameter probe: rcl_interfaces parameter services of suite nodes, called
from rclpy during a realtime run, as `ros2 param` would.

    interop_params.py --scenario params/paper.yaml --observer /follower_1/observer \
        --agent 1 --netsim /netsim --result FILE

List, get and describe on the observer must answer with the scenario's
parameters, values and types; trigger.eps := 0.05 must be accepted and show
in the observer's /<agent>/trigger messages (threshold - sigma ||x_hat|| =
eps, x_hat from the Estimate of the same step); trigger.eps := -1.0 and a
read-only parameter (system.A) must be refused with a reason; on the relay
network.loss := 1.0 must be accepted and drop every packet from then on
(link statistics, empty PacketDelivery messages).
"""

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import (DescribeParameters, GetParameters, ListParameters,  # noqa: E402
                                SetParameters)
from ftc_msgs.msg import Estimate, LinkStatsArray, PacketDelivery, TriggerStatus  # noqa: E402

T = ParameterType
TYPE_NAMES = {v: k for k, v in vars(ParameterType).items() if k.startswith("PARAMETER_")}


def pv(value):
    """ParameterValue of a Python / YAML value."""
    v = ParameterValue()
    if isinstance(value, bool):
        v.type, v.bool_value = T.PARAMETER_BOOL, value
    elif isinstance(value, int):
        v.type, v.integer_value = T.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        v.type, v.double_value = T.PARAMETER_DOUBLE, value
    elif isinstance(value, str):
        v.type, v.string_value = T.PARAMETER_STRING, value
    elif isinstance(value, list) and all(isinstance(x, bool) for x in value) and value:
        v.type, v.bool_array_value = T.PARAMETER_BOOL_ARRAY, value
    elif isinstance(value, list) and all(isinstance(x, str) for x in value) and value:
        v.type, v.string_array_value = T.PARAMETER_STRING_ARRAY, value
    elif isinstance(value, list) and all(isinstance(x, int) for x in value) and value:
        v.type, v.integer_array_value = T.PARAMETER_INTEGER_ARRAY, value
    elif isinstance(value, list):
        v.type, v.double_array_value = T.PARAMETER_DOUBLE_ARRAY, [float(x) for x in value]
    else:
        raise ValueError(f"no parameter type for {value!r}")
    return v


def py(v):
    """(type name, Python value) of a ParameterValue."""
    t = v.type
    val = {
        T.PARAMETER_NOT_SET: None, T.PARAMETER_BOOL: v.bool_value,
        T.PARAMETER_INTEGER: v.integer_value, T.PARAMETER_DOUBLE: v.double_value,
        T.PARAMETER_STRING: v.string_value, T.PARAMETER_BYTE_ARRAY: list(v.byte_array_value),
        T.PARAMETER_BOOL_ARRAY: list(v.bool_array_value),
        T.PARAMETER_INTEGER_ARRAY: list(v.integer_array_value),
        T.PARAMETER_DOUBLE_ARRAY: list(v.double_array_value),
        T.PARAMETER_STRING_ARRAY: list(v.string_array_value),
    }.get(t)
    return TYPE_NAMES.get(t, str(t)), val


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--observer", default="/follower_1/observer")
    ap.add_argument("--agent", type=int, default=1)
    ap.add_argument("--netsim", default="/netsim")
    ap.add_argument("--eps", type=float, default=0.05)
    ap.add_argument("--call-timeout", type=float, default=10.0)
    ap.add_argument("--param", action="append", default=[],
                    help="NAME=VALUE (YAML): an override the launch was given (-p, --steps)")
    ap.add_argument("--result")
    a = ap.parse_args()

    sc = ic.load_scenario(a.scenario)
    for p in a.param:
        k, _, v = p.partition("=")
        sc[k] = ic.yaml.safe_load(v)
    nf = int(sc["topology.followers"])
    tau_bar = int(sc.get("network.tau_bar", 1))
    ns = ic.agent_ns(a.agent)
    node, ex = ic.start_node("interop_params")
    c = ic.Checks("interop_params")

    trig, est, stats, deliveries = {}, {}, [], []
    subs = [
        (node.create_subscription(TriggerStatus, f"{ns}/trigger",
                                  lambda m: trig.__setitem__(m.step, m), ic.DEEP), 1, "trigger"),
        (node.create_subscription(Estimate, f"{ns}/estimate",
                                  lambda m: est.__setitem__(m.step, m), ic.DEEP), 1, "estimate"),
        (node.create_subscription(LinkStatsArray, "/netsim/link_stats", stats.append, ic.DEEP), 1,
         "link_stats"),
    ]
    for i in range(1, nf + 1):
        subs.append((node.create_subscription(PacketDelivery, f"{ic.agent_ns(i)}/packets_in",
                                              deliveries.append, ic.DEEP), 1, "packets_in"))
    # The step the run is at when a set is answered (what the probe has read
    # may lag behind it: ic.RunClock).
    clock = ic.RunClock(node, sc)
    subs.append((clock.sub, 1, "start_time"))
    unmatched = ic.wait_matched(ex, subs, 30)
    c.check(not unmatched, "subscribed to the observer's and the relay's topics", f"{unmatched}")
    live = ic.spin_until(ex, lambda: len(trig) >= 30, 60)
    if not c.check(live, f"the run is going ({ns}/trigger arrives)", f"{len(trig)} steps"):
        return c.finish(a.result)

    def last_step():
        return max(trig) if trig else -1

    def last_delivery():
        return max((d.step for d in deliveries), default=-1)

    def answered_at(read):
        """The step the run is at as a set is answered (now): the run's clock,
        or the newest step the probe has read if that is later."""
        now = clock.step()
        c.note(f"set answered at step {now} of the run; the probe had read up to step {read}")
        return read if now is None else max(read, now)

    def call(client, req, timeout=None):
        """(response or None, seconds)."""
        t0 = time.monotonic()
        f = client.call_async(req)
        end = t0 + (timeout or a.call_timeout)
        while not f.done() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        return (f.result() if f.done() else None), time.monotonic() - t0

    clients = {}
    for who, kinds in [(a.observer, ["list", "get", "describe", "set"]), (a.netsim, ["get", "set"])]:
        for k in kinds:
            ty, srv = {"list": (ListParameters, "list_parameters"),
                       "get": (GetParameters, "get_parameters"),
                       "describe": (DescribeParameters, "describe_parameters"),
                       "set": (SetParameters, "set_parameters")}[k]
            cl = node.create_client(ty, f"{who}/{srv}")
            ok = cl.wait_for_service(timeout_sec=20.0)
            c.check(ok, f"{who}/{srv} ({ty.__name__}) is available")
            clients[(who, k)] = cl
    obs, net = a.observer, a.netsim

    def get(who, names, timeout=None):
        r, dt = call(clients[(who, "get")], GetParameters.Request(names=list(names)), timeout)
        return (None if r is None else [py(v) for v in r.values]), dt

    def set_(who, name, value):
        req = SetParameters.Request(parameters=[Parameter(name=name, value=pv(value))])
        r, dt = call(clients[(who, "set")], req)
        return (None if r is None else r.results[0]), dt

    # Warm-up: a service's first request waits for the server to match this
    # client (up to a heartbeat period); time it, then go on.
    warm = []
    for (who, k), cl in clients.items():
        req = {"list": ListParameters.Request(prefixes=["trigger"]),
               "get": GetParameters.Request(names=["steps"]),
               "describe": DescribeParameters.Request(names=["steps"]),
               "set": None}[k]
        if req is not None:
            r, dt = call(cl, req)
            warm.append((f"{who} {k}", None if r is None else round(dt, 3)))
    c.note(f"first calls (seconds, None = no answer in {a.call_timeout} s): {warm}")

    # ---- list with prefixes (a small answer)
    scenario_names = {k for k in sc if k not in ("start_time_ns",)}
    r, dt = call(clients[(obs, "list")], ListParameters.Request(prefixes=["system", "trigger"]))
    names_p = set(r.result.names) if r is not None else set()
    want_p = {n for n in scenario_names if n.startswith(("system.", "trigger."))}
    c.check(r is not None and want_p <= names_p,
            f"{obs}/list_parameters(prefixes=[system, trigger]) lists those parameters",
            "no response" if r is None else
            f"{len(names_p)} names in {dt:.3f} s, missing {sorted(want_p - names_p)}")

    # ---- get: every scenario parameter, a few per request, equals the file
    keys = sorted(scenario_names) + ["use_sim_time"]
    wrong, unanswered = [], []
    for i in range(0, len(keys), 6):
        chunk = keys[i:i + 6]
        vals, _ = get(obs, chunk)
        if vals is None:
            unanswered.append(chunk)
            continue
        for k, (tname, val) in zip(chunk, vals):
            expect = sc.get(k, False)
            etype, evalue = py(pv(expect))
            if (tname, val) != (etype, evalue):
                wrong.append((k, tname, val, "file:", etype, evalue))
    c.check(not wrong and not unanswered,
            f"{obs}/get_parameters returns the scenario file's value and type of every parameter",
            f"unanswered {unanswered}; differ {wrong[:6]}" if wrong or unanswered
            else f"{len(keys)} parameters")
    # ---- describe
    dnames = ["system.A", "trigger.eps", "use_sim_time", "trigger.law", "steps"]
    dwant = [T.PARAMETER_DOUBLE_ARRAY, T.PARAMETER_DOUBLE, T.PARAMETER_BOOL, T.PARAMETER_STRING,
             T.PARAMETER_INTEGER]
    r, dt = call(clients[(obs, "describe")], DescribeParameters.Request(names=dnames))
    got = [(d.name, d.type) for d in r.descriptors] if r is not None else None
    c.check(got == list(zip(dnames, dwant)),
            f"{obs}/describe_parameters gives each parameter's name and type",
            f"{got} want {list(zip(dnames, dwant))}" if got != list(zip(dnames, dwant)) else
            ", ".join(f"{n}: {TYPE_NAMES[t]}" for n, t in got))
    # read_only: what the node refuses at run time (trigger.* can change on an observer)
    ro_want = {"system.A": True, "trigger.eps": False, "use_sim_time": True,
               "trigger.law": False, "steps": True}
    ro_got = {d.name: d.read_only for d in r.descriptors} if r is not None else None
    c.check(ro_got == ro_want,
            f"{obs}/describe_parameters marks read-only exactly what cannot change at run time",
            f"{ro_got} want {ro_want}")

    # ---- trigger.eps := 0.05 takes effect
    before = last_step()
    res, dt = set_(obs, "trigger.eps", a.eps)
    at = answered_at(last_step())
    c.check(res is not None and res.successful, f"{obs}: set trigger.eps := {a.eps} succeeds",
            "no response" if res is None else f"reason '{res.reason}', {dt:.3f} s")
    vals, _ = get(obs, ["trigger.eps"])
    c.check(vals == [("PARAMETER_DOUBLE", a.eps)], f"{obs}: get trigger.eps gives {a.eps} after",
            f"{vals}")
    # ---- refusals
    for name, value, want_words in [("trigger.eps", -1.0, ["trigger.eps"]),
                                    ("system.A", [0.0, 0.0, 0.0, 0.0], ["system.A"]),
                                    ("trigger.eps", "high", [])]:
        res, _ = set_(obs, name, value)
        ok = (res is not None and not res.successful and res.reason.strip() != ""
              and all(w in res.reason for w in want_words))
        c.check(ok, f"{obs}: set {name} := {value!r} is refused with a reason",
                "no response" if res is None else
                f"successful={res.successful}, reason '{res.reason}'")
    vals, _ = get(obs, ["trigger.eps", "system.A"])
    c.check(vals == [("PARAMETER_DOUBLE", a.eps), py(pv(sc["system.A"]))],
            f"{obs}: the refused sets of trigger.eps and system.A changed nothing", f"{vals}")

    # The trigger messages: threshold = sigma ||x_hat|| + eps, eps = 0 before, a.eps after.
    ic.spin_until(ex, lambda: last_step() >= at + 120 and all(k in est for k in range(at, at + 120)),
                  20)
    eps0 = float(sc.get("trigger.eps", 0.0))
    d = {}
    for k, t in sorted(trig.items()):
        if k in est:
            xn = math.sqrt(sum(x * x for x in est[k].x_hat))
            d[k] = t.threshold - t.sigma * xn
    tol = 1e-12
    after = [k for k in d if abs(d[k] - a.eps) <= tol]
    k_eff = min(after) if after else None
    pre_bad = [(k, d[k]) for k in d if k <= before and abs(d[k] - eps0) > tol]
    post_bad = [(k, d[k]) for k in d if k_eff is not None and k >= k_eff and abs(d[k] - a.eps) > tol]
    mid_bad = [(k, d[k]) for k in d if k_eff is not None and before < k < k_eff
               and abs(d[k] - eps0) > tol]
    n_after = len([k for k in d if k_eff is not None and k >= k_eff])
    c.check(k_eff is not None and not pre_bad and not post_bad and not mid_bad
            and k_eff <= at + 50 and n_after >= 50,
            f"{ns}/trigger: threshold - sigma ||x_hat|| = {eps0} before the set, {a.eps} from step "
            f"{k_eff} on (set answered at step ~{at}), also after the refused sets",
            f"{len(d)} steps; first after-value step {k_eff}, {n_after} steps after; wrong before "
            f"{pre_bad[:3]}, between {mid_bad[:3]}, after {post_bad[:3]}")

    # ---- the relay: network.loss := 1.0
    vals, _ = get(net, ["network.loss"])
    c.check(vals == [("PARAMETER_DOUBLE", float(sc.get("network.loss", 0.0)))],
            f"{net}: get network.loss gives the file's value", f"{vals}")
    k_before = last_delivery()
    stats_before = [s for s in stats if s.step <= k_before]
    res, dt = set_(net, "network.loss", 1.0)
    k_set = answered_at(last_delivery())
    c.check(res is not None and res.successful, f"{net}: set network.loss := 1.0 succeeds",
            "no response" if res is None else f"reason '{res.reason}'")
    vals, _ = get(net, ["network.loss"])
    c.check(vals == [("PARAMETER_DOUBLE", 1.0)], f"{net}: get network.loss gives 1.0 after", f"{vals}")
    res, _ = set_(net, "network.loss", 1.5)
    c.check(res is not None and not res.successful and res.reason.strip(),
            f"{net}: set network.loss := 1.5 is refused with a reason",
            "no response" if res is None else f"successful={res.successful}, reason '{res.reason}'")
    margin = 50 + tau_bar  # steps the change may take to show in realtime

    def s_after(k):
        return next((s for s in sorted(stats, key=lambda s: s.step) if s.step >= k), None)
    ic.spin_until(ex, lambda: s_after(k_set + margin) is not None
                  and s_after(s_after(k_set + margin).step + 100) is not None
                  and sum(1 for d in deliveries if d.step >= k_set + margin) >= 50, 30)
    s0 = stats_before[-1] if stats_before else None
    s1 = s_after(k_set + margin)
    s2 = s_after(s1.step + 100) if s1 else None
    ok0 = s0 is not None and all(l.dropped == 0 for l in s0.links) and any(l.sent for l in s0.links)
    c.check(ok0, "/netsim/link_stats before the set: packets sent, none dropped",
            f"step {s0.step if s0 else None}")
    detail, ok = "", False
    if s1 and s2:
        l1 = {(l.channel, l.from_agent, l.to_agent): l for l in s1.links}
        grow = []
        for l in s2.links:
            k = (l.channel, l.from_agent, l.to_agent)
            grow.append((k, l.sent - l1[k].sent, l.dropped - l1[k].dropped))
        ok = all(ds == dd for _, ds, dd in grow) and any(ds > 0 for k, ds, _ in grow
                                                         if k[0] == "sensor")
        detail = f"steps {s1.step}..{s2.step}: (link, sent, dropped) growth {grow[:4]} ..."
    else:
        detail = f"no link statistics after step {k_set + margin}: {[s.step for s in stats]}"
    c.check(ok, "/netsim/link_stats after the set: every packet sent is dropped", detail)
    late = [d for d in deliveries if d.step >= k_set + margin]
    early = [d for d in deliveries if d.step <= k_before and d.packets]
    c.check(len(late) >= 50 and all(not d.packets for d in late) and early,
            "/follower_i/packets_in: deliveries carry packets before the set, none after",
            f"{len(early)} non-empty before step {k_before}; {len(late)} after step "
            f"{k_set + margin}, {sum(1 for d in late if d.packets)} of them non-empty")

    # ---- use_sim_time (host.rs: "fixed at start-up"), last: it may switch the node's clock
    res, _ = set_(obs, "use_sim_time", True)
    c.check(res is not None and not res.successful and "use_sim_time" in res.reason,
            f"{obs}: set use_sim_time := True is refused with a reason (rosnode/src/host.rs means to)",
            "no response" if res is None else f"successful={res.successful}, reason '{res.reason}'")
    if res is not None and res.successful:
        set_(obs, "use_sim_time", False)

    # ---- large answers, last and on fresh clients: an answer that does not fit
    # one datagram is lost, and the client that asked gets no answer after it.
    def fresh(ty, srv, warm_req):
        cl = node.create_client(ty, srv)
        cl.wait_for_service(timeout_sec=20.0)
        r, _ = call(cl, warm_req)  # a small answer first: the client is matched
        c.note(f"fresh client of {srv}: small warm-up request "
               f"{'answered' if r is not None else 'not answered'}")
        return cl
    want = {"system.A", "trigger.eps", "use_sim_time"}
    r, dt = call(fresh(ListParameters, f"{obs}/list_parameters",
                       ListParameters.Request(prefixes=["trigger"])), ListParameters.Request())
    names = set(r.result.names) if r is not None else set()
    c.check(r is not None and want <= names and scenario_names <= names,
            f"{obs}/list_parameters (no prefixes, depth 0: `ros2 param list`) lists the scenario's "
            f"parameters (system.A, trigger.eps, use_sim_time, ...)",
            f"no response in {a.call_timeout} s" if r is None else
            f"{len(names)} names in {dt:.3f} s, missing {sorted((want | scenario_names) - names)}")
    cl = fresh(GetParameters, f"{obs}/get_parameters", GetParameters.Request(names=["steps"]))
    r, dt = call(cl, GetParameters.Request(names=keys))
    c.check(r is not None and len(r.values) == len(keys),
            f"{obs}/get_parameters of all {len(keys)} parameters in one request answers",
            f"no response in {a.call_timeout} s" if r is None else f"{dt:.3f} s")
    r, dt = call(cl, GetParameters.Request(names=["steps"]))
    c.note(f"the same client asked again for one parameter: "
           f"{'answered' if r is not None else 'no answer'}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
