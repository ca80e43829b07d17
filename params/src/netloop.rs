//! The networked closed loop as a linear system: plants, every
//! controller's held packets and predictions (eqs. 35-36), the control
//! sequences in flight and the agents' delay compensators (eq. 18), with
//! periodic transmission and a constant delay `tau_s` on every sensor link
//! and `tau_a` on every actuator link (each in 1..=tau_bar).
//!
//! Coordinates are relative to the leader: the synchronised motion (every
//! follower on the leader's trajectory, u_i = 0) is invariant, so the
//! relative dynamics are the loop with the leader at rest at the origin,
//! and the leader's own modes (a slowly rotating leader) are not in it.
//! Observer errors evolve on their own (eq. 31: rho(Abar - Lbar Cbar)) and
//! only drive the loop, so the whole loop's radius is
//! max(rho(loop with exact estimates), rho_observer) (block-triangular).
//! The construction and why it is exact: docs/model.md, "Stability of the
//! networked loop". No I/O; used at load time and by `ftc check`/`design`.
//!
//! State of follower i at step k (size n + (tau_s + tau_a) m): x_i(k -
//! tau_s), the state its newest packet carries, then the controls it
//! applies at k - tau_s, ..., k + tau_a - 1 (those from k on are already
//! decided: their sequences are in flight). One step: the controller of i
//! predicts every source from the packets stamped k - tau_s to step k and
//! over the horizon, and the element of U stamped k that agent i applies at
//! k + tau_a (index tau_a with compensation, 0 without) enters the state.

use nalgebra::DMatrix;

use crate::linalg;
use crate::scenario::{ChannelParams, DelayDist, NetworkParams, Scenario};

/// A constant delay pair: tau_s on every sensor link, tau_a on every actuator link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct DelayPair {
    pub sensor: u32,
    pub actuator: u32,
}

impl std::fmt::Display for DelayPair {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "(tau_s, tau_a) = ({}, {})", self.sensor, self.actuator)
    }
}

/// How a controller predicts its sources (the suite's law, or a variant
/// measured with the certificate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Predictor {
    /// eqs. 35-36 as implemented: each source's control held at the value in its packet.
    HeldInput,
    /// A variant: each packet carries the control sequence its sender holds
    /// (stamped k*), and receivers predict the sender with
    /// u(t) = U[min(t - k*, tau_bar)] (`sequence_matrix`).
    SenderSequence,
    /// A variant: receivers know each neighbour's applied inputs up to
    /// k + tau_a - 1 (decided already: their sequences are in flight) and
    /// hold the last one after.
    KnownInput,
}

/// The structure of the loop: everything but c and the delays.
#[derive(Debug, Clone)]
pub struct NetLoop {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    k_gain: DMatrix<f64>,
    /// Per follower (0-based): (follower index, a_ij) of its neighbours.
    neighbours: Vec<Vec<(usize, f64)>>,
    /// Per follower: d_i = sum_j a_ij + g_i.
    degree: Vec<f64>,
    pub tau_bar: u32,
    pub prediction: bool,
    pub delay_compensation: bool,
    pub predictor: Predictor,
}

impl NetLoop {
    /// The loop of a scenario (its topology, K, tau_bar and control options).
    pub fn of(sc: &Scenario) -> NetLoop {
        NetLoop::of_gain(sc, &sc.k_gain)
    }

    /// The loop of a scenario with another gain K.
    pub fn of_gain(sc: &Scenario, k_gain: &DMatrix<f64>) -> NetLoop {
        NetLoop::new(
            &sc.a,
            &sc.b,
            k_gain,
            &sc.adjacency,
            &sc.pinning,
            sc.network.tau_bar,
            sc.control.prediction,
            sc.control.delay_compensation,
        )
        .with_packet_inputs(sc.control.packet_inputs)
    }

    /// The predictor of the suite's option `control.packet_inputs`.
    pub fn with_packet_inputs(mut self, p: crate::PacketInputs) -> NetLoop {
        self.predictor = match p {
            crate::PacketInputs::Held => Predictor::HeldInput,
            crate::PacketInputs::Sequence => Predictor::SenderSequence,
        };
        self
    }

