//! The controller's core: the consensus fault-tolerant control law of
//! eqs. (13)-(14) and (41) with the coupling gain c, and the model
//! predictor of eqs. (35)-(36) that turns delayed, event-triggered packets
//! into a control sequence U = [u(k|k), ..., u(k + tau_bar | k)]. Pure.

pub mod machine;
#[cfg(feature = "node")]
pub mod node;

use ftc_params::model::{mat_vec, mat_vec_add, scaled};
use ftc_params::{Mat, Model, Scenario, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};

/// A trigger packet D(k) = (agent, k, x_hat(k), f_a_hat(k), u(k)).
#[derive(Debug, Clone, Copy)]
pub struct PacketRef<'a, D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    pub agent: usize,
    pub stamp: u64,
    pub x_hat: &'a Vect<D>,
    pub f_a_hat: &'a Vect<D>,
    pub u: &'a Vect<D>,
    /// With `control.packet_inputs: sequence`: the sequence the sender held
    /// at the stamp.
    pub sequence: Option<HeldSequence<'a>>,
}

/// A control sequence U stamped k*, as a packet carries it: row-major
/// (tau_bar + 1) x m.
#[derive(Debug, Clone, Copy)]
pub struct HeldSequence<'a> {
    pub stamp: u64,
    pub u: &'a [f64],
}

/// What the controller did with an arriving packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receive {
    Accepted,
    /// Older than the one held for that source (eqs. 15-16): ignored.
    Stale,
    /// The same stamp again: ignored.
    Duplicate,
    /// Not a source of this controller.
    UnknownSource,
    /// Stamped at or after the current step (delays are >= 1): refused.
    FromFuture,
    /// A sequence of the wrong length, or stamped after its packet.
    BadSequence,
}

#[derive(Debug, Clone)]
struct Source<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    agent: usize,
    /// a_ij for a neighbour, g_i for the leader, 0 for the agent itself.
    weight: f64,
    stamp: Option<u64>,
    x_hat: Vect<D>,
    f_a_hat: Vect<D>,
    u: Vect<D>,
    /// The sequence the source held at the stamp (stamp k*), when packets
    /// carry one and the controller uses it.
    seq_stamp: Option<u64>,
    u_seq: Vec<Vect<D>>,
    /// The prediction x_bar, advanced during a computation.
    x_bar: Vect<D>,
    /// x_bar(k | stamp) of the last computation, at step `cached_at`: the
    /// next computation starts there instead of at the stamp (the same
    /// advances in the same order, so the same bits), so a source silent
    /// for long costs one advance per step, not one per silent step.
    cached_at: Option<u64>,
    x_cached: Vect<D>,
}

impl<D: Dim> Source<D>
where
    DefaultAllocator: Allocator<D>,
{
    /// The input the controller predicts this source applies at step t
    /// (t >= stamp): U[min(t - k*, tau_bar)] of the sequence its packet
    /// carried, else the control in the packet, held (eqs. 35-36).
    #[inline]
    fn input_at(&self, t: u64) -> &Vect<D> {
        match self.seq_stamp {
            Some(ks) => {
                let last = self.u_seq.len() - 1;
                &self.u_seq[(t.saturating_sub(ks) as usize).min(last)]
            }
            None => &self.u,
        }
    }

    /// Advances x_bar over the steps `steps` with [`Source::input_at`]
    /// (the held control chosen once, outside the loop, when there is no
    /// sequence: this runs for every source at every computation).
    #[inline]
    fn advance(&mut self, model: &Model<D>, tmp: &mut Vect<D>, steps: std::ops::Range<u64>)
    where
        DefaultAllocator: Allocator<D, D>,
    {
        match self.seq_stamp {
            None => {
                for _ in steps {
                    model.advance(tmp, &self.x_bar, &self.u, &self.f_a_hat);
                    self.x_bar.copy_from(tmp);
                }
            }
            Some(_) => {
                for t in steps {
                    model.advance(tmp, &self.x_bar, self.input_at(t), &self.f_a_hat);
                    self.x_bar.copy_from(tmp);
                }
            }
        }
    }
}

/// Options of the control law (docs/model.md, "Ablations").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOptions {
    pub coupling: f64,
    pub prediction: bool,
    pub ftc: bool,
    pub feedforward: bool,
    /// Predict sources with the sequences their packets carry
    /// (`control.packet_inputs: sequence` with delay compensation on).
    pub sender_sequences: bool,
}

/// The gains of eqs. (13) and (41) with their signs and c, as
/// [`mat_vec`] takes nalgebra's `gemv(-c, K, ..)` and `gemv(-1.0, B^+ E, ..)`.
#[derive(Debug, Clone)]
struct Gains<D: Dim>
where
    DefaultAllocator: Allocator<D, D>,
{
    neg_c_k: Mat<D>,
    neg_b_pinv_e: Mat<D>,
}

