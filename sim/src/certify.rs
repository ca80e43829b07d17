//! `spectral_radii.network_random`: the per-step growth factor of the
//! networked loop under the scenario's own random network (delays,
//! reordering, duplicates and loss, drawn by the relay's link model with
//! the scenario's seed), with periodic transmission.
//!
//! With random delays the loop is a switched linear system; its growth
//! rate is the top Lyapunov exponent, estimated here from one long seeded
//! run of the loop itself (relative to the leader, exact estimates, as in
//! `ftc_params::netloop`): the plants, every controller's held packet per
//! source (newest stamp wins, eqs. 15-16), its prediction and horizon
//! (eqs. 35-36), the sequences in flight and each agent's compensator
//! (eq. 18), renormalised as it goes so it neither overflows nor
//! underflows. The rate is (log |z(T)| - log |z(W)|) / (T - W) after a
//! warm-up of W steps; the observer's own radius bounds it from below
//! (observer errors decay on their own, docs/model.md). Because the
//! links are the relay's own (same seeds, one draw per packet in the same
//! order), the first `steps` of this run see exactly the delays of a
//! periodic `ftc sim` of the scenario.

pub use ftc_params::PacketInputs;
use ftc_params::Scenario;
use nalgebra::{DMatrix, DVector};
use netsim_node::{Channel, Link};

/// Steps of the estimate (at least; a longer scenario uses its own length).
pub const LYAPUNOV_STEPS: u64 = 4000;

struct Held {
    stamp: u64,
    x: DVector<f64>,
    u: DVector<f64>,
    /// With `PacketInputs::Sequence`: the sequence the sender held at
    /// the stamp (its stamp k* and U).
    seq: Option<Stamped>,
}

/// A control sequence and its stamp k*.
type Stamped = (u64, Vec<DVector<f64>>);

impl Held {
    /// The input a receiver predicts the sender applies at step t >= stamp.
    fn u_at(&self, t: u64, tau_bar: u64, comp: bool) -> &DVector<f64> {
        match &self.seq {
            Some((ks, seq)) => {
                let idx = if comp { (t - ks).min(tau_bar) } else { 0 };
                &seq[idx as usize]
            }
            None => &self.u,
        }
    }
}

struct Source {
    agent: usize,
    weight: f64,
    held: Option<Held>,
}

struct Ctl {
    sources: Vec<Source>,
    me: usize,
    fresh: bool,
}

/// The loop of `sc` under its random network.
struct RandomLoop<'a> {
    sc: &'a Scenario,
    inputs: PacketInputs,
    /// Per agent, the sequence it held at each of the last tau_bar + 1 steps.
    hist_seq: Vec<Vec<Option<Stamped>>>,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    ring: u64,
    x: Vec<DVector<f64>>,
    /// Per agent, (x, u) of the last tau_bar + 1 steps (what its packets carry).
    hist: Vec<Vec<(DVector<f64>, DVector<f64>)>>,
    ctls: Vec<Ctl>,
    /// Per follower: the sequences it computed, by stamp mod ring.
    seq_ring: Vec<Vec<Vec<DVector<f64>>>>,
    /// Per agent: the newest sequence it holds (stamp, U).
    comp: Vec<Option<(u64, Vec<DVector<f64>>)>>,
    sensor_links: Vec<Link>,
    sensor_out: Vec<Vec<usize>>,
    actuator_links: Vec<Link>,
    /// (due step, link, stamp) in flight.
    sensor_flight: Vec<(u64, usize, u64)>,
    actuator_flight: Vec<(u64, usize, u64)>,
    log_scale: f64,
}