    #[allow(clippy::too_many_arguments)]
    pub fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        k_gain: &DMatrix<f64>,
        adjacency: &DMatrix<f64>,
        pinning: &[f64],
        tau_bar: u32,
        prediction: bool,
        delay_compensation: bool,
    ) -> NetLoop {
        let nf = pinning.len();
        let neighbours: Vec<Vec<(usize, f64)>> = (0..nf)
            .map(|i| {
                (0..nf)
                    .filter(|&j| j != i && adjacency[(i, j)] > 0.0)
                    .map(|j| (j, adjacency[(i, j)]))
                    .collect()
            })
            .collect();
        let degree = (0..nf)
            .map(|i| neighbours[i].iter().map(|&(_, w)| w).sum::<f64>() + pinning[i])
            .collect();
        NetLoop {
            a: a.clone(),
            b: b.clone(),
            k_gain: k_gain.clone(),
            neighbours,
            degree,
            tau_bar,
            prediction,
            delay_compensation,
            predictor: Predictor::HeldInput,
        }
    }

    pub fn followers(&self) -> usize {
        self.degree.len()
    }

    /// Size of one follower's block for a delay pair.
    pub fn block(&self, d: DelayPair) -> usize {
        self.a.nrows() + (d.sensor + d.actuator) as usize * self.b.ncols()
    }

    /// The one-step matrix of the loop (relative to the leader, exact
    /// estimates) for coupling c and the delay pair d.
    pub fn matrix(&self, c: f64, d: DelayPair) -> DMatrix<f64> {
        let (n, m) = (self.a.nrows(), self.b.ncols());
        let (ts, ta) = (d.sensor as usize, d.actuator as usize);
        assert!(ts >= 1 && ta >= 1, "delays are >= 1 (Assumption 3)");
        let s = self.block(d);
        let nf = self.followers();
        let mut big = DMatrix::zeros(nf * s, nf * s);
        // Selectors within a block: x(k - ts) and u(k - ts + t).
        let sel_x = {
            let mut e = DMatrix::zeros(n, s);
            e.view_mut((0, 0), (n, n)).fill_with_identity();
            e
        };
        let sel_u = |t: usize| {
            let mut e = DMatrix::zeros(m, s);
            e.view_mut((0, n + t * m), (m, m)).fill_with_identity();
            e
        };
        let u_held = sel_u(0);
        // The horizon element the agent applies at k + ta (eq. 18).
        let idx = if self.prediction && self.delay_compensation {
            ta.min(self.tau_bar as usize)
        } else {
            0
        };
        // A source's prediction x_bar(k + h | k), h = 0..=idx, as a map of
        // its own block: from its packet (stamp k - ts) with its u held
        // (eqs. 35-36), or the held value itself without prediction.
        let mut held_pred: Vec<DMatrix<f64>> = Vec::with_capacity(idx + 1);
        let mut x = if self.prediction {
            let mut x = sel_x.clone();
            for _ in 0..ts {
                x = &self.a * &x + &self.b * &u_held;
            }
            x
        } else {
            sel_x.clone()
        };
        held_pred.push(x.clone());
        for _ in 0..idx {
            x = &self.a * &x + &self.b * &u_held;
            held_pred.push(x.clone());
        }
        let bk = &self.k_gain * (-c);
        for i in 0..nf {
            let off = i * s;
            // Local dynamics: x(k - ts + 1) = A x(k - ts) + B u(k - ts); the
            // controls shift by one.
            big.view_mut((off, off), (n, n)).copy_from(&self.a);
            big.view_mut((off, off + n), (n, m)).copy_from(&self.b);
            for t in 0..(ts + ta - 1) {
                big.view_mut((off + n + t * m, off + n + (t + 1) * m), (m, m))
                    .fill_with_identity();
            }
            // The new control u_i(k + ta), a map of the blocks of i and of
            // its neighbours (position 0: i itself).
            let (srcs, mut own) = self.sources_of(i, &held_pred[0], s);
            let mut u_h: Vec<DMatrix<f64>> = vec![DMatrix::zeros(m, s); srcs.len()];
            for h in 0..=idx {
                // phi_i = sum_j a_ij (x_i - x_j) + g_i (x_i - x_0), x_0 = 0 (eq. 14)
                for (p, &(j, w)) in srcs.iter().enumerate() {
                    let mut phi = &own[p] * self.degree[i];
                    if p > 0 {
                        phi -= self.source_prediction(&held_pred, h, j, i, w, d);
                    }
                    u_h[p] = &bk * phi; // u = -c K phi   (eq. 13)
                }
                if h < idx {
                    for p in 0..srcs.len() {
                        own[p] = &self.a * &own[p] + &self.b * &u_h[p];
                    }
                }
            }
            let row = off + n + (ts + ta - 1) * m;
            for (p, &(j, _)) in srcs.iter().enumerate() {
                let mut v = big.view_mut((row, j * s), (m, s));
                v += &u_h[p];
            }
        }
        big
    }

    /// w x_bar_j(k + h | k) as controller i sees source j.
    fn source_prediction(
        &self,
        held_pred: &[DMatrix<f64>],
        h: usize,
        _j: usize,
        _i: usize,
        w: f64,
        _d: DelayPair,
    ) -> DMatrix<f64> {
        match self.predictor {
            Predictor::HeldInput => &held_pred[h] * w,
            Predictor::KnownInput => self.known_prediction(h, w, _d),
            Predictor::SenderSequence => &held_pred[h] * w, // sequence_matrix instead
        }
    }

    /// x_j(k + h) predicted with the controls j really applies: from its
    /// packet, the controls u_j(k - ts .. k + h - 1) of its block (known
    /// up to k + ta - 1; beyond that the last one known is held).
    fn known_prediction(&self, h: usize, w: f64, d: DelayPair) -> DMatrix<f64> {
        let (n, m) = (self.a.nrows(), self.b.ncols());
        let (ts, ta) = (d.sensor as usize, d.actuator as usize);
        let s = self.block(d);
        let mut x = DMatrix::zeros(n, s);
        x.view_mut((0, 0), (n, n)).fill_with_identity();
        for t in 0..(ts + h) {
            let mut u = DMatrix::zeros(m, s);
            let tt = t.min(ts + ta - 1);
            u.view_mut((0, n + tt * m), (m, m)).fill_with_identity();
            x = &self.a * &x + &self.b * &u;
        }
        x * w
    }

    /// rho of the loop for c and d.
    pub fn radius(&self, c: f64, d: DelayPair) -> f64 {
        // Without prediction the sequences are not used; without
        // compensation a sender applies U[0], the control in its packet: the
        // held-input loop either way.
        if self.predictor == Predictor::SenderSequence && self.prediction && self.delay_compensation
        {
            return linalg::spectral_radius(&self.sequence_matrix(c, d));
        }
        linalg::spectral_radius(&self.matrix(c, d))
    }

    /// The one-step matrix of the loop when packets carry the sender's
    /// held sequence (prediction and compensation on). State per follower:
    /// x(k - tau_s), then for each sequence it computed at k - tau_s -
    /// tau_a + r (r = 0..tau_s + tau_a) its elements tau_a..=tau_bar (the
    /// first is the control it applies at k - tau_s + r). The packet
    /// stamped k - tau_s carries the oldest of them.
    pub fn sequence_matrix(&self, c: f64, d: DelayPair) -> DMatrix<f64> {
        let (n, m) = (self.a.nrows(), self.b.ncols());
        let (ts, ta, tb) = (
            d.sensor as usize,
            d.actuator as usize,
            self.tau_bar as usize,
        );
        let e = tb - ta + 1; // elements kept per sequence
        let nseq = ts + ta;
        let s = n + nseq * e * m;
        let nf = self.followers();
        let mut big = DMatrix::zeros(nf * s, nf * s);
        // Selector of element `el` (ta..=tb) of the sequence r of a block.
        let sel = |r: usize, el: usize| {
            let mut x = DMatrix::zeros(m, s);
            x.view_mut((0, n + (r * e + el - ta) * m), (m, m))
                .fill_with_identity();
            x
        };
        // The input a receiver predicts at k - ts + t (t >= 0): element
        // min(ta + t, tb) of the oldest sequence.
        let u_pred = |t: usize| sel(0, (ta + t).min(tb));
        let mut x0 = DMatrix::zeros(n, s);
        x0.view_mut((0, 0), (n, n)).fill_with_identity();
        // A source's x_bar(k + h | k), h = 0..=tb, as a map of its block.
        let mut held_pred: Vec<DMatrix<f64>> = Vec::with_capacity(tb + 1);
        let mut x = x0.clone();
        for t in 0..ts {
            x = &self.a * &x + &self.b * u_pred(t);
        }
        held_pred.push(x.clone());
        for h in 0..tb {
            x = &self.a * &x + &self.b * u_pred(ts + h);
            held_pred.push(x.clone());
        }
        let bk = &self.k_gain * (-c);
        for i in 0..nf {
            let off = i * s;
            // x(k - ts + 1) = A x(k - ts) + B u(k - ts), u(k - ts) = element ta of the oldest.
            big.view_mut((off, off), (n, n)).copy_from(&self.a);
            let mut b_u = DMatrix::zeros(n, s);
            b_u += &self.b * sel(0, ta);
            let mut v = big.view_mut((off, off), (n, s));
            v += b_u;
            // The sequences shift by one.
            for r in 0..(nseq - 1) {
                let (to, from) = (off + n + r * e * m, off + n + (r + 1) * e * m);
                big.view_mut((to, from), (e * m, e * m))
                    .fill_with_identity();
            }
            let (srcs, mut own) = self.sources_of(i, &held_pred[0], s);
            let new_row = off + n + (nseq - 1) * e * m;
            for (h, pred_h) in held_pred.iter().enumerate() {
                let mut u_h: Vec<DMatrix<f64>> = Vec::with_capacity(srcs.len());
                for (p, &(_, w)) in srcs.iter().enumerate() {
                    let mut phi = &own[p] * self.degree[i];
                    if p > 0 {
                        phi -= pred_h * w;
                    }
                    u_h.push(&bk * phi);
                }
                if h >= ta {
                    for (p, &(j, _)) in srcs.iter().enumerate() {
                        let mut v = big.view_mut((new_row + (h - ta) * m, j * s), (m, s));
                        v += &u_h[p];
                    }
                }
                for p in 0..srcs.len() {
                    own[p] = &self.a * &own[p] + &self.b * &u_h[p];
                }
            }
        }
        big
    }

    /// Follower i and its neighbours with their weights (position 0: i
    /// itself, weight 0), and the map of each one's state in i's
    /// prediction to start from: `first` for i, zero (n x s) for the others.
    fn sources_of(
        &self,
        i: usize,
        first: &DMatrix<f64>,
        s: usize,
    ) -> (Vec<(usize, f64)>, Vec<DMatrix<f64>>) {
        let n = self.a.nrows();
        let srcs: Vec<(usize, f64)> = std::iter::once((i, 0.0))
            .chain(self.neighbours[i].iter().copied())
            .collect();
        let own = (0..srcs.len())
            .map(|p| {
                if p == 0 {
                    first.clone()
                } else {
                    DMatrix::zeros(n, s)
                }
            })
            .collect();
        (srcs, own)
    }

    /// The worst radius over `pairs`, and the pair that gives it.
    pub fn worst(&self, c: f64, pairs: &[DelayPair]) -> (f64, DelayPair) {
        let mut best = (f64::NEG_INFINITY, pairs[0]);
        for &d in pairs {
            let r = self.radius(c, d);
            // NaN (a non-finite K) counts as unstable.
            let r = if r.is_finite() { r } else { f64::INFINITY };
            if r > best.0 {
                best = (r, d);
            }
        }
        best
    }

    /// `worst`, unless some pair reaches `bound` (then None): the pair
    /// `first` is tried first, so a c that cannot win costs one radius.
    pub fn worst_below(
        &self,
        c: f64,
        pairs: &[DelayPair],
        bound: f64,
        first: DelayPair,
    ) -> Option<(f64, DelayPair)> {
        let at = pairs.iter().position(|&d| d == first).unwrap_or(0);
        let ordered = std::iter::once(at).chain((0..pairs.len()).filter(|&i| i != at));
        // (radius, index): ties go to the earlier pair, as in `worst`.
        let mut best = (f64::NEG_INFINITY, usize::MAX);
        for i in ordered {
            let r = self.radius(c, pairs[i]);
            let r = if r.is_finite() { r } else { f64::INFINITY };
            if r >= bound {
                return None;
            }
            if r > best.0 || (r == best.0 && i < best.1) {
                best = (r, i);
            }
        }
        let best = (best.0, pairs[best.1]);
        Some(best)
    }

    /// The c in (0, 1] minimising the worst radius over `pairs`: a grid of
    /// step 0.01, then of step 0.001 around its best point (the first of
    /// equal radii wins). Returns (c, radius, worst pair).
    pub fn best_coupling(&self, pairs: &[DelayPair]) -> (f64, f64, DelayPair) {
        let (r1, d1) = self.worst(1.0, pairs);
        let mut best = (1.0, r1, d1);
        // A candidate wins only if every pair is below the best so far.
        let consider = |c: f64, best: &mut (f64, f64, DelayPair)| {
            if let Some((r, d)) = self.worst_below(c, pairs, best.1, best.2) {
                *best = (c, r, d);
            }
        };
        for i in 1..100 {
            consider(i as f64 / 100.0, &mut best);
        }
        let centre = (best.0 * 1000.0).round() as i64;
        for i in (centre - 9).max(1)..=(centre + 9).min(1000) {
            if i % 10 == 0 {
                continue; // on the coarse grid already
            }
            consider(i as f64 / 1000.0, &mut best);
        }
        best
    }

    /// The largest c in (0, c_max] (to 0.001) whose worst radius is below
    /// 1, if there is one: a grid of step 0.01 down from c_max, then
    /// bisection at the first stable point's edge.
    pub fn largest_stable_coupling(&self, pairs: &[DelayPair], c_max: f64) -> Option<f64> {
        let stable = |c: f64| self.worst_below(c, pairs, 1.0, pairs[0]).is_some();
        if stable(c_max) {
            return Some(c_max);
        }
        let steps = (c_max / 0.01).ceil() as i64;
        let mut hi = c_max;
        for i in (1..steps).rev() {
            let c = i as f64 * 0.01;
            if stable(c) {
                let mut lo = c;
                while hi - lo > 5e-4 {
                    let mid = 0.5 * (lo + hi);
                    if stable(mid) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return Some((lo * 1000.0).floor() / 1000.0);
            }
            hi = c;
        }
        None
    }
}