/// The controller of one follower.
#[derive(Debug, Clone)]
pub struct Controller<D: Dim>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    /// The follower's agent id (1..=N).
    pub me: usize,
    /// Fixed at construction (the gains below are made from them).
    opts: LawOptions,
    sources: Vec<Source<D>>,
    me_idx: usize,
    leader_idx: Option<usize>,
    fresh: bool,
    seq: Vec<Vect<D>>,
    gains: Gains<D>,
    phi: Vect<D>,
    tmp: Vect<D>,
    /// Sequences computed so far.
    pub computed: u64,
}

impl<D: Dim + Copy> Controller<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    /// The controller of follower `me` in scenario `sc`.
    pub fn new(sc: &Scenario, model: &Model<D>, me: usize) -> Controller<D> {
        assert!(me >= 1 && me <= sc.dims.followers);
        let sources: Vec<Source<D>> = sc
            .sources(me)
            .into_iter()
            .map(|j| Source {
                agent: j,
                weight: sc.source_weight(me, j),
                stamp: None,
                x_hat: model.zeros(),
                f_a_hat: model.zeros(),
                u: model.zeros(),
                seq_stamp: None,
                u_seq: Vec::new(),
                x_bar: model.zeros(),
                cached_at: None,
                x_cached: model.zeros(),
            })
            .collect();
        let me_idx = sources
            .iter()
            .position(|s| s.agent == me)
            .expect("own agent is a source");
        let leader_idx = sources.iter().position(|s| s.agent == 0);
        Controller {
            me,
            opts: LawOptions {
                coupling: sc.coupling,
                prediction: sc.control.prediction,
                ftc: sc.control.ftc,
                feedforward: sc.control.feedforward,
                sender_sequences: sc.control.packet_inputs == ftc_params::PacketInputs::Sequence
                    && sc.control.delay_compensation,
            },
            sources,
            me_idx,
            leader_idx,
            fresh: false,
            seq: (0..=model.tau_bar).map(|_| model.zeros()).collect(),
            gains: Gains {
                neg_c_k: scaled(-sc.coupling, &model.k_gain),
                neg_b_pinv_e: scaled(-1.0, &model.b_pinv_e),
            },
            phi: model.zeros(),
            tmp: model.zeros(),
            computed: 0,
        }
    }

    /// The agents whose packets this controller uses, in the order it sums them.
    pub fn source_agents(&self) -> impl Iterator<Item = usize> + '_ {
        self.sources.iter().map(|s| s.agent)
    }

    /// The stamp held for `agent`, if any.
    pub fn held_stamp(&self, agent: usize) -> Option<u64> {
        self.sources
            .iter()
            .find(|s| s.agent == agent)
            .and_then(|s| s.stamp)
    }

    /// A packet arrives while the controller is at step `now`.
    #[inline]
    pub fn receive(&mut self, now: u64, pkt: PacketRef<'_, D>) -> Receive {
        let Some(src) = self.sources.iter_mut().find(|s| s.agent == pkt.agent) else {
            return Receive::UnknownSource;
        };
        if pkt.stamp >= now {
            return Receive::FromFuture;
        }
        let tau_bar = self.seq.len() - 1;
        if let Some(q) = &pkt.sequence {
            let m = q.u.len() / self.seq.len();
            if q.stamp > pkt.stamp || m == 0 || q.u.len() != m * self.seq.len() || m > src.u.len() {
                return Receive::BadSequence;
            }
        }
        match src.stamp {
            Some(s) if s == pkt.stamp => return Receive::Duplicate,
            Some(s) if s > pkt.stamp => return Receive::Stale,
            _ => {}
        }
        src.stamp = Some(pkt.stamp);
        src.cached_at = None;
        src.x_hat.copy_from(pkt.x_hat);
        src.f_a_hat.copy_from(pkt.f_a_hat);
        src.u.copy_from(pkt.u);
        src.seq_stamp = None;
        if let (true, Some(q)) = (self.opts.sender_sequences, &pkt.sequence) {
            let m = q.u.len() / (tau_bar + 1);
            if src.u_seq.is_empty() {
                src.u_seq = (0..=tau_bar).map(|_| src.u.clone()).collect();
            }
            for (h, v) in src.u_seq.iter_mut().enumerate() {
                v.fill(0.0);
                v.as_mut_slice()[..m].copy_from_slice(&q.u[h * m..(h + 1) * m]);
            }
            src.seq_stamp = Some(q.stamp);
        }
        self.fresh = true;
        Receive::Accepted
    }

    /// Forgets that packets arrived since the last computation (after
    /// replaying deliveries the previous process had already acted on).
    pub fn clear_fresh(&mut self) {
        self.fresh = false;
    }

    /// Has every source sent at least one packet?
    pub fn ready(&self) -> bool {
        self.sources.iter().all(|s| s.stamp.is_some())
    }

    /// At step k: if a packet arrived since the last computation and every
    /// source is known, computes U stamped k (length tau_bar + 1).
    /// Inlined: most steps bring nothing new and return at the check.
    #[inline]
    pub fn step(&mut self, model: &Model<D>, k: u64) -> Option<&[Vect<D>]> {
        if !self.fresh || !self.ready() {
            return None;
        }
        self.fresh = false;
        self.compute(model, k);
        self.computed += 1;
        Some(&self.seq)
    }

    /// The last sequence computed.
    pub fn sequence(&self) -> &[Vect<D>] {
        &self.seq
    }

    #[inline(never)]
    fn compute(&mut self, model: &Model<D>, k: u64) {
        let pred = self.opts.prediction;
        // Bring every source from its stamp to step k (eqs. 35-36: f_a held,
        // the source's u held at the value in its packet, or its sequence).
        for s in &mut self.sources {
            if pred {
                let stamp = s.stamp.expect("ready");
                let from = match s.cached_at {
                    Some(c) if c >= stamp && c <= k => {
                        s.x_bar.copy_from(&s.x_cached);
                        c
                    }
                    _ => {
                        s.x_bar.copy_from(&s.x_hat);
                        stamp
                    }
                };
                s.advance(model, &mut self.tmp, from..k);
                s.x_cached.copy_from(&s.x_bar);
                s.cached_at = Some(k.max(stamp));
            } else {
                s.x_bar.copy_from(&s.x_hat);
            }
        }
        let horizon = if pred { self.seq.len() } else { 1 };
        for h in 0..horizon {
            // phi_i = sum_j a_ij (x_i - x_j) + g_i (x_i - x_0)   (eq. 14)
            // (nalgebra's `phi.axpy(a_ij, x_i - x_j, 1.0)` and the gemv below,
            // written out with the same products and sums: ftc_params::mat_vec)
            let xi = self.sources[self.me_idx].x_bar.as_slice();
            let phi = self.phi.as_mut_slice();
            phi.fill(0.0);
            for (idx, s) in self.sources.iter().enumerate() {
                if idx == self.me_idx || s.weight == 0.0 {
                    continue;
                }
                for ((p, &a), &b) in phi.iter_mut().zip(xi).zip(s.x_bar.as_slice()) {
                    *p += s.weight * (a - b);
                }
            }
            // u_i = -c K phi_i - B^+ E f_a_hat_i (+ B^+ E f_a_hat_0)   (eqs. 13, 41)
            let g = &self.gains;
            let u = self.seq[h].as_mut_slice();
            mat_vec(u, g.neg_c_k.as_slice(), phi);
            if self.opts.ftc {
                let f = self.sources[self.me_idx].f_a_hat.as_slice();
                mat_vec_add(u, g.neg_b_pinv_e.as_slice(), f);
            }
            if self.opts.feedforward {
                if let Some(l) = self.leader_idx {
                    let f = self.sources[l].f_a_hat.as_slice();
                    mat_vec_add(u, model.b_pinv_e.as_slice(), f);
                }
            }
            if pred && h + 1 < horizon {
                // Advance the predictions one step: the own agent with the
                // control just computed, the others with their held u (or
                // the sequence their packet carried).
                for (idx, s) in self.sources.iter_mut().enumerate() {
                    let u_s = if idx == self.me_idx {
                        &self.seq[h]
                    } else {
                        s.input_at(k + h as u64)
                    };
                    model.advance(&mut self.tmp, &s.x_bar, u_s, &s.f_a_hat);
                    s.x_bar.copy_from(&self.tmp);
                }
            }
        }
        if !pred {
            // Eq. (13) on held values: the same u for every delay.
            let (first, rest) = self.seq.split_at_mut(1);
            for u in rest {
                u.copy_from(&first[0]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::testing::paper;
    use nalgebra::{Const, Vector2};

    /// A packet with f_a_hat = u = z.
    fn pkt<'a>(
        agent: usize,
        stamp: u64,
        x: &'a Vector2<f64>,
        z: &'a Vector2<f64>,
    ) -> PacketRef<'a, Const<2>> {
        pkt_fa(agent, stamp, x, z, z)
    }

    fn pkt_fa<'a>(
        agent: usize,
        stamp: u64,
        x: &'a Vector2<f64>,
        f_a: &'a Vector2<f64>,
        u: &'a Vector2<f64>,
    ) -> PacketRef<'a, Const<2>> {
        PacketRef {
            agent,
            stamp,
            x_hat: x,
            f_a_hat: f_a,
            u,
            sequence: None,
        }
    }

    #[test]
    fn waits_for_every_source_then_computes_once_per_news() {
        let (sc, model) = paper();
        // Follower 1: leader (pinned), itself, followers 2 and 3.
        let mut c = Controller::new(&sc, &model, 1);
        assert_eq!(c.source_agents().collect::<Vec<_>>(), vec![0, 1, 2, 3]);
        let z = Vector2::zeros();
        let x = Vector2::new(1.0, 0.0);
        assert_eq!(c.receive(5, pkt(4, 1, &x, &z)), Receive::UnknownSource);
        assert_eq!(c.receive(5, pkt(0, 5, &x, &z)), Receive::FromFuture);
        for j in 0..3 {
            assert_eq!(c.receive(5, pkt(j, 1, &x, &z)), Receive::Accepted);
        }
        assert!(c.step(&model, 5).is_none(), "source 3 still unknown");
        assert_eq!(c.receive(5, pkt(3, 2, &x, &z)), Receive::Accepted);
        assert_eq!(c.receive(5, pkt(3, 2, &x, &z)), Receive::Duplicate);
        assert_eq!(c.receive(5, pkt(3, 1, &x, &z)), Receive::Stale);
        assert!(c.step(&model, 5).is_some());
        assert!(c.step(&model, 6).is_none(), "nothing new");
    }

    #[test]
    fn without_prediction_it_is_eq_13_on_held_values() {
        let (mut sc, model) = paper();
        sc.control.prediction = false;
        let mut c = Controller::new(&sc, &model, 4);
        // Follower 4: itself and follower 2 (a_42 = 1), not pinned.
        let x4 = Vector2::new(1.0, 2.0);
        let x2 = Vector2::new(0.5, -1.0);
        let fa4 = Vector2::new(0.3, 0.0);
        let z = Vector2::zeros();
        c.receive(9, pkt_fa(4, 3, &x4, &fa4, &z));
        c.receive(9, pkt(2, 7, &x2, &z));
        let seq = c.step(&model, 9).unwrap().to_vec();
        let phi = x4 - x2;
        let k = &sc.k_gain;
        let want =
            -sc.coupling * (k[(0, 0)] * phi[0] + k[(0, 1)] * phi[1]) - sc.b_pinv_e[(0, 0)] * 0.3;
        assert!((seq[0][0] - want).abs() < 1e-12);
        assert!(seq.iter().all(|u| u == &seq[0]));
        assert_eq!(seq.len(), 4);
    }

    #[test]
    fn prediction_matches_a_hand_rollout() {
        let (sc, model) = paper();
        let mut c = Controller::new(&sc, &model, 4);
        let x4 = Vector2::new(1.0, 2.0);
        let x2 = Vector2::new(0.5, -1.0);
        let u2 = Vector2::new(0.2, 0.0);
        let z = Vector2::zeros();
        c.receive(4, pkt_fa(4, 3, &x4, &z, &z));
        c.receive(4, pkt_fa(2, 2, &x2, &z, &u2));
        let seq = c.step(&model, 4).unwrap().to_vec();
        // By hand: bring both to k = 4, then roll the horizon.
        let adv = |x: Vector2<f64>, u: Vector2<f64>| model.a * x + model.b * u;
        let mut a4 = adv(x4, z);
        let mut a2 = adv(adv(x2, u2), u2);
        for u in &seq {
            let want = -sc.coupling * (model.k_gain * (a4 - a2));
            assert!((u - want).norm() < 1e-12, "{u} vs {want}");
            a4 = adv(a4, *u);
            a2 = adv(a2, u2);
        }
    }

    /// The cached prediction of a silent source (advanced one step per
    /// computation) gives the same bits as predicting from its stamp anew.
    #[test]
    fn cached_prediction_is_bit_identical_to_a_fresh_rollout() {
        let (sc, model) = paper();
        let x2 = Vector2::new(0.5, -1.0);
        let u2 = Vector2::new(0.2, -0.1);
        let f2 = Vector2::new(0.05, 0.0);
        let z = Vector2::zeros();
        let silent = |c: &mut Controller<Const<2>>, now: u64| {
            c.receive(now, pkt_fa(2, 2, &x2, &f2, &u2));
        };
        let mut kept = Controller::new(&sc, &model, 4);
        silent(&mut kept, 3);
        for k in 4..400u64 {
            let x4 = Vector2::new(1.0 + k as f64 * 1e-3, 2.0 - k as f64 * 2e-3);
            kept.receive(k, pkt(4, k - 1, &x4, &z));
            let a = kept.step(&model, k).unwrap().to_vec();
            let mut fresh = Controller::new(&sc, &model, 4);
            silent(&mut fresh, k);
            fresh.receive(k, pkt(4, k - 1, &x4, &z));
            let b = fresh.step(&model, k).unwrap().to_vec();
            for (ua, ub) in a.iter().zip(&b) {
                assert_eq!(
                    ua.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    ub.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "step {k}"
                );
            }
        }
    }
}
