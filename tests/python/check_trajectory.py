#!/usr/bin/env python3
"""Independent recomputation of an ftc-mas run from its trajectory.csv.

Pure Python 3 standard library (no numpy), so it runs on a bare CI machine.

    check_trajectory.py --scenario S.json --trajectory DIR/trajectory.csv

S.json is what `ftc export SCENARIO.yaml --json S.json` writes (with the same
`-p` overrides and flags as the `ftc sim` run that wrote DIR). For every agent
and step it checks, against the model of docs/model.md:

  structure  the header and the (step, agent) rows are what the dimensions say
  plant      x(0) = x0, x(k+1) = A x(k) + B u(k) + E f_a(k)
  output     y(k) = C x(k) + F f_s(k)
  faults     f_a(k), f_s(k) = the sum of the scenario's fault signals
  observer   x_hat, f_a_hat, f_s_hat of eqs. (5)-(8), run from the CSV's y, u
  trigger    triggered, sigma, err_norm of eqs. (10)-(12) (laws paper,
             predictive, periodic), run from this script's own estimates

Tolerance: |a - b| <= 1e-9 * max(1, |a|, |b|). The arithmetic follows the
Rust cores' order of operations (nalgebra gemv: column by column; the norm's
pairing for padded sizes 2 and 4), so on the shipped scenarios the match is
usually bit for bit; the "max err" printed is the largest scaled difference.

Exit status: 0 when every check passes (one summary line per check), 1 on the
first mismatch of any check (agent, step, column, expected, got), 2 on bad
usage or unreadable input.
"""

import argparse
import csv
import json
import math
import sys

RTOL = 1e-9


# ---------------------------------------------------------------- arithmetic
# Tiny helpers on lists. Sums run left to right over the real (unpadded)
# columns, as nalgebra's gemv does (its padded columns only add zeros).


def mv(m, v):
    """m v, starting from the first product (gemv with beta = 0)."""
    out = []
    for row in m:
        acc = row[0] * v[0]
        for j in range(1, len(v)):
            acc = acc + row[j] * v[j]
        out.append(acc)
    return out


def mv_add(acc, m, v, alpha=1.0):
    """acc + alpha m v, accumulated column by column (gemv with beta = 1)."""
    out = list(acc)
    for i, row in enumerate(m):
        a = out[i]
        for j in range(len(v)):
            a = (alpha * row[j]) * v[j] + a
        out[i] = a
    return out


def mm(a, b):
    """a b, each column as a gemv of a (nalgebra's small-matrix gemm)."""
    rows, inner, cols = len(a), len(b), len(b[0]) if b else 0
    return [[_dot_seq([a[i][k] for k in range(inner)], [b[k][j] for k in range(inner)])
             for j in range(cols)] for i in range(rows)]


def _dot_seq(x, y):
    acc = x[0] * y[0]
    for i in range(1, len(x)):
        acc = acc + x[i] * y[i]
    return acc


def advance(mdl, x, u, f_a):
    """A x + B u + E f_a (Model::advance)."""
    out = mv(mdl["A"], x)
    out = mv_add(out, mdl["B"], u)
    return mv_add(out, mdl["E"], f_a)


def padded_dim(max_dim):
    if max_dim <= 2:
        return 2
    if max_dim <= 4:
        return 4
    if max_dim <= 8:
        return 8
    return max_dim


def norm(v, d):
    """||v|| as nalgebra computes it for a vector padded to length d."""
    x = list(v) + [0.0] * (d - len(v))
    sq = [t * t for t in x]
    if d == 2:
        s = sq[0] + sq[1]
    elif d == 3:
        s = sq[0] + sq[1] + sq[2]
    elif d == 4:
        s = (sq[0] + sq[2]) + (sq[1] + sq[3])
    else:
        # the 8-way unrolled loop of nalgebra's dot product
        s, i = 0.0, 0
        acc = [0.0] * 8
        while d - i >= 8:
            for j in range(8):
                acc[j] = acc[j] + sq[i + j]
            i += 8
        s = s + (acc[0] + acc[4])
        s = s + (acc[1] + acc[5])
        s = s + (acc[2] + acc[6])
        s = s + (acc[3] + acc[7])
        for k in range(i, d):
            s = s + sq[k]
    return math.sqrt(s)


def distance(a, b):
    """||a - b||, summed left to right (nalgebra's metric_distance)."""
    acc = 0.0
    for x, y in zip(a, b):
        t = x - y
        acc = acc + t * t
    return math.sqrt(acc)