/// The delays a channel can give a packet (its law's support; tau_bar too
/// if it reorders).
pub fn delay_support(ch: &ChannelParams, tau_bar: u32) -> Vec<u32> {
    let mut v: Vec<u32> = match &ch.delay {
        DelayDist::Uniform => (1..=tau_bar).collect(),
        DelayDist::Fixed(t) => vec![*t],
        DelayDist::Pmf(w) => (1..=tau_bar)
            .filter(|&t| w.get(t as usize - 1).is_some_and(|&p| p > 0.0))
            .collect(),
    };
    if ch.reorder > 0.0 && !v.contains(&tau_bar) {
        v.push(tau_bar);
    }
    v
}

/// Every constant delay pair the scenario's delay laws can produce.
pub fn delay_pairs(sc: &Scenario) -> Vec<DelayPair> {
    pairs_of(&sc.network)
}

/// `delay_pairs` of a network section.
pub fn pairs_of(net: &NetworkParams) -> Vec<DelayPair> {
    let tb = net.tau_bar;
    let s = delay_support(&net.sensor, tb);
    let a = delay_support(&net.actuator, tb);
    s.iter()
        .flat_map(|&sensor| {
            a.iter()
                .map(move |&actuator| DelayPair { sensor, actuator })
        })
        .collect()
}

