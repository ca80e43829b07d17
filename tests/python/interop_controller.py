#!/usr/bin/env python3
"""A follower's controller in rclpy + numpy, in place of the suite's
controller_node: `ftc launch SCENARIO --mode lockstep --external /follower_i/controller`.

    interop_controller.py --scenario params/paper_tuned.yaml --agent 2 \
        [--coupling-check C] [--bpe-check X] --up FILE --result FILE

Same topics and types as controller_node: in /follower_i/packets_in
(ftc_msgs/PacketDelivery, one per step from the relay), out
/follower_i/control (ftc_msgs/ControlSequence, when it recomputes) and
/ftc/step_done (StepDone with `sent` = sequences published that step),
READY on /ftc/ready as /follower_i/controller, /diagnostics as the suite's
nodes publish them. The control law is controller_node's (eqs. 13-14, 41,
with the prediction of eqs. 35-36): the gains, B^+ E (numpy pinv),
topology, pinning, coupling ('auto': the search of params/src/netloop.rs
best_coupling over the networked loop, recomputed here), tau_bar and feed-forward come from
the scenario file (PyYAML). Stop it with SIGTERM after the launch exits.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

import numpy as np  # noqa: E402
from ftc_msgs.msg import ControlSequence, PacketDelivery, StepDone  # noqa: E402


def spectral_radius(m):
    return float(max(abs(np.linalg.eigvals(m))))


def unique_eigs(ls):
    out = []
    for x in sorted(np.linalg.eigvalsh(ls)):
        if not out or abs(x - out[-1]) > 1e-9 * max(abs(x), 1.0):
            out.append(float(x))
    return out


def delay_support(sc, channel, tau_bar):
    """The delays a channel's law can give (tau_bar too if it reorders)."""
    def get(key, default=None):
        return sc.get(f"network.{channel}.{key}", sc.get(f"network.{key}", default))
    kind = get("delay", "uniform")
    if kind == "fixed":
        s = [int(get("delay_fixed"))]
    elif kind == "pmf":
        w = [float(x) for x in get("delay_pmf")]
        s = [t for t in range(1, tau_bar + 1) if w[t - 1] > 0.0]
    else:
        s = list(range(1, tau_bar + 1))
    if float(get("reorder", 0.0)) > 0.0 and tau_bar not in s:
        s.append(tau_bar)
    return s


def network_step(law, c, ts, ta, z):
    """One step of the networked loop (docs/model.md, "Stability of the
    networked loop"), relative to the leader, with exact estimates: per
    follower z = [x(k - ts), u(k - ts), ..., u(k + ta - 1)]. Written from
    the controller's own rules (this file's Law.step), independently of
    params/src/netloop.rs."""
    n, m, nf = law.n, law.m, len(law.adj)
    blk = n + (ts + ta) * m
    parts = [z[i * blk:(i + 1) * blk] for i in range(nf)]
    xs = [p[:n] for p in parts]
    us = [[p[n + t * m:n + (t + 1) * m] for t in range(ts + ta)] for p in parts]
    comp = law.prediction and law.delay_compensation
    idx = min(ta, law.tau_bar) if comp else 0

    def predicted(j):
        x = xs[j].copy()
        if law.prediction:
            for _ in range(ts):
                x = law.A @ x + law.B @ us[j][0]
        return x
    out = []
    for i in range(nf):
        nbrs = [j for j in range(nf) if j != i and law.adj[i][j] > 0.0]
        xi = predicted(i)
        xj = {j: predicted(j) for j in nbrs}
        for h in range(idx + 1):
            phi = law.pin[i] * xi
            for j in nbrs:
                phi = phi + law.adj[i][j] * (xi - xj[j])
            u = -c * (law.K @ phi)
            if h < idx:
                xi = law.A @ xi + law.B @ u
                for j in nbrs:
                    xj[j] = law.A @ xj[j] + law.B @ us[j][0]
        x_next = law.A @ xs[i] + law.B @ us[i][0]
        out.append(np.concatenate([x_next] + us[i][1:] + [u]))
    return np.concatenate(out)


def network_radius(law, c, pairs):
    """The worst radius of the loop over the delay pairs."""
    worst = 0.0
    for ts, ta in pairs:
        dim = len(law.adj) * (law.n + (ts + ta) * law.m)
        cols = [network_step(law, c, ts, ta, e) for e in np.eye(dim)]
        worst = max(worst, spectral_radius(np.array(cols).T))
    return worst


def best_coupling(law, pairs):
    """As `gains.coupling: auto` (params/src/netloop.rs best_coupling):
    the c in (0, 1] minimising the networked loop's worst radius, on a
    grid of 0.01, then of 0.001 around its best point."""
    best = (1.0, network_radius(law, 1.0, pairs))
    for i in range(1, 100):
        r = network_radius(law, i / 100, pairs)
        if r < best[1]:
            best = (i / 100, r)
    centre = round(best[0] * 1000)
    for i in range(max(centre - 9, 1), min(centre + 9, 1000) + 1):
        if i % 10 == 0:
            continue
        r = network_radius(law, i / 1000, pairs)
        if r < best[1]:
            best = (i / 1000, r)
    return best