impl<'a> RandomLoop<'a> {
    fn new(sc: &'a Scenario, inputs: PacketInputs) -> RandomLoop<'a> {
        let (n, m) = (sc.dims.n, sc.dims.m);
        let na = sc.dims.agents();
        let tb = sc.network.tau_bar;
        let ring = tb as u64 + 1;
        let mut x: Vec<DVector<f64>> = (0..na).map(|i| &sc.x0[i] - &sc.x0[0]).collect();
        if x.iter().all(|v| v.amax() == 0.0) {
            // Followers start on the leader: excite every follower anyway.
            for (i, v) in x.iter_mut().enumerate().skip(1) {
                *v = DVector::from_fn(n, |r, _| 1.0 / (1.0 + r as f64 + i as f64));
            }
        }
        let subscribers = sc.subscriber_lists();
        let mut sensor_links = Vec::new();
        let mut sensor_out = vec![Vec::new(); na];
        for (j, out) in sensor_out.iter_mut().enumerate() {
            for &i in &subscribers[j] {
                out.push(sensor_links.len());
                let ch = &sc.network.sensor;
                sensor_links.push(Link::new(Channel::Sensor, j, i, ch, tb, sc.network.seed));
            }
        }
        let actuator_links = (1..na)
            .map(|i| {
                let ch = &sc.network.actuator;
                Link::new(Channel::Actuator, i, i, ch, tb, sc.network.seed)
            })
            .collect();
        let ctls = (1..na)
            .map(|i| Ctl {
                sources: sc
                    .sources(i)
                    .into_iter()
                    .map(|j| Source {
                        agent: j,
                        weight: sc.source_weight(i, j),
                        held: None,
                    })
                    .collect(),
                me: i,
                fresh: false,
            })
            .collect();
        let zero_seq = || vec![DVector::zeros(m); ring as usize];
        RandomLoop {
            sc,
            inputs,
            hist_seq: vec![vec![None; ring as usize]; na],
            a: sc.a.clone(),
            b: sc.b.clone(),
            ring,
            x,
            hist: (0..na)
                .map(|_| vec![(DVector::zeros(n), DVector::zeros(m)); ring as usize])
                .collect(),
            ctls,
            seq_ring: (1..na).map(|_| vec![zero_seq(); ring as usize]).collect(),
            comp: vec![None; na],
            sensor_links,
            sensor_out,
            actuator_links,
            sensor_flight: Vec::new(),
            actuator_flight: Vec::new(),
            log_scale: 0.0,
        }
    }

    fn step(&mut self, k: u64) {
        let ring = self.ring;
        let tb = self.sc.network.tau_bar as u64;
        // 1. Deliveries due at k.
        for (li, stamp) in take_due(&mut self.sensor_flight, k) {
            let (from, to) = (self.sensor_links[li].from, self.sensor_links[li].to);
            let (hx, hu) = &self.hist[from][(stamp % ring) as usize];
            let hseq = &self.hist_seq[from][(stamp % ring) as usize];
            let ctl = &mut self.ctls[to - 1];
            let src = ctl
                .sources
                .iter_mut()
                .find(|s| s.agent == from)
                .expect("a link's sender is a source of its receiver");
            if src.held.as_ref().is_none_or(|h| h.stamp < stamp) {
                src.held = Some(Held {
                    stamp,
                    x: hx.clone(),
                    u: hu.clone(),
                    seq: hseq.clone(),
                });
                ctl.fresh = true;
            }
        }
        for (f, stamp) in take_due(&mut self.actuator_flight, k) {
            let agent = f + 1;
            if self.comp[agent].as_ref().is_none_or(|(s, _)| *s < stamp) {
                let seq = self.seq_ring[f][(stamp % ring) as usize].clone();
                self.comp[agent] = Some((stamp, seq));
            }
        }
        // 2-5. Each agent: u(k) (eq. 18), its packets, its controller, x(k+1).
        let comp_on = self.sc.control.delay_compensation;
        for ag in 0..self.x.len() {
            let u = match &self.comp[ag] {
                Some((s, seq)) if ag > 0 => {
                    let idx = if comp_on { (k - s).min(tb) } else { 0 };
                    seq[idx as usize].clone()
                }
                _ => DVector::zeros(self.sc.dims.m),
            };
            let slot = (k % ring) as usize;
            self.hist[ag][slot] = (self.x[ag].clone(), u.clone());
            if self.inputs == PacketInputs::Sequence && ag > 0 {
                self.hist_seq[ag][slot] = self.comp[ag].clone();
            }
            for &li in &self.sensor_out[ag] {
                for d in self.sensor_links[li].transmit().delays() {
                    self.sensor_flight.push((k + d as u64, li, k));
                }
            }
            if ag > 0 && self.compute(ag - 1, k) {
                for d in self.actuator_links[ag - 1].transmit().delays() {
                    self.actuator_flight.push((k + d as u64, ag - 1, k));
                }
            }
            self.x[ag] = &self.a * &self.x[ag] + &self.b * &u;
        }
    }

    /// The controller of follower f + 1 at step k: U stamped k if news came
    /// and every source is known (as `controller_node::Controller::step`).
    fn compute(&mut self, f: usize, k: u64) -> bool {
        let ctl = &mut self.ctls[f];
        if !ctl.fresh || ctl.sources.iter().any(|s| s.held.is_none()) {
            return false;
        }
        ctl.fresh = false;
        let (a, b) = (&self.a, &self.b);
        let pred = self.sc.control.prediction;
        let (tb, comp_on) = (
            self.sc.network.tau_bar as u64,
            self.sc.control.delay_compensation,
        );
        let mut xbar: Vec<DVector<f64>> = ctl
            .sources
            .iter()
            .map(|s| {
                let h = s.held.as_ref().expect("ready");
                let mut x = h.x.clone();
                if pred {
                    for t in h.stamp..k {
                        x = a * &x + b * h.u_at(t, tb, comp_on);
                    }
                }
                x
            })
            .collect();
        let me = ctl
            .sources
            .iter()
            .position(|s| s.agent == ctl.me)
            .expect("own");
        let seq = &mut self.seq_ring[f][(k % self.ring) as usize];
        let horizon = if pred { seq.len() } else { 1 };
        let c = self.sc.coupling;
        for (h, u_h) in seq.iter_mut().enumerate().take(horizon) {
            let mut phi = DVector::zeros(a.nrows());
            for (idx, s) in ctl.sources.iter().enumerate() {
                if idx != me && s.weight != 0.0 {
                    phi += (&xbar[me] - &xbar[idx]) * s.weight;
                }
            }
            *u_h = &self.sc.k_gain * phi * (-c);
            if pred && h + 1 < horizon {
                for (idx, s) in ctl.sources.iter().enumerate() {
                    let u = if idx == me {
                        &*u_h
                    } else {
                        s.held
                            .as_ref()
                            .expect("ready")
                            .u_at(k + h as u64, tb, comp_on)
                    };
                    xbar[idx] = a * &xbar[idx] + b * u;
                }
            }
        }
        if !pred {
            let first = seq[0].clone();
            for u in seq.iter_mut().skip(1) {
                u.copy_from(&first);
            }
        }
        true
    }

    /// Every number of the loop's state, for the norm and the rescaling.
    fn state_mut(&mut self) -> impl Iterator<Item = &mut DVector<f64>> {
        let xs = self.x.iter_mut();
        let hist = self.hist.iter_mut().flatten().flat_map(|(x, u)| [x, u]);
        let held = self
            .ctls
            .iter_mut()
            .flat_map(|c| c.sources.iter_mut())
            .filter_map(|s| s.held.as_mut())
            .flat_map(|h| {
                let seq = h.seq.iter_mut().flat_map(|(_, v)| v.iter_mut());
                [&mut h.x, &mut h.u].into_iter().chain(seq)
            });
        let hseq = self
            .hist_seq
            .iter_mut()
            .flatten()
            .flatten()
            .flat_map(|(_, v)| v.iter_mut());
        let seqs = self.seq_ring.iter_mut().flatten().flatten();
        let comps = self
            .comp
            .iter_mut()
            .flatten()
            .flat_map(|(_, s)| s.iter_mut());
        xs.chain(hist)
            .chain(held)
            .chain(seqs)
            .chain(comps)
            .chain(hseq)
    }

    /// log of the state's size, rescaling it to 1 when it leaves [1e-50, 1e50].
    fn log_norm(&mut self) -> f64 {
        let norm = self.state_mut().map(|v| v.amax()).fold(0.0, f64::max);
        if !(norm.is_finite() && norm > 0.0) {
            return if norm == 0.0 {
                f64::NEG_INFINITY
            } else {
                f64::INFINITY
            };
        }
        if !(1e-50..=1e50).contains(&norm) {
            for v in self.state_mut() {
                *v /= norm;
            }
            self.log_scale += norm.ln();
            return self.log_scale;
        }
        self.log_scale + norm.ln()
    }
}

/// The per-step growth factor of the loop under the scenario's random
/// network (at least the observer's radius), over max(steps, 4000) steps.
pub fn network_random(sc: &Scenario) -> f64 {
    if sc.radii.network.is_nan() {
        return f64::NAN; // network_certificate: false
    }
    growth(sc, sc.control.packet_inputs, sc.steps.max(LYAPUNOV_STEPS)).max(sc.radii.observer)
}

/// The loop's per-step growth over `total` steps (observer excluded).
pub fn growth(sc: &Scenario, inputs: PacketInputs, total: u64) -> f64 {
    let warm = (8 * sc.network.tau_bar as u64 + 20).min(total / 4);
    let mut lp = RandomLoop::new(sc, inputs);
    let mut start = 0.0;
    for k in 0..total {
        lp.step(k);
        if k + 1 == warm {
            start = lp.log_norm();
        } else if (k + 1) % 8 == 0 {
            lp.log_norm();
        }
    }
    let end = lp.log_norm();
    if end == f64::NEG_INFINITY {
        0.0
    } else if end.is_finite() && start.is_finite() {
        ((end - start) / (total - warm) as f64).exp()
    } else {
        f64::INFINITY
    }
}

/// The loop's growth with a constant delay pair, no loss, reordering or
/// duplicates, coupling c (a measurement of `inputs` variants).
pub fn fixed_pair_growth(
    sc: &Scenario,
    c: f64,
    pair: ftc_params::netloop::DelayPair,
    inputs: PacketInputs,
) -> f64 {
    let mut s = sc.clone();
    s.coupling = c;
    let fixed = |d: u32| ftc_params::ChannelParams {
        delay: ftc_params::DelayDist::Fixed(d),
        loss: ftc_params::LossModel::Bernoulli(0.0),
        reorder: 0.0,
        duplicate: 0.0,
    };
    s.network.sensor = fixed(pair.sensor);
    s.network.actuator = fixed(pair.actuator);
    growth(&s, inputs, 2000)
}

/// Takes the entries of `flight` (due, link or follower, stamp) due at `k`
/// out of it, in the order the loop has always visited them (a swap_remove
/// scan from the front), as (link or follower, stamp).
fn take_due(flight: &mut Vec<(u64, usize, u64)>, k: u64) -> Vec<(usize, u64)> {
    let mut due = Vec::new();
    let mut i = 0;
    while i < flight.len() {
        let (at, what, stamp) = flight[i];
        if at == k {
            flight.swap_remove(i);
            due.push((what, stamp));
        } else {
            i += 1;
        }
    }
    due
}

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::netloop::{delay_pairs, NetLoop};