/// Every pair 1..=tau_bar squared (the bound of Assumption 3).
pub fn all_pairs(tau_bar: u32) -> Vec<DelayPair> {
    (1..=tau_bar)
        .flat_map(|sensor| (1..=tau_bar).map(move |actuator| DelayPair { sensor, actuator }))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_loop() -> NetLoop {
        NetLoop::of(&crate::testing::shipped("paper.yaml"))
    }

    /// Simulates the loop in the time domain, step by step, as the
    /// controller and compensator do (held packets, predictions from the
    /// stamp, the applied element), and compares with the matrix.
    #[test]
    fn matrix_is_one_step_of_the_loop_written_out() {
        let nl = paper_loop();
        let c = 0.4;
        for d in all_pairs(3) {
            let (ts, ta) = (d.sensor as usize, d.actuator as usize);
            let big = nl.matrix(c, d);
            let s = nl.block(d);
            let nf = nl.followers();
            let z0 = nalgebra::DVector::from_fn(nf * s, |r, _| ((r * 7919) % 13) as f64 - 6.0);
            let z1 = &big * &z0;
            // By hand: the new u of follower i from the packets of its sources.
            for i in 0..nf {
                let xs = |j: usize| z0.rows(j * s, 2).into_owned();
                let us = |j: usize, t: usize| z0[j * s + 2 + t];
                let pred = |j: usize| {
                    let mut x = xs(j);
                    for _ in 0..ts {
                        x = &nl.a * &x + &nl.b * us(j, 0);
                    }
                    x
                };
                let mut xi = pred(i);
                let mut xj: Vec<_> = nl.neighbours[i].iter().map(|&(j, _)| pred(j)).collect();
                let mut u = 0.0;
                for h in 0..=ta {
                    let mut phi = &xi * nl.degree[i];
                    for (q, &(_, w)) in nl.neighbours[i].iter().enumerate() {
                        phi -= &xj[q] * w;
                    }
                    u = -c * (&nl.k_gain * &phi)[0];
                    xi = &nl.a * &xi + &nl.b * u;
                    for (q, &(j, _)) in nl.neighbours[i].iter().enumerate() {
                        xj[q] = &nl.a * &xj[q] + &nl.b * us(j, 0);
                    }
                    let _ = h;
                }
                let got = z1[i * s + 2 + ts + ta - 1];
                assert!((got - u).abs() < 1e-9, "{d}: follower {i}: {got} vs {u}");
                let x_next = &nl.a * xs(i) + &nl.b * us(i, 0);
                assert!((z1.rows(i * s, 2) - x_next).norm() < 1e-12);
                for t in 0..(ts + ta - 1) {
                    assert_eq!(z1[i * s + 2 + t], us(i, t + 1));
                }
            }
        }
    }

    #[test]
    fn paper_worst_pair_at_the_old_auto_coupling_is_unstable() {
        // docs/model.md: at c = 0.582, (tau_s, tau_a) = (3, 1) diverges while
        // (1, 1), (1, 3), (3, 3), (2, 1) converge; c <= 0.4 converges at (3, 1).
        let nl = paper_loop();
        let p = |s, a| DelayPair {
            sensor: s,
            actuator: a,
        };
        assert!(nl.radius(0.582, p(3, 1)) > 1.0);
        for (s, a) in [(1, 1), (1, 3), (3, 3), (2, 1)] {
            assert!(nl.radius(0.582, p(s, a)) < 1.0, "({s}, {a})");
        }
        assert!(nl.radius(0.4, p(3, 1)) < 1.0);
        let (c, r, _) = nl.best_coupling(&all_pairs(3));
        assert!(r < 1.0 && c < 0.582, "c {c} r {r}");
        let big = nl.largest_stable_coupling(&all_pairs(3), 1.0).unwrap();
        assert!(big > 0.4 && big < 0.582, "{big}");
        assert!(nl.worst(big, &all_pairs(3)).0 < 1.0);
        assert!(nl.worst(big + 0.002, &all_pairs(3)).0 >= 1.0);
    }
}