def scaled_err(a, b):
    """|a - b| / max(1, |a|, |b|); 0 when equal (including inf == inf, NaN ~ NaN)."""
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if math.isnan(a) or math.isnan(b) or math.isinf(a) or math.isinf(b):
        return math.inf
    return abs(a - b) / max(1.0, abs(a), abs(b))


# ---------------------------------------------------------------- faults


def fault_value(f, k):
    """One fault signal at step k (agent_node::fault_value); None for noise."""
    if k < f["onset"] or (f["end"] is not None and k >= f["end"]):
        return 0.0
    dk = float(k - f["onset"])
    shape, a = f["shape"], f["amplitude"]
    if shape == "step":
        s = a
    elif shape == "ramp":
        s = a * dk
    elif shape == "sine":
        s = a * math.sin(f["frequency"] * dk + f["phase"])
    elif shape == "square":
        s = a if float((k - f["onset"]) % f["period"]) < f["duty"] * float(f["period"]) else 0.0
    elif shape == "exponential":
        s = a * (1.0 - math.exp(-dk / f["tau"]))
    elif shape == "noise":
        return None
    else:
        raise ValueError("unknown fault shape %r" % shape)
    return f["offset"] + s


# ---------------------------------------------------------------- checking


class Mismatch(Exception):
    def __init__(self, check, agent, step, column, expected, got):
        super().__init__()
        self.check, self.agent, self.step = check, agent, step
        self.column, self.expected, self.got = column, expected, got

    def __str__(self):
        where = []
        if self.agent is not None:
            where.append("agent %d" % self.agent)
        if self.step is not None:
            where.append("step %d" % self.step)
        where.append("column %s" % self.column)
        return "%s: MISMATCH at %s: expected %r, got %r" % (
            self.check, ", ".join(where), self.expected, self.got)


class Check:
    """Counts rows and compared values and keeps the largest scaled error."""

    def __init__(self, name):
        self.name, self.rows, self.values, self.inexact, self.max_err = name, 0, 0, 0, 0.0
        self.notes = []

    def cmp(self, agent, step, column, expected, got):
        self.values += 1
        e = scaled_err(expected, got)
        if e != 0.0:
            self.inexact += 1
        if not e <= RTOL:
            raise Mismatch(self.name, agent, step, column, expected, got)
        self.max_err = max(self.max_err, e)

    def cmp_vec(self, agent, step, prefix, expected, got):
        for i, (a, b) in enumerate(zip(expected, got)):
            self.cmp(agent, step, "%s_%d" % (prefix, i), a, b)

    def summary(self):
        s = "%s: %d rows, %d values, max err %.3g" % (self.name, self.rows, self.values, self.max_err)
        s += " (bit-identical)" if self.inexact == 0 else " (%d not bit-identical)" % self.inexact
        for n in self.notes:
            s += "; " + n
        return s


def expected_header(d):
    cols = ["step", "agent"]
    for name, n in (("x", d["n"]), ("y", d["p"]), ("u", d["m"]), ("x_hat", d["n"]),
                    ("f_a", d["qa"]), ("f_a_hat", d["qa"]), ("f_s", d["qs"]), ("f_s_hat", d["qs"])):
        cols += ["%s_%d" % (name, i) for i in range(n)]
    return cols + ["triggered", "sigma", "err_norm"]