    fn load(file: &str, over: &[&str]) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../params")
            .join(file);
        let map = ftc_params::parse_overrides(over.iter().copied()).unwrap();
        Scenario::load(&path, &map).unwrap()
    }

    /// With a fixed delay on each channel the random loop is the constant
    /// one: its growth is the matrix's radius.
    #[test]
    fn fixed_delays_give_the_matrix_radius() {
        for (s, a) in [(1, 1), (3, 1), (2, 3)] {
            let sc = load(
                "paper.yaml",
                &[
                    "network.sensor.delay:=fixed",
                    &format!("network.sensor.delay_fixed:={s}"),
                    "network.actuator.delay:=fixed",
                    &format!("network.actuator.delay_fixed:={a}"),
                    "gains.coupling:=0.45",
                    "allow_unstable:=true",
                ],
            );
            let pairs = delay_pairs(&sc);
            assert_eq!(pairs.len(), 1);
            let want = NetLoop::of(&sc)
                .radius(sc.coupling, pairs[0])
                .max(sc.radii.observer);
            let got = network_random(&sc);
            assert!(
                (got.ln() - want.ln()).abs() < 0.01,
                "({s}, {a}): {got} vs {want}"
            );
        }
    }
}

#[cfg(test)]
mod variant_tests {
    use super::*;
    use ftc_params::netloop::{DelayPair, NetLoop};