class Law:
    """controller_node's Controller, in numpy."""

    def __init__(self, sc, me):
        n, m, qa = (int(sc[f"system.{k}"]) for k in ("n", "m", "qa"))
        self.n, self.m, self.qa = n, m, qa
        self.A = np.array(sc["system.A"], dtype=float).reshape(n, n)
        self.B = np.array(sc["system.B"], dtype=float).reshape(n, m)
        self.E = np.array(sc["system.E"], dtype=float).reshape(n, qa)
        self.K = np.array(sc["gains.K"], dtype=float).reshape(m, n)
        self.BpE = np.linalg.pinv(self.B) @ self.E
        adj, pin = ic.topology(sc)
        self.adj, self.pin = adj, pin
        adj_m = np.array(adj)
        ls = -adj_m + np.diag(adj_m.sum(axis=1) + np.array(pin))
        self.eigs = unique_eigs(ls)
        self.tau_bar = int(sc.get("network.tau_bar", 1))
        self.prediction = bool(sc.get("control.prediction", True))
        self.delay_compensation = bool(sc.get("control.delay_compensation", True))
        self.ftc = bool(sc.get("control.ftc", True))
        self.feedforward = bool(sc.get("control.feedforward", False))
        pairs = [(s, a) for s in delay_support(sc, "sensor", self.tau_bar)
                 for a in delay_support(sc, "actuator", self.tau_bar)]
        cpl = sc.get("gains.coupling", "auto")
        if cpl == "auto":
            self.coupling, self.rho_network = best_coupling(self, pairs)
        else:
            self.coupling = float(cpl)
            self.rho_network = network_radius(self, self.coupling, pairs)
        self.rho = max(spectral_radius(self.A - self.B @ self.K * (self.coupling * lam))
                       for lam in self.eigs)
        self.me = me
        self.sources = ic.sources(sc, me)
        self.weight = {j: (pin[me - 1] if j == 0 else 0.0 if j == me else adj[me - 1][j - 1])
                       for j in self.sources}
        self.held = {j: None for j in self.sources}  # j -> (stamp, x_hat, f_a_hat, u)
        self.fresh = False

    def receive(self, now, p):
        """accepted | stale | duplicate | unknown | future (as controller_node's Receive)."""
        if p.agent not in self.held:
            return "unknown"
        if p.stamp_step >= now:
            return "future"
        h = self.held[p.agent]
        if h is not None and h[0] == p.stamp_step:
            return "duplicate"
        if h is not None and h[0] > p.stamp_step:
            return "stale"
        self.held[p.agent] = (p.stamp_step, np.array(p.x_hat, dtype=float),
                              np.array(p.f_a_hat, dtype=float), np.array(p.u, dtype=float))
        self.fresh = True
        return "accepted"

    def advance(self, x, u, f):
        return self.A @ x + self.B @ u + self.E @ f

    def step(self, k):
        """U = [u(k|k), ..., u(k+tau_bar|k)] if news arrived and every source is known."""
        if not self.fresh or any(h is None for h in self.held.values()):
            return None
        self.fresh = False
        xbar = {}
        for j, (stamp, x, f, u) in self.held.items():
            xb = x.copy()
            if self.prediction:
                for _ in range(stamp, k):
                    xb = self.advance(xb, u, f)
            xbar[j] = xb
        seq = []
        horizon = self.tau_bar + 1 if self.prediction else 1
        for h in range(horizon):
            xi = xbar[self.me]
            phi = np.zeros(self.n)
            for j in self.sources:
                w = self.weight[j]
                if j == self.me or w == 0.0:
                    continue
                phi = phi + w * (xi - xbar[j])
            u = -self.coupling * (self.K @ phi)
            if self.ftc:
                u = u - self.BpE @ self.held[self.me][2]
            if self.feedforward and 0 in self.held:
                u = u + self.BpE @ self.held[0][2]
            seq.append(u)
            if self.prediction and h + 1 < horizon:
                for j in self.sources:
                    uj = u if j == self.me else self.held[j][3]
                    xbar[j] = self.advance(xbar[j], uj, self.held[j][2])
        while len(seq) < self.tau_bar + 1:
            seq.append(seq[0])
        return seq


