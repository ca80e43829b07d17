#!/usr/bin/env python3
"""Vectorised numpy implementation of the reference simulation step.

The baseline of `ftc bench`: the same step as the Rust reference simulation
(`sim/src/lib.rs`, `Sim::step`), written the way a careful numpy user would
write it: every agent, link and controller of one step is handled by whole-
array operations (no Python loop over agents); the only Python loops inside
a step are over matrix columns, source slots, the control horizon
h = 0..tau_bar, delay steps 1..tau_bar and the (few) fault signals.

With a deterministic network it reproduces `ftc sim` bit for bit (the
products are summed in nalgebra's order, see "Arithmetic in the Rust
order"). With random delays or losses it draws from numpy's Generator
seeded with network.seed, not from the Rust per-link streams, so the
trajectories differ (the statistics do not).

Limits: fault shape `noise` is refused (its values come from the Rust
counter-based RNG). The exported JSON has one set of trigger parameters
(follower 1's) plus each agent's law; per-agent eps, sigma0, ... set in
node sections of a parameter file are not seen here.

Modes
-----
  --scenario S.json [--steps T] [--repeat R]
        benchmark: prints `agent-steps/s: X` (median of R runs, only the step
        loop timed, agent-steps = (N + 1) T, leader included), like `ftc bench`.
  --check TRAJECTORY.csv --scenario S.json
        equivalence: runs S (which must have a deterministic network: fixed
        delays, no loss, no reordering, no duplicates) and compares every
        column of every step and agent with `ftc sim`'s trajectory.csv;
        exit 0 and `equivalent: max abs diff X`, or exit 1 and the first
        mismatch.
  --write-yaml OUT.yaml --scenario S.json
        writes S as a ROS 2 parameter file that `ftc sim` / `ftc export`
        load back to the same scenario (used to check the bench ring, which
        `ftc bench --write-scenario` gives only as JSON).

Scenario JSON: the output of `ftc export` or `ftc bench --write-scenario`.

Equation numbers: eq. 3 plant, eqs. 5-8 observer, eqs. 10-12 trigger,
eqs. 13-14 / 41 control law, eqs. 15-18 delay compensator, eqs. 35-36
model predictor (docs/model.md / the paper).

Requires Python >= 3.11 and numpy (nothing else).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

NOISE_REFUSAL = (
    "fault shape 'noise' is not implemented by the numpy baseline (its values "
    "come from the Rust counter-based RNG); use another shape"
)


# --------------------------------------------------------------------------
# Arithmetic in the Rust order
# --------------------------------------------------------------------------
# Layout: structure of arrays. A vector quantity of every agent (or link) is
# stored component-major, shape (dim, count): x[j] is component j of all
# agents, contiguous, so each operation below is one numpy call over all
# agents with a fast inner loop (the state dimensions are tiny, 2 in the
# bench, while the agent count is large).
#
# The Rust cores use nalgebra's gemv, which adds one column at a time with
# no FMA: y = a_0 x_0, y = a_1 x_1 + y, ... Doing the same here (one
# broadcast multiply-add per column of the matrix) instead of a BLAS matmul
# gives the very same rounding, so --check can demand near bit-equality even
# where the closed loop amplifies rounding (a trigger test on its threshold).


def cols(M: np.ndarray, extra: int = 1) -> list[np.ndarray]:
    """The columns of M, shaped (rows, 1, ..) to broadcast against x[j] of
    shape (count,) (extra = 1) or (slots, count) (extra = 2)."""
    r = M.shape[0]
    return [np.ascontiguousarray(M[:, j]).reshape((r,) + (1,) * extra) for j in range(M.shape[1])]


def mv(x: np.ndarray, mc: list[np.ndarray]) -> np.ndarray:
    """M x for every agent (gemv with alpha = 1, beta = 0); x is (dim, ...)."""
    out = mc[0] * x[0]
    for j in range(1, len(mc)):
        out += mc[j] * x[j]
    return out


def mv_add(out: np.ndarray, x: np.ndarray, mc: list[np.ndarray]) -> np.ndarray:
    """out + M x, column by column (gemv with alpha = 1, beta = 1), in place."""
    for j in range(len(mc)):
        out += mc[j] * x[j]
    return out


def mv_sub(out: np.ndarray, x: np.ndarray, mc: list[np.ndarray]) -> np.ndarray:
    """out - M x, column by column (gemv with alpha = -1, beta = 1), in place."""
    for j in range(len(mc)):
        out -= mc[j] * x[j]
    return out


def padded_dim(max_dim: int) -> int:
    """ftc_params::model::padded_dim: the Rust vectors' padded length."""
    return 2 if max_dim <= 2 else 4 if max_dim <= 4 else 8 if max_dim <= 8 else max_dim


def norm_cols(x: np.ndarray, D: int) -> np.ndarray:
    """||x|| of every agent as nalgebra's norm() sums it at padded length D
    (zero padding; dot products of length 2 and 4 are special-cased)."""
    n = x.shape[0]
    sq = [x[i] * x[i] for i in range(n)]
    if D == n == 2:
        return np.sqrt(sq[0] + sq[1])
    z = np.zeros(x.shape[1])
    sq += [z] * (D - n)
    if D == 2:
        s = sq[0] + sq[1]
    elif D == 4:
        s = (sq[0] + sq[2]) + (sq[1] + sq[3])
    else:  # blocks of 8 with 8 accumulators, then the rest in order
        s = z.copy()
        i = 0
        while D - i >= 8:
            b = sq[i:i + 8]
            s = s + (b[0] + b[4])
            s = s + (b[1] + b[5])
            s = s + (b[2] + b[6])
            s = s + (b[3] + b[7])
            i += 8
        for t in sq[i:]:
            s = s + t
    return np.sqrt(s)