    fn paper() -> Scenario {
        ftc_params::testing::shipped("paper.yaml")
    }

    /// With tau_a = tau_bar the sender applies the last element of the
    /// sequence it holds, which is the control in its packet: both
    /// variants are the same loop. With held inputs the growth is the
    /// matrix's radius.
    #[test]
    fn sender_sequence_equals_held_inputs_when_the_actuator_delay_is_tau_bar() {
        let sc = paper();
        let nl = NetLoop::of(&sc);
        for c in [0.2, 0.5] {
            for s in 1..=3 {
                let d = DelayPair {
                    sensor: s,
                    actuator: 3,
                };
                let held = fixed_pair_growth(&sc, c, d, PacketInputs::Held);
                let seq = fixed_pair_growth(&sc, c, d, PacketInputs::Sequence);
                // (The same loop; the state's norm also counts the
                // sequences the variant carries, so the finite-run
                // estimates differ in the fourth digit.)
                assert!(
                    (held.ln() - seq.ln()).abs() < 1e-3,
                    "c {c} {d}: {held} {seq}"
                );
                assert!((held.ln() - nl.radius(c, d).ln()).abs() < 0.01, "c {c} {d}");
            }
        }
        // With a shorter actuator delay the variant is another loop.
        let d = DelayPair {
            sensor: 3,
            actuator: 1,
        };
        let held = fixed_pair_growth(&sc, 0.5, d, PacketInputs::Held);
        let seq = fixed_pair_growth(&sc, 0.5, d, PacketInputs::Sequence);
        assert!((held.ln() - seq.ln()).abs() > 1e-2, "{held} {seq}");
    }
}

#[cfg(test)]
mod sequence_matrix_tests {
    use super::*;
    use ftc_params::netloop::{all_pairs, NetLoop, Predictor};

    /// The sender-sequence variant's matrix against the loop run with that
    /// variant: the same growth.
    #[test]
    fn sequence_matrix_radius_is_the_variants_growth() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
        let sc = Scenario::load(&path, &ftc_params::ParamMap::new()).unwrap();
        let mut nl = NetLoop::of(&sc);
        nl.predictor = Predictor::SenderSequence;
        for c in [0.3, 0.6, 0.9] {
            for d in all_pairs(3) {
                let want = fixed_pair_growth(&sc, c, d, PacketInputs::Sequence);
                let got = nl.radius(c, d);
                assert!(
                    (got.ln() - want.ln()).abs() < 0.01,
                    "c {c} {d}: matrix {got} run {want}"
                );
            }
        }
    }
}