def load_rows(path, sc):
    """rows[agent][step] = dict of column lists; raises Mismatch on bad structure."""
    d = sc["dims"]
    agents = d["followers"] + 1
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        want = expected_header(d)
        if header != want:
            raise Mismatch("structure", None, None, "header", ",".join(want), ",".join(header))
        idx = {c: i for i, c in enumerate(header)}

        def vec(r, name, n):
            return [float(r[idx["%s_%d" % (name, i)]]) for i in range(n)]

        rows = [[] for _ in range(agents)]
        count = 0
        for r in reader:
            if not r:
                continue
            if len(r) != len(header):
                raise Mismatch("structure", None, None, "row length (data row %d)" % (count + 1), len(header), len(r))
            step, agent = int(r[0]), int(r[1])
            want_step, want_agent = divmod(count, agents)
            if (step, agent) != (want_step, want_agent):
                raise Mismatch("structure", want_agent, want_step, "step,agent",
                               "%d,%d" % (want_step, want_agent), "%d,%d" % (step, agent))
            trig = r[idx["triggered"]]
            if trig not in ("0", "1"):
                raise Mismatch("structure", agent, step, "triggered", "0 or 1", trig)
            rows[agent].append({
                "x": vec(r, "x", d["n"]), "y": vec(r, "y", d["p"]), "u": vec(r, "u", d["m"]),
                "x_hat": vec(r, "x_hat", d["n"]),
                "f_a": vec(r, "f_a", d["qa"]), "f_a_hat": vec(r, "f_a_hat", d["qa"]),
                "f_s": vec(r, "f_s", d["qs"]), "f_s_hat": vec(r, "f_s_hat", d["qs"]),
                "triggered": trig == "1",
                "sigma": float(r[idx["sigma"]]), "err_norm": float(r[idx["err_norm"]]),
            })
            count += 1
    if count % agents != 0:
        raise Mismatch("structure", None, None, "rows",
                       "a whole number of steps for %d agents" % agents, "%d rows" % count)
    if count // agents != sc["steps"]:
        raise Mismatch("structure", None, None, "steps", sc["steps"], count // agents)
    return rows


def check_plant(sc, rows):
    c = Check("plant")
    for i, traj in enumerate(rows):
        c.cmp_vec(i, 0, "x", list(sc["x0"][i]), traj[0]["x"])
        c.rows += 1
    for k in range(len(rows[0]) - 1):
        for i, traj in enumerate(rows):
            r = traj[k]
            c.cmp_vec(i, k + 1, "x", advance(sc, r["x"], r["u"], r["f_a"]), traj[k + 1]["x"])
            c.rows += 1
    return c


def check_output(sc, rows):
    c = Check("output")
    for k in range(len(rows[0])):
        for i, traj in enumerate(rows):
            r = traj[k]
            y = mv_add(mv(sc["C"], r["x"]), sc["F"], r["f_s"])
            c.cmp_vec(i, k, "y", y, r["y"])
            c.rows += 1
    return c


def check_faults(sc, rows):
    c = Check("faults")
    d = sc["dims"]
    skip = set()
    for f in sc["faults"]:
        if f["shape"] == "noise":
            kind = "f_a" if f["kind"] == "actuator" else "f_s"
            skip.add((f["agent"], kind, f["component"]))
    if skip:
        c.notes.append("skipped %d noise-fault component(s): %s" % (
            len(skip), ", ".join("agent %d %s_%d" % s for s in sorted(skip))))
    for k in range(len(rows[0])):
        for i, traj in enumerate(rows):
            f_a, f_s = [0.0] * d["qa"], [0.0] * d["qs"]
            for f in sc["faults"]:
                if f["agent"] != i:
                    continue
                v = fault_value(f, k)
                if v is None:
                    continue
                if f["kind"] == "actuator":
                    f_a[f["component"]] += v
                else:
                    f_s[f["component"]] += v
            for name, want in (("f_a", f_a), ("f_s", f_s)):
                for j, w in enumerate(want):
                    if (i, name, j) not in skip:
                        c.cmp(i, k, "%s_%d" % (name, j), w, traj[k][name][j])
            c.rows += 1
    return c


def run_observer(sc, rows):
    """Eqs. (5)-(8) from the CSV's y(k), u(k): est[agent][step] = (x_hat, f_a_hat, f_s_hat)."""
    m1c = mm(sc["M1"], sc["C"])
    qs = sc["dims"]["qs"]
    est = []
    for i, traj in enumerate(rows):
        x_hat, f_a_hat, v = list(sc["x_hat0"][i]), list(sc["f_a_hat0"][i]), [0.0] * qs
        out = []
        for k, r in enumerate(traj):
            y, u = r["y"], r["u"]
            # f_s_hat(k) = V(k) - M1 y(k), f_s_hat(0) = 0   (eq. 8)
            f_s_hat = [0.0] * qs if k == 0 else mv_add(v, sc["M1"], y, -1.0)
            # delta(k) = y(k) - C x_hat(k) - F f_s_hat(k)
            delta = mv_add(mv_add(y, sc["C"], x_hat, -1.0), sc["F"], f_s_hat, -1.0)
            out.append((x_hat, f_a_hat, f_s_hat))
            # p(k) = A x_hat + B u + E f_a_hat; x_hat(k+1) = p + L delta   (eq. 5)
            p = advance(sc, x_hat, u, f_a_hat)
            x_next = mv_add(p, sc["L"], delta)
            # V(k+1) = M1 C p + M2 delta   (eq. 6)
            v = mv_add(mv(m1c, p), sc["M2"], delta)
            # f_a_hat(k+1) = f_a_hat + H delta   (eq. 7)
            f_a_hat = mv_add(f_a_hat, sc["H"], delta)
            x_hat = x_next
        est.append(out)
    return est


def check_observer(sc, rows, est):
    c = Check("observer")
    for k in range(len(rows[0])):
        for i, traj in enumerate(rows):
            x_hat, f_a_hat, f_s_hat = est[i][k]
            r = traj[k]
            c.cmp_vec(i, k, "x_hat", x_hat, r["x_hat"])
            c.cmp_vec(i, k, "f_a_hat", f_a_hat, r["f_a_hat"])
            c.cmp_vec(i, k, "f_s_hat", f_s_hat, r["f_s_hat"])
            c.rows += 1
    return c


def check_trigger(sc, rows, est):
    c = Check("trigger")
    # Per-agent trigger parameters (per-node sections can differ).
    per = sc["trigger"]["per_agent"]
    laws = [p["law"] for p in per]
    d = sc["dims"]
    pd = padded_dim(max(d["n"], d["m"], d["p"], d["qa"], d["qs"]))
    fired_total = 0
    states = []
    for i in range(len(rows)):
        if laws[i] not in ("paper", "predictive", "periodic"):
            raise ValueError("unknown trigger law %r" % laws[i])
        states.append({"sigma": per[i]["sigma0"], "ref": None, "u_t": None, "f_a_t": None, "last": None})
    for k in range(len(rows[0])):
        for i, traj in enumerate(rows):
            s, law, r = states[i], laws[i], traj[k]
            p = per[i]
            lam, mu, h, eps, max_silence = p["lambda"], p["mu"], p["h"], p["eps"], p["max_silence"]
            x_hat, f_a_hat, _ = est[i][k]
            first = s["last"] is None
            if not first and law == "predictive":
                # x_bar(k | k_t) = A x_bar(k-1 | k_t) + B u(k_t) + E f_a_hat(k_t)
                s["ref"] = advance(sc, s["ref"], s["u_t"], s["f_a_t"])
            err = 0.0 if first else distance(s["ref"], x_hat)
            sigma = s["sigma"]
            threshold = sigma * norm(x_hat, pd) + eps
            heartbeat = max_silence > 0 and not first and k - s["last"] >= max_silence
            fired = first or law == "periodic" or err >= threshold or heartbeat
            if fired != r["triggered"]:
                raise Mismatch("trigger", i, k, "triggered", int(fired), int(r["triggered"]))
            c.cmp(i, k, "sigma", sigma, r["sigma"])
            c.cmp(i, k, "err_norm", err, r["err_norm"])
            s["sigma"] = sigma + h * (-lam * sigma + mu * err)
            if fired:
                s["ref"], s["u_t"], s["f_a_t"], s["last"] = list(x_hat), list(r["u"]), list(f_a_hat), k
                fired_total += 1
            c.rows += 1
    c.notes.append("%d firings, laws %s" % (fired_total, "/".join(sorted(set(laws)))))
    return c


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, help="scenario JSON from `ftc export`")
    ap.add_argument("--trajectory", required=True, help="trajectory.csv from `ftc sim`")
    a = ap.parse_args(argv)
    try:
        with open(a.scenario) as fh:
            sc = json.load(fh)
    except (OSError, ValueError) as e:
        print("error: cannot read %s: %s" % (a.scenario, e), file=sys.stderr)
        return 2
    try:
        rows = load_rows(a.trajectory, sc)
    except OSError as e:
        print("error: cannot read %s: %s" % (a.trajectory, e), file=sys.stderr)
        return 2
    except Mismatch as m:
        print(m)
        return 1
    except (ValueError, StopIteration) as e:
        print("structure: MISMATCH: cannot parse %s: %s" % (a.trajectory, e))
        return 1
    d = sc["dims"]
    print("structure: %d agents x %d steps, n=%d m=%d p=%d qa=%d qs=%d" % (
        d["followers"] + 1, sc["steps"], d["n"], d["m"], d["p"], d["qa"], d["qs"]))
    try:
        for run in (check_plant, check_output, check_faults):
            print(run(sc, rows).summary())
        est = run_observer(sc, rows)
        print(check_observer(sc, rows, est).summary())
        print(check_trigger(sc, rows, est).summary())
    except Mismatch as m:
        print(m)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