def dist_cols(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """||a - b|| of every agent (nalgebra's metric_distance: squares in order)."""
    d = a - b
    s = d[0] * d[0]
    for i in range(1, d.shape[0]):
        s += d[i] * d[i]
    return np.sqrt(s)


# --------------------------------------------------------------------------
# Scenario
# --------------------------------------------------------------------------


class ScenarioError(Exception):
    """A scenario the baseline cannot run (exit code 2, like `ftc`)."""


def _mat(rows, r: int, c: int) -> np.ndarray:
    a = np.array(rows, dtype=np.float64).reshape(r, c)
    return np.ascontiguousarray(a)


class Scenario:
    """The exported scenario JSON as numpy arrays."""

    def __init__(self, d: dict):
        self.raw = d
        dims = d["dims"]
        self.n, self.m, self.p = dims["n"], dims["m"], dims["p"]
        self.qa, self.qs = dims["qa"], dims["qs"]
        self.N = dims["followers"]
        self.na = self.N + 1
        n, m, p, qa, qs = self.n, self.m, self.p, self.qa, self.qs
        self.steps = int(d["steps"])
        self.A = _mat(d["A"], n, n)
        self.B = _mat(d["B"], n, m)
        self.C = _mat(d["C"], p, n)
        self.E = _mat(d["E"], n, qa)
        self.F = _mat(d["F"], p, qs)
        self.K = _mat(d["K"], m, n)
        self.L = _mat(d["L"], n, p)
        self.H = _mat(d["H"], qa, p)
        self.M1 = _mat(d["M1"], qs, p)
        self.M2 = _mat(d["M2"], qs, p)
        self.BpE = _mat(d["BpE"], m, qa)
        self.adjacency = _mat(d["adjacency"], self.N, self.N)
        self.pinning = np.array(d["pinning"], dtype=np.float64)
        self.coupling = float(d["coupling"])
        t = d["trigger"]
        self.trigger = t
        laws = t.get("per_agent_law") or [t["law"]] * self.na
        self.laws = list(laws)
        net = d["network"]
        self.tau_bar = int(net["tau_bar"])
        self.seed = int(net["seed"])
        self.sensor = net["sensor"]
        self.actuator = net["actuator"]
        c = d["control"]
        self.feedforward = bool(c["feedforward"])
        self.prediction = bool(c["prediction"])
        self.delay_compensation = bool(c["delay_compensation"])
        self.ftc = bool(c["ftc"])
        if c.get("packet_inputs", "held") != "held":
            raise ScenarioError(
                "control.packet_inputs: the baseline implements held inputs only"
            )
        self.x0 = _mat(d["x0"], self.na, n)
        self.x_hat0 = _mat(d["x_hat0"], self.na, n)
        self.f_a_hat0 = _mat(d["f_a_hat0"], self.na, qa)
        self.faults = list(d["faults"])
        for f in self.faults:
            if f["shape"] == "noise":
                raise ScenarioError(f"fault '{f.get('name', '?')}': {NOISE_REFUSAL}")
            if f["shape"] not in ("step", "ramp", "sine", "square", "exponential"):
                raise ScenarioError(f"fault '{f.get('name', '?')}': unknown shape {f['shape']!r}")

    @staticmethod
    def load(path: str) -> "Scenario":
        with open(path) as fh:
            return Scenario(json.load(fh))

    def sources(self, i: int) -> list[int]:
        """Scenario::sources: the agents whose packets controller i uses."""
        s = []
        if self.pinning[i - 1] > 0.0 or self.feedforward:
            s.append(0)
        for j in range(1, self.N + 1):
            if j == i or self.adjacency[i - 1, j - 1] > 0.0:
                s.append(j)
        return s

    def deterministic_network(self) -> str | None:
        """None if every packet has a fixed fate; else why not."""
        for name, ch in (("sensor", self.sensor), ("actuator", self.actuator)):
            if not (isinstance(ch["delay"], dict) and "fixed" in ch["delay"]):
                return f"network.{name} delay is {ch['delay']!r}, not fixed"
            loss = ch["loss"]
            if "bernoulli" not in loss or loss["bernoulli"] != 0.0:
                return f"network.{name} loss is {loss!r}, not bernoulli 0"
            if ch["reorder"] != 0.0 or ch["duplicate"] != 0.0:
                return f"network.{name} reorders or duplicates packets"
        return None


# --------------------------------------------------------------------------
# Links (netsim_node::Link), vectorised over the packets sent in one step
# --------------------------------------------------------------------------


class Channel:
    """The fate of packets on a set of links of one channel.

    Same model as netsim_node::Link::transmit (loss, Gilbert-Elliott state,
    delay distribution, reordering to tau_bar, duplicates), drawn from one
    numpy Generator for all links instead of the Rust per-link streams.
    """

    def __init__(self, params: dict, tau_bar: int, n_links: int, rng: np.random.Generator):
        self.tau_bar = tau_bar
        self.rng = rng
        delay = params["delay"]
        self.fixed = None
        self.cdf = None
        if delay == "uniform":
            pass
        elif isinstance(delay, dict) and "fixed" in delay:
            self.fixed = int(delay["fixed"])
        elif isinstance(delay, dict) and "pmf" in delay:
            w = np.array(delay["pmf"], dtype=np.float64)
            self.cdf = np.cumsum(w / w.sum())
        else:
            raise ScenarioError(f"unknown delay distribution {delay!r}")
        loss = params["loss"]
        self.p_loss = 0.0
        self.ge = None
        if "bernoulli" in loss:
            self.p_loss = float(loss["bernoulli"])
        else:
            self.ge = [float(v) for v in loss["gilbert_elliott"]]
            self.bad = np.zeros(n_links, dtype=bool)
        self.reorder = float(params["reorder"])
        self.duplicate = float(params["duplicate"])
        # No randomness at all: the common case of --check, and fast.
        self.deterministic = (
            self.fixed is not None
            and self.ge is None
            and self.p_loss == 0.0
            and self.reorder == 0.0
            and self.duplicate == 0.0
        )

    def _delay(self, u: np.ndarray) -> np.ndarray:
        if self.fixed is not None:
            return np.full(u.shape, self.fixed, dtype=np.int64)
        if self.cdf is None:  # uniform in 1..=tau_bar
            return 1 + np.minimum((u * self.tau_bar).astype(np.int64), self.tau_bar - 1)
        i = np.searchsorted(self.cdf, u, side="right")
        return 1 + np.minimum(i, len(self.cdf) - 1)

    def transmit(self, links: np.ndarray):
        """Fates of one packet on each of `links`: (links kept, delays) for the
        first copies and (links, delays) for the duplicates (None if none)."""
        cnt = links.shape[0]
        if self.deterministic:
            return links, self.fixed, None
        rng = self.rng
        keep = None
        if self.ge is not None:
            p_gb, p_bg, l_good, l_bad = self.ge
            u_state = rng.random(cnt)
            b = self.bad[links]
            b = np.where(b, u_state >= p_bg, u_state < p_gb)
            self.bad[links] = b
            keep = rng.random(cnt) >= np.where(b, l_bad, l_good)
        elif self.p_loss > 0.0:
            keep = rng.random(cnt) >= self.p_loss
        if keep is not None:
            links = links[keep]
            cnt = links.shape[0]
        d = self._delay(rng.random(cnt)) if self.fixed is None else self.fixed
        if self.reorder > 0.0:
            d = np.where(rng.random(cnt) < self.reorder, self.tau_bar, d)
        dup = None
        if self.duplicate > 0.0:
            dm = rng.random(cnt) < self.duplicate
            dl = links[dm]
            dup = (dl, self._delay(rng.random(dl.shape[0])))
        return links, d, dup


# --------------------------------------------------------------------------
# The simulation
# --------------------------------------------------------------------------


class NumpySim:
    """All agents, observers, triggers, controllers and links as arrays.

    Layouts (Na = N + 1 agents, agent 0 the leader; R = tau_bar + 1), every
    vector quantity component-major (see mv):
      plant/observer/trigger state   (dim, Na)
      packets sent, per agent        ring (dim, R, Na), slot k mod R
      controllers' sources           dense (S, N): slot s of the controller
                                     of follower c + 1, in Scenario::sources
                                     order; a slot is also the sensor link
                                     j -> i (padding: weight 0, never fed);
                                     link index l = c S + s
      sensor packets in flight       (R, N S) stamps, row (k + d) mod R
      control sequences              ring (m, R, N, R); in flight (R, N)
    """

    def __init__(self, sc: Scenario, record: bool = False, steps: int | None = None):
        self.sc = sc
        n, m, p, qa, qs = sc.n, sc.m, sc.p, sc.qa, sc.qs
        na, N, tb = sc.na, sc.N, sc.tau_bar
        R = tb + 1
        self.R = R
        self.k = 0
        self.D = padded_dim(max(n, m, p, qa, qs))
        # Matrices as column lists (see mv); *2 for (dim, S, count) arrays.
        self.Ac, self.Bc, self.Cc, self.Ec, self.Fc = (cols(M) for M in (sc.A, sc.B, sc.C, sc.E, sc.F))
        self.Lc, self.Hc, self.M1c, self.M2c = (cols(M) for M in (sc.L, sc.H, sc.M1, sc.M2))
        self.Ac2 = cols(sc.A, 2)
        # M1 C as the Rust loader computes it (a sum over p per entry).
        m1c = np.zeros((qs, n))
        for i in range(qs):
            for j in range(n):
                acc = 0.0
                for t in range(p):
                    acc += sc.M1[i, t] * sc.C[t, j]
                m1c[i, j] = acc
        self.M1Cc = cols(m1c)
        self.BpEc = cols(sc.BpE)
        # gemv(-c, K, phi, 0) multiplies (-c K_ij) phi_j.
        self.negcKc = cols((-sc.coupling) * sc.K)

        # Plant (eq. 3).
        self.x = sc.x0.T.copy()
        self.y = np.zeros((p, na))
        self.u = np.zeros((m, na))
        self.f_a = np.zeros((qa, na))
        self.f_s = np.zeros((qs, na))
        # Faults: few, evaluated as Python scalars.
        self.faults = []
        for f in sc.faults:
            self.faults.append(
                (
                    f["shape"],
                    int(f["agent"]),
                    f["kind"] == "actuator",
                    int(f["component"]),
                    int(f["onset"]),
                    None if f["end"] is None else int(f["end"]),
                    float(f["amplitude"]),
                    float(f["frequency"]),
                    float(f["phase"]),
                    float(f["offset"]),
                    int(f["period"]),
                    float(f["duty"]),
                    float(f["tau"]),
                )
            )
        self.fault_cells = sorted({(f[1], f[2], f[3]) for f in self.faults})

        # Delay compensator (eqs. 15-18); columns 1..N are the followers.
        self.comp_stamp = np.full(na, -1, dtype=np.int64)
        self.comp_seq = np.zeros((m, na, R))
        self.f_rows = np.arange(1, N + 1)

        # Observer (eqs. 5-8): what it predicted for the next step.
        self.xh_next = sc.x_hat0.T.copy()
        self.fah_next = sc.f_a_hat0.T.copy()
        self.v_next = np.zeros((qs, na))
        self.xh = self.xh_next
        self.fah = self.fah_next
        self.fsh = np.zeros((qs, na))

        # Trigger (eqs. 10-12; the predictive law's reference, eqs. 35-36).
        t = sc.trigger
        self.sigma = np.full(na, float(t["sigma0"]))
        self.sigma_k = self.sigma
        self.t_lambda, self.t_mu, self.t_h = float(t["lambda"]), float(t["mu"]), float(t["h"])
        self.t_eps = float(t["eps"])
        self.max_silence = int(t["max_silence"])
        laws = np.array(sc.laws)
        self.predictive = laws == "predictive"
        self.periodic = laws == "periodic"
        self.all_predictive = bool(self.predictive.all())
        self.any_predictive = bool(self.predictive.any())
        self.any_periodic = bool(self.periodic.any())
        self.ref = np.zeros((n, na))
        self.u_t = np.zeros((m, na))
        self.fa_t = np.zeros((qa, na))
        self.last_fire = np.full(na, -1, dtype=np.int64)
        self.err = np.zeros(na)
        self.fired = np.zeros(na, dtype=bool)

        # Packets D(k) = (agent, k, x_hat, f_a_hat, u), per slot and agent.
        self.pk_x = np.zeros((n, R, na))
        self.pk_fa = np.zeros((qa, R, na))
        self.pk_u = np.zeros((m, R, na))

        # Controllers' sources, dense (S, N), in Scenario::sources order.
        srcs = [sc.sources(i) for i in range(1, N + 1)]
        S = max(len(s) for s in srcs)
        self.S = S
        src = np.zeros((N, S), dtype=np.int64)
        w = np.zeros((N, S))
        valid = np.zeros((N, S), dtype=bool)
        me_slot = np.zeros(N, dtype=np.int64)
        lead_slot = np.full(N, -1, dtype=np.int64)
        for c, ss in enumerate(srcs):
            i = c + 1
            for s, j in enumerate(ss):
                src[c, s] = j
                valid[c, s] = True
                if j == 0:
                    w[c, s] = sc.pinning[c]
                    lead_slot[c] = s
                elif j == i:
                    w[c, s] = 0.0  # the own agent: x_i - x_i is not summed
                    me_slot[c] = s
                else:
                    w[c, s] = sc.adjacency[c, j - 1]
            src[c, len(ss):] = i  # padding: weight 0, never fed
        self.w = np.ascontiguousarray(w.T)  # (S, N)
        self.me_slot = me_slot
        self.lead_slot = np.maximum(lead_slot, 0)
        self.no_lead = lead_slot < 0
        self.any_lead = bool((lead_slot >= 0).any())
        Lf = N * S
        self.l_src = src.reshape(Lf)
        self.l_ctrl = np.repeat(np.arange(N), S)
        self.vl = np.flatnonzero(valid.reshape(Lf))  # the real sensor links
        self.vl_src = self.l_src[self.vl]
        # The packet held per source (eqs. 15-16: the newest stamp wins).
        self.h_stamp = np.where(valid.reshape(Lf), -1, 0).astype(np.int64)
        self.h_x = np.zeros((n, Lf))
        self.h_fa = np.zeros((qa, Lf))
        # Per held packet, the prediction x_bar(k | stamp) (eqs. 35-36), kept
        # current by one advance per step: the very recurrence the Rust
        # controller runs from the stamp to k when it computes, so the same
        # numbers. h_terms = [B_j u_j .., E_j f_a_j ..], the columns it adds.
        self.x_pred = np.zeros((n, Lf))
        self.h_terms = np.zeros((m + qa, n, Lf))
        self.fresh = np.zeros(N, dtype=bool)
        self.all_ready = False
        self.s_due = np.full((R, Lf), -1, dtype=np.int64)
        self.s_pending = [0] * R  # packets scheduled per row of s_due
        self.slot_ar = np.arange(S)[:, None]

        # Control sequences U = [u(k|k) .. u(k + tau_bar|k)].
        self.H_len = R if sc.prediction else 1
        self.ctl_ring = np.zeros((m, R, N, R))
        self.a_due = np.full((R, N), -1, dtype=np.int64)
        self.a_pending = [0] * R

        rng = np.random.default_rng(sc.seed)
        self.sensor = Channel(sc.sensor, tb, Lf, rng)
        self.actuator = Channel(sc.actuator, tb, N, rng)

        # What the Rust step loop also accumulates: ||x_i - x_0||, counts.
        self.track_sumsq = np.zeros(N)
        self.track_max = np.zeros(N)
        self.follower_tx = 0
        self.control_packets = 0

        self.record = record
        if record:
            T = sc.steps if steps is None else steps
            self.cols = (
                [f"x_{i}" for i in range(n)] + [f"y_{i}" for i in range(p)]
                + [f"u_{i}" for i in range(m)] + [f"x_hat_{i}" for i in range(n)]
                + [f"f_a_{i}" for i in range(qa)] + [f"f_a_hat_{i}" for i in range(qa)]
                + [f"f_s_{i}" for i in range(qs)] + [f"f_s_hat_{i}" for i in range(qs)]
                + ["triggered", "sigma", "err_norm"]
            )
            self.rec = np.zeros((T, na, len(self.cols)))

    # ---------------------------------------------------------------- faults
    def _faults(self, k: int) -> None:
        """f_a(k), f_s(k) (agent_node::fault_value); faults on one cell add up."""
        f_a, f_s = self.f_a, self.f_s
        for agent, act, comp in self.fault_cells:
            (f_a if act else f_s)[comp, agent] = 0.0
        for shape, agent, act, comp, onset, end, amp, freq, phase, off, period, duty, tau in self.faults:
            if k < onset or (end is not None and k >= end):
                v = 0.0
            else:
                dk = float(k - onset)
                if shape == "step":
                    s = amp
                elif shape == "ramp":
                    s = amp * dk
                elif shape == "sine":
                    s = amp * math.sin(freq * dk + phase)
                elif shape == "square":
                    s = amp if float((k - onset) % period) < duty * float(period) else 0.0
                else:  # exponential
                    s = amp * (1.0 - math.exp(-dk / tau))
                v = off + s
            (f_a if act else f_s)[comp, agent] += v

    def _advance(self, x: np.ndarray, u: np.ndarray, fa: np.ndarray) -> np.ndarray:
        """A x + B u + E f_a, column by column (Model::advance): the plant
        (eq. 3) and the nominal predictor (eq. 35) alike."""
        out = mv(x, self.Ac)
        mv_add(out, u, self.Bc)
        return mv_add(out, fa, self.Ec)

    def _schedule(self, ch: Channel, due: np.ndarray, pending: list, k: int, links: np.ndarray) -> None:
        """Hands one packet per link, stamped k, to the relay (netsim_node::Wheel):
        due at k + d in row (k + d) mod R. A row holds one stamp per link: a
        later send overwrites an earlier one due the same step, which the
        receiver would have ignored as older anyway."""
        kept, d, dup = ch.transmit(links)
        R = self.R
        if isinstance(d, int):
            if kept.size:
                r = (k + d) % R
                due[r, kept] = k
                pending[r] += kept.size
        else:
            rows = (k + d) % R
            due[rows, kept] = k
            for r in np.unique(rows).tolist():
                pending[r] += 1
        if dup is not None and dup[0].size:
            rows = (k + dup[1]) % R
            due[rows, dup[0]] = k
            for r in np.unique(rows).tolist():
                pending[r] += 1

    # ------------------------------------------------------------------ step
    def step(self) -> None:
        k = self.k
        R = self.R
        slot = k % R
        sc = self.sc
        tb = sc.tau_bar
        N = sc.N
        pred = sc.prediction
        Ac = self.Ac

        # ---- 1. The relay delivers what is due at k.
        if pred:
            # Every held prediction x_bar(k-1 | stamp) -> x_bar(k | stamp) (eq. 35).
            xp = mv(self.x_pred, Ac)
            for term in self.h_terms:
                xp += term
            self.x_pred = xp
        # Sensor packets (eqs. 15-16): of the stamps due on a link only the
        # newest can be accepted, and only if newer than the one held.
        if self.s_pending[slot]:
            self.s_pending[slot] = 0
            due = self.s_due[slot]
            arr = (due >= 0).nonzero()[0]
            st = due[arr]
            due.fill(-1)
            acc = st > self.h_stamp[arr]
            if not acc.all():
                arr, st = arr[acc], st[acc]
            if arr.size:
                self.h_stamp[arr] = st
                r = st % R
                s_ag = self.l_src[arr]
                hx = self.pk_x[:, r, s_ag]
                hfa = self.pk_fa[:, r, s_ag]
                self.h_x[:, arr] = hx
                self.h_fa[:, arr] = hfa
                self.fresh[self.l_ctrl[arr]] = True
                if pred:
                    hu = self.pk_u[:, r, s_ag]
                    terms = np.stack(
                        [c * hu[j] for j, c in enumerate(self.Bc)]
                        + [c * hfa[j] for j, c in enumerate(self.Ec)]
                    )
                    self.h_terms[:, :, arr] = terms
                    # Bring each new packet from its stamp to k (eqs. 35-36).
                    d = k - st
                    xb = hx
                    for t in range(int(d.max())):
                        nx = mv(xb, Ac)
                        for term in terms:
                            nx += term
                        xb = np.where(d > t, nx, xb)
                    self.x_pred[:, arr] = xb
        # Control sequences (eqs. 15-16): the newest stamp is the one applied.
        if self.a_pending[slot]:
            self.a_pending[slot] = 0
            adue = self.a_due[slot]
            carr = (adue >= 0).nonzero()[0]
            st = adue[carr]
            adue.fill(-1)
            ag = carr + 1
            acc = st > self.comp_stamp[ag]
            if not acc.all():
                carr, ag, st = carr[acc], ag[acc], st[acc]
            self.comp_stamp[ag] = st
            self.comp_seq[:, ag, :] = self.ctl_ring[:, st % R, carr, :]

        x = self.x

        # ---- 2. Agents: u(k) = U[min(k - k*, tau_bar)] (eq. 18), y(k) (eq. 3).
        u = np.zeros((sc.m, sc.na))  # the leader's u is 0
        if sc.delay_compensation:
            idx = np.minimum(k - self.comp_stamp[1:], tb)
        else:
            idx = np.zeros(N, dtype=np.int64)
        # Before any sequence has arrived comp_seq is still all zeros, so this
        # gives u = 0 there as well.
        u[:, 1:] = self.comp_seq[:, self.f_rows, idx]
        self.u = u
        self._faults(k)
        y = mv(x, self.Cc)  # y = C x + F f_s
        mv_add(y, self.f_s, self.Fc)
        self.y = y

        # ---- 3. Observer (eqs. 5-8): last step's prediction is the estimate.
        xh, fah = self.xh_next, self.fah_next
        self.xh, self.fah = xh, fah
        if k == 0:
            fsh = np.zeros_like(self.fsh)  # f_s_hat(0) = 0
        else:
            fsh = mv_sub(self.v_next, y, self.M1c)  # eq. 8: V - M1 y
        self.fsh = fsh
        delta = mv_sub(y.copy(), xh, self.Cc)  # delta = y - C x_hat - F f_s_hat
        mv_sub(delta, fsh, self.Fc)
        pp = self._advance(xh, u, fah)  # p = A x_hat + B u + E f_a_hat
        vn = mv(pp, self.M1Cc)  # eq. 6: V(k+1) = M1 C p + M2 delta
        self.v_next = mv_add(vn, delta, self.M2c)
        self.xh_next = mv_add(pp, delta, self.Lc)  # eq. 5: p + L delta
        self.fah_next = mv_add(fah.copy(), delta, self.Hc)  # eq. 7: f_a_hat + H delta

        # ---- Trigger (eqs. 10-12).
        sigma = self.sigma
        if k == 0:
            err = np.zeros(sc.na)
            fired = np.ones(sc.na, dtype=bool)  # the first step always sends
        else:
            ref = self.ref
            if self.any_predictive:
                # x_bar(k | k_t) = A x_bar + B u(k_t) + E f_a_hat(k_t)  (eqs. 35-36)
                nr = self._advance(ref, self.u_t, self.fa_t)
                if self.all_predictive:
                    ref = nr
                else:
                    ref = np.where(self.predictive, nr, ref)
                self.ref = ref
            err = dist_cols(ref, xh)  # ||e||, e = x_bar - x_hat (eq. 10)
            thr = sigma * norm_cols(xh, self.D) + self.t_eps
            fired = err >= thr  # eq. 11, with the floor eps
            if self.any_periodic:
                fired |= self.periodic
            if self.max_silence > 0:
                fired |= (k - self.last_fire) >= self.max_silence
        self.err, self.fired = err, fired
        # eq. 12 (Euler): sigma(k+1) = sigma + h (-lambda sigma + mu ||e||)
        self.sigma = sigma + self.t_h * (-self.t_lambda * sigma + self.t_mu * err)
        self.sigma_k = sigma
        np.copyto(self.ref, xh, where=fired)
        np.copyto(self.u_t, u, where=fired)
        np.copyto(self.fa_t, fah, where=fired)
        self.last_fire[fired] = k
        self.follower_tx += int(np.count_nonzero(fired[1:]))
        # Packets: every agent's slot k mod R may be overwritten (whatever is
        # stamped k - R or older was delivered by k - 1).
        self.pk_x[:, slot] = xh
        self.pk_fa[:, slot] = fah
        self.pk_u[:, slot] = u
        links = self.vl[fired[self.vl_src]]
        if links.size:
            self._schedule(self.sensor, self.s_due, self.s_pending, k, links)

        # ---- 4. Controllers: on news, with every source known, compute U.
        if not self.all_ready:
            ready = (self.h_stamp >= 0).reshape(N, self.S).all(axis=1)
            self.all_ready = bool(ready.all())
            go = self.fresh & ready
        else:
            go = self.fresh
        act = np.flatnonzero(go)
        if act.size:
            self.fresh[act] = False
            self._compute(k, act, slot)

        # ---- 5. Record, metrics, then x(k+1) = A x + B u + E f_a  (eq. 3).
        if self.record:
            self._record(k)
        tr = dist_cols(x[:, 1:], x[:, 0:1])  # ||x_i(k) - x_0(k)||
        self.track_sumsq += tr * tr
        np.maximum(self.track_max, tr, out=self.track_max)
        self.x = self._advance(x, u, self.f_a)
        self.k = k + 1

    def _compute(self, k: int, act: np.ndarray, slot: int) -> None:
        """The control law (eqs. 13-14, 41) over the predictor's horizon, for
        the controllers `act`, vectorised over them and their sources."""
        sc = self.sc
        m = sc.m
        nA = act.shape[0]
        li = act * self.S + self.slot_ar  # (S, nA) link indices
        pred = sc.prediction
        xb = (self.x_pred if pred else self.h_x)[:, li]  # x_bar(k), (n, S, nA)
        w = self.w[:, act]  # (S, nA)
        ar = np.arange(nA)
        me = self.me_slot[act]
        fa = self.h_fa[:, li]  # (qa, S, nA)
        # B^+E f_a_hat_i and B^+E f_a_hat_0, column by column (eqs. 13, 41).
        fa_me = fa[:, me, ar]
        t_me = [c * fa_me[j] for j, c in enumerate(self.BpEc)] if sc.ftc else []
        t_ld = []
        if sc.feedforward and self.any_lead:
            fa_ld = fa[:, self.lead_slot[act], ar]
            fa_ld[:, self.no_lead[act]] = 0.0  # adds exact zeros where unpinned
            t_ld = [c * fa_ld[j] for j, c in enumerate(self.BpEc)]
        H = self.H_len
        seq = np.empty((m, nA, self.R))
        if pred:
            terms = self.h_terms[:, :, li]  # (m + qa, n, S, nA)
        S = self.S
        for h in range(H):
            xi = xb[:, me, ar]  # (n, nA)
            # phi_i = sum_j a_ij (x_i - x_j) + g_i (x_i - x_0), sources in order (eq. 14)
            phi = w[0] * (xi - xb[:, 0])
            for s in range(1, S):
                phi += w[s] * (xi - xb[:, s])
            uh = mv(phi, self.negcKc)  # u_i = -c K phi_i   (eq. 13)
            for t in t_me:
                uh -= t  # - B^+E f_a_hat_i   (eq. 41)
            for t in t_ld:
                uh += t  # + B^+E f_a_hat_0   (feed-forward)
            seq[:, :, h] = uh
            if pred and h + 1 < H:
                # Advance the predictions one step (eqs. 35-36): the own agent
                # with u_h, the others with the u of their packets.
                nx = mv(xb, self.Ac2)
                for j in range(m):
                    tj = terms[j].copy()
                    tj[:, me, ar] = self.Bc[j] * uh[j]
                    nx += tj
                for j in range(m, m + sc.qa):
                    nx += terms[j]
                xb = nx
        if not pred:
            seq[:, :, 1:] = seq[:, :, :1]  # eq. 13 on held values, every delay
        self.ctl_ring[:, slot, act, :] = seq
        self.control_packets += nA
        self._schedule(self.actuator, self.a_due, self.a_pending, k, act)

    def _record(self, k: int) -> None:
        row = self.rec[k]
        c = 0
        for a in (self.x, self.y, self.u, self.xh, self.f_a, self.fah, self.f_s, self.fsh):
            w = a.shape[0]
            row[:, c:c + w] = a.T
            c += w
        row[:, c] = self.fired
        row[:, c + 1] = self.sigma_k
        row[:, c + 2] = self.err

    def run(self, steps: int) -> None:
        step = self.step
        for _ in range(steps):
            step()


# --------------------------------------------------------------------------
# Modes
# --------------------------------------------------------------------------


def bench(sc: Scenario, steps: int, repeat: int) -> None:
    agent_steps = sc.na * steps
    rates = []
    tx = 0.0
    for _ in range(max(1, repeat)):
        sim = NumpySim(sc)
        t = time.perf_counter()  # only the step loop is timed
        sim.run(steps)
        dt = time.perf_counter() - t
        rates.append(agent_steps / dt)
        tx = sim.follower_tx / (sc.N * steps)
    rates.sort()
    print(
        f"runs: {len(rates)}, agent-steps per run: {agent_steps}, "
        f"follower transmission rate: {100 * tx:.1f}%, best: {rates[-1]:.3e}"
    )
    print(f"agent-steps/s: {rates[len(rates) // 2]:.0f}")


def check(sc: Scenario, csv_path: str) -> int:
    why = sc.deterministic_network()
    if why:
        print(
            f"error: --check needs a deterministic network ({why}); export and run with "
            "-p network.delay:=fixed -p network.delay_fixed:=1 -p network.loss:=0.0",
            file=sys.stderr,
        )
        return 2
    with open(csv_path) as fh:
        header = fh.readline().strip().split(",")
    ref = np.loadtxt(csv_path, delimiter=",", skiprows=1, ndmin=2)
    na = sc.na
    if ref.shape[0] % na:
        print(f"error: {csv_path}: {ref.shape[0]} rows is not a multiple of {na} agents", file=sys.stderr)
        return 1
    T = ref.shape[0] // na
    sim = NumpySim(sc, record=True, steps=T)
    want_header = ["step", "agent"] + sim.cols
    if header != want_header:
        print(f"error: header {header} != expected {want_header}", file=sys.stderr)
        return 1
    sim.run(T)
    ours = sim.rec.reshape(T * na, -1)
    steps_col = np.repeat(np.arange(T), na)
    agent_col = np.tile(np.arange(na), T)
    if not (np.array_equal(ref[:, 0], steps_col) and np.array_equal(ref[:, 1], agent_col)):
        print("mismatch: the (step, agent) columns are not in step-major order", file=sys.stderr)
        return 1
    theirs = ref[:, 2:]
    diff = np.abs(ours - theirs)
    tol = 1e-9 * np.maximum(1.0, np.abs(theirs))
    bad = ~(diff <= tol)  # NaN counts as a mismatch
    if bad.any():
        r, c = np.argwhere(bad)[0]
        print(
            f"mismatch at step {r // na}, agent {r % na}, column {sim.cols[c]}: "
            f"numpy {float(ours[r, c])!r} vs rust {float(theirs[r, c])!r} (diff {float(diff[r, c]):.3e})"
        )
        return 1
    print(f"equivalent: max abs diff {diff.max():.3e} ({T} steps x {na} agents x {len(sim.cols)} columns)")
    return 0


def _flat(a) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.asarray(a, dtype=np.float64).ravel()) + "]"