def main():
    ap = ic.probe_parser()
    ap.add_argument("--agent", type=int, default=2)
    ap.add_argument("--steps", type=int, help="the run's steps (`ftc launch --steps`; default the scenario's)")
    ap.add_argument("--coupling-check", type=float, help="c as `ftc check` prints it")
    ap.add_argument("--bpe-check", type=float, help="B^+ E[0][0] as `ftc export` writes it")
    a = ap.parse_args()
    sc = ic.load_scenario(a.scenario)
    steps = a.steps if a.steps is not None else int(sc["steps"])
    sns = ic.sample_ns(sc)
    me = a.agent
    ns = ic.agent_ns(me)
    fqn = f"{ns}/controller"
    law = Law(sc, me)
    print(f"{fqn} in rclpy: sources {law.sources}, weights {law.weight}, c = {law.coupling} "
          f"(networked-loop radius {law.rho_network:.4f}, consensus radius {law.rho:.4f}), B^+E = {law.BpE.tolist()}, tau_bar {law.tau_bar}, "
          f"prediction {law.prediction}, ftc {law.ftc}, feedforward {law.feedforward}", flush=True)

    stop = ic.Stop()
    node, ex = ic.start_node(fqn)
    member = ic.Member(node, fqn, hardware_id=ic.agent_name(me), announce=False)
    cnt = member.counters
    for k in ("messages_in", "messages_out", "sequences", "arrivals_accepted", "arrivals_stale",
              "arrivals_duplicate", "arrivals_refused", "rejected", "repeats"):
        cnt[k] = 0
    pending = {}
    # "last": the relay's last delivery and whether it was taken. A lockstep
    # graph that does not move for a diagnostics period gets the relay's last
    # deliveries again (its republish after a stall); the same delivery again,
    # after it was taken, is such a copy: a repeat, not a refusal (as the
    # suite's controller_node counts it: rosnode's runner, `Copies`).
    state = {"next": 0, "order": [], "late": [], "last": None}

    def on_delivery(m):
        cnt["messages_in"] += 1
        last = state["last"]
        if last is not None and last[1] and m == last[0]:
            cnt["repeats"] += 1
            return
        taken = not (m.receiver != me or m.step < state["next"] or m.step in pending
                     or m.step >= steps)
        state["last"] = (m, taken)
        if not taken:
            cnt["rejected"] += 1
            state["late"].append((m.receiver, m.step))
            return
        pending[m.step] = m
    sub = node.create_subscription(PacketDelivery, f"{ns}/packets_in", on_delivery, ic.DEEP)
    ctl_pub = node.create_publisher(ControlSequence, f"{ns}/control", ic.STEP_PUB)
    done_pub = node.create_publisher(StepDone, "/ftc/step_done", ic.STEP_PUB)
    ic.touch(a.up)
    unmatched = ic.wait_matched(ex, [(sub, 1, f"{ns}/packets_in")], 60, stop)
    relay_matched = ic.spin_until(ex, lambda: ctl_pub.get_subscription_count() >= 1
                                  and done_pub.get_subscription_count() >= 1, 60, stop)
    member.start()

    def header(m, k):
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * sns, 1_000_000_000)
        m.header.frame_id = ic.agent_name(me)

    def process(k, d):
        for p in d.packets:
            r = law.receive(k, p)
            cnt["arrivals_" + ("refused" if r in ("unknown", "future") else r)] += 1
        sent = 0
        seq = law.step(k)
        if seq is not None:
            m = ControlSequence()
            header(m, k)
            m.agent, m.generation_step, m.horizon, m.m = me, k, law.tau_bar, law.m
            m.u = [float(x) for u in seq for x in u]
            ctl_pub.publish(m)
            cnt["sequences"] += 1
            cnt["messages_out"] += 1
            sent = 1
        dm = StepDone()
        header(dm, k)
        dm.node, dm.step, dm.sent = fqn, k, sent
        done_pub.publish(dm)
        cnt["messages_out"] += 1
        member.step(k)
        state["order"].append(k)
        if k == steps - 1:
            member.diagnostics()  # the launcher waits for last_step = steps - 1

    while not stop.requested:
        ex.spin_once(timeout_sec=0.05)
        while state["next"] in pending:
            k = state["next"]
            process(k, pending.pop(k))
            state["next"] = k + 1
    member.stop()

    c = ic.Checks("interop_controller")
    c.check(not unmatched and relay_matched, "matched the relay (packets_in, control, step_done)",
            f"{unmatched}, relay matched {relay_matched}")
    if a.coupling_check is not None:
        c.check(law.coupling == a.coupling_check,
                "coupling 'auto' computed here equals `ftc check`'s c",
                f"{law.coupling} vs {a.coupling_check}")
    if a.bpe_check is not None:
        c.check(abs(float(law.BpE[0, 0]) - a.bpe_check) <= 1e-12,
                "B^+ E (numpy pinv) equals `ftc export`'s", f"{law.BpE[0, 0]!r} vs {a.bpe_check!r}")
    c.check(state["order"] == list(range(steps)), f"ran every step 0..{steps - 1} once, in order",
            f"{len(state['order'])} steps, last {state['order'][-1:]}")
    c.check(cnt["sequences"] > 0 and cnt["arrivals_refused"] == 0 and cnt["rejected"] == 0,
            "published control sequences, refused no packet and no delivery",
            f"{cnt}, late/foreign deliveries {state['late'][:5]}")
    return c.finish(a.result, {"counters": cnt})


if __name__ == "__main__":
    sys.exit(main())