def write_yaml(sc: Scenario, out: str) -> None:
    """The scenario as a ROS 2 parameter file that loads back to the same values."""
    d = sc.raw
    t = d["trigger"]
    if len(set(sc.laws)) != 1:
        raise ScenarioError("--write-yaml: per-agent trigger laws are not supported")
    L = []
    add = L.append
    add("/**:")
    add("  ros__parameters:")
    add(f"    name: {d['name']}")
    add(f"    steps: {sc.steps}")
    # Already validated when exported; the JSON does not say whether it
    # needed allow_unstable (paper_as_printed does), and it changes nothing else.
    add("    allow_unstable: true")
    add("    system:")
    for k in ("n", "m", "p", "qa", "qs"):
        add(f"      {k}: {d['dims'][k]}")
    for k in ("A", "B", "C", "E", "F"):
        add(f"      {k}: {_flat(d[k])}")
    add("    topology:")
    add(f"      followers: {sc.N}")
    add(f"      adjacency: {_flat(sc.adjacency)}")
    add(f"      pinning: {_flat(sc.pinning)}")
    add("    gains:")
    for k in ("K", "L", "H", "M2"):
        add(f"      {k}: {_flat(d[k])}")
    add(f"      coupling: {sc.coupling!r}")
    add("    trigger:")
    add(f"      law: {sc.laws[0]}")
    for k in ("lambda", "mu", "h", "sigma0", "eps"):
        add(f"      {k}: {float(t[k])!r}")
    add(f"      max_silence: {int(t['max_silence'])}")

    def channel(prefix: str, ch: dict) -> None:
        dl = ch["delay"]
        if dl == "uniform":
            add(f"{prefix}delay: uniform")
        elif "fixed" in dl:
            add(f"{prefix}delay: fixed")
            add(f"{prefix}delay_fixed: {int(dl['fixed'])}")
        else:
            add(f"{prefix}delay: pmf")
            add(f"{prefix}delay_pmf: {_flat(dl['pmf'])}")
        lo = ch["loss"]
        if "bernoulli" in lo:
            add(f"{prefix}loss_model: bernoulli")
            add(f"{prefix}loss: {float(lo['bernoulli'])!r}")
        else:
            g = lo["gilbert_elliott"]
            add(f"{prefix}loss_model: gilbert_elliott")
            for name, v in zip(("p_good_bad", "p_bad_good", "loss_good", "loss_bad"), g):
                add(f"{prefix}burst.{name}: {float(v)!r}")
        add(f"{prefix}reorder: {float(ch['reorder'])!r}")
        add(f"{prefix}duplicate: {float(ch['duplicate'])!r}")

    add("    network:")
    add(f"      tau_bar: {sc.tau_bar}")
    add(f"      seed: {sc.seed}")
    # The shared network.* defaults (so -p network.delay:=... reaches both
    # channels), plus the actuator's own values only where they differ.
    channel("      ", sc.sensor)
    if sc.actuator != sc.sensor:
        add("      actuator:")
        channel("        ", sc.actuator)
    add("    control:")
    for k in ("feedforward", "prediction", "delay_compensation", "ftc"):
        add(f"      {k}: {'true' if d['control'][k] else 'false'}")
    add("    initial:")
    add(f"      x: {_flat(sc.x0)}")
    add(f"      x_hat: {_flat(sc.x_hat0)}")
    add(f"      f_a_hat: {_flat(sc.f_a_hat0)}")
    if sc.faults:
        add("    faults:")
        for i, f in enumerate(sc.faults):
            add(f"      {f.get('name') or f'fault{i}'}:")
            for k in ("agent", "kind", "component", "shape", "onset"):
                add(f"        {k}: {f[k]}")
            add(f"        end: {-1 if f['end'] is None else int(f['end'])}")
            for k in ("amplitude", "frequency", "phase", "offset", "duty", "tau"):
                add(f"        {k}: {float(f[k])!r}")
            add(f"        period: {int(f['period'])}")
            add(f"        seed: {int(f['seed'])}")
    with open(out, "w") as fh:
        fh.write("\n".join(L) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, help="scenario JSON (ftc export / ftc bench --write-scenario)")
    ap.add_argument("--steps", type=int, help="steps per run (default: the scenario's)")
    ap.add_argument("--repeat", type=int, default=5, help="runs; the median is reported")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--check", metavar="TRAJECTORY_CSV", help="compare with ftc sim's trajectory.csv")
    g.add_argument("--write-yaml", metavar="OUT", help="write the scenario as a parameter file")
    a = ap.parse_args(argv)
    try:
        sc = Scenario.load(a.scenario)
        if a.check:
            return check(sc, a.check)
        if a.write_yaml:
            write_yaml(sc, a.write_yaml)
            return 0
        bench(sc, a.steps or sc.steps, a.repeat)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
