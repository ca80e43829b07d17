//! The relay, without I/O: a seeded model of each (sender, receiver) link
//! that decides each packet's fate (lost, or delivered after tau in
//! 1..=tau_bar steps, possibly held back so later packets overtake it,
//! possibly duplicated); the network of a scenario's links with the timing
//! wheels that hand copies over when they are due (`network.rs`, shared by
//! the node and `ftc sim`); and the relay's protocol as a state machine
//! (`relay.rs`: lockstep clock, step closing, flow control, refusals,
//! resume). The ROS 2 node `/netsim` (`node.rs`, feature `node`) is only
//! its transport.
//!
//! Each link has its own random stream, seeded from (seed, channel,
//! sender, receiver), and every packet consumes the same six draws
//! whatever the parameters: changing the loss rate does not change the
//! delays (common random numbers, for fair sweeps).

pub mod network;
#[cfg(feature = "node")]
pub mod node;
pub mod relay;

pub use network::{Arrival, Handed, Handover, Network};

use ftc_params::rng::{stream_seed, Rng};
use ftc_params::{ChannelParams, DelayDist, LossModel};
use serde::Serialize;

/// Which side of the loop a link is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Observer of j -> controller of i.
    Sensor,
    /// Controller of i -> agent i.
    Actuator,
}

impl Channel {
    pub fn name(&self) -> &'static str {
        match self {
            Channel::Sensor => "sensor",
            Channel::Actuator => "actuator",
        }
    }
}

/// Counters of one link.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LinkStats {
    /// Packets handed to the link.
    pub sent: u64,
    /// Packets lost.
    pub dropped: u64,
    /// Extra copies made.
    pub duplicated: u64,
    /// Packets held back to tau_bar.
    pub reordered: u64,
    /// delay_histogram[tau] = copies delivered with delay tau (index 0 unused).
    pub delay_histogram: Vec<u64>,
}

/// The fate of one packet: the delays of the copies delivered (none if lost).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fate {
    pub first: Option<u32>,
    pub copy: Option<u32>,
}

impl Fate {
    pub fn delays(&self) -> impl Iterator<Item = u32> {
        self.first.into_iter().chain(self.copy)
    }
}

/// One directed link.
#[derive(Debug, Clone)]
pub struct Link {
    pub channel: Channel,
    pub from: usize,
    pub to: usize,
    params: ChannelParams,
    tau_bar: u32,
    rng: Rng,
    bad: bool,
    cdf: Vec<f64>,
    pub stats: LinkStats,
}

impl Link {
    pub fn new(
        channel: Channel,
        from: usize,
        to: usize,
        params: &ChannelParams,
        tau_bar: u32,
        seed: u64,
    ) -> Link {
        let ch = match channel {
            Channel::Sensor => 1,
            Channel::Actuator => 2,
        };
        let cdf = match &params.delay {
            DelayDist::Pmf(w) => {
                let total: f64 = w.iter().sum();
                let mut acc = 0.0;
                w.iter()
                    .map(|x| {
                        acc += x / total;
                        acc
                    })
                    .collect()
            }
            _ => Vec::new(),
        };
        Link {
            channel,
            from,
            to,
            params: params.clone(),
            tau_bar,
            rng: Rng::new(stream_seed(seed, &[ch, from as u64, to as u64])),
            bad: false,
            cdf,
            stats: LinkStats {
                delay_histogram: vec![0; tau_bar as usize + 1],
                ..LinkStats::default()
            },
        }
    }

    /// Changes the loss model at run time (e.g. a parameter set by a user).
    pub fn set_loss(&mut self, loss: LossModel) {
        self.params.loss = loss;
    }

    pub fn params(&self) -> &ChannelParams {
        &self.params
    }

    fn delay(&self, u: f64) -> u32 {
        match &self.params.delay {
            DelayDist::Uniform => 1 + ((u * self.tau_bar as f64) as u32).min(self.tau_bar - 1),
            DelayDist::Fixed(t) => *t,
            DelayDist::Pmf(_) => {
                let i = self
                    .cdf
                    .iter()
                    .position(|&c| u < c)
                    .unwrap_or(self.cdf.len() - 1);
                i as u32 + 1
            }
        }
    }

    /// Decides the fate of the next packet on this link.
    pub fn transmit(&mut self) -> Fate {
        let u_state = self.rng.uniform();
        let u_loss = self.rng.uniform();
        let u_delay = self.rng.uniform();
        let u_reorder = self.rng.uniform();
        let u_dup = self.rng.uniform();
        let u_dup_delay = self.rng.uniform();
        self.stats.sent += 1;
        let lost = match &self.params.loss {
            LossModel::Bernoulli(p) => u_loss < *p,
            LossModel::GilbertElliott(g) => {
                self.bad = if self.bad {
                    u_state >= g.p_bad_good
                } else {
                    u_state < g.p_good_bad
                };
                u_loss < if self.bad { g.loss_bad } else { g.loss_good }
            }
        };
        if lost {
            self.stats.dropped += 1;
            return Fate {
                first: None,
                copy: None,
            };
        }
        let mut first = self.delay(u_delay);
        if u_reorder < self.params.reorder {
            first = self.tau_bar;
            self.stats.reordered += 1;
        }
        let copy = if u_dup < self.params.duplicate {
            self.stats.duplicated += 1;
            Some(self.delay(u_dup_delay))
        } else {
            None
        };
        let fate = Fate {
            first: Some(first),
            copy,
        };
        for d in fate.delays() {
            self.stats.delay_histogram[d as usize] += 1;
        }
        fate
    }
}

/// Holds items until their step comes: slot (step mod slots), with
/// tau_bar + 1 slots for items sent at the current step. Slots keep their
/// capacity, so a warm wheel does not allocate.
#[derive(Debug, Clone)]
pub struct Wheel<T> {
    slots: Vec<Vec<T>>,
}

impl<T> Wheel<T> {
    pub fn new(tau_bar: u32) -> Wheel<T> {
        Wheel::with_slots(tau_bar as usize + 1)
    }

    /// A wheel for items due up to `slots - 1` steps after the first step
    /// not drained yet.
    pub fn with_slots(slots: usize) -> Wheel<T> {
        Wheel {
            slots: (0..slots).map(|_| Vec::new()).collect(),
        }
    }

    /// Schedules `item`, sent at step `now`, for step now + delay (1 <= delay <= tau_bar).
    #[inline]
    pub fn schedule(&mut self, now: u64, delay: u32, item: T) {
        debug_assert!(delay >= 1 && (delay as usize) < self.slots.len());
        self.schedule_at(now + 1, now + delay as u64, item);
    }

    /// Schedules `item` for step `due`, while `next` is the first step not
    /// drained yet (next <= due < next + slots).
    #[inline]
    pub fn schedule_at(&mut self, next: u64, due: u64, item: T) {
        let n = self.slots.len() as u64;
        assert!(
            due >= next && due - next < n,
            "step {due} is outside the wheel (steps {next}..{})",
            next + n
        );
        self.slots[(due % n) as usize].push(item);
    }

    /// The items due at step `now`, in the order they were scheduled.
    /// The caller must drain every step.
    #[inline]
    pub fn due(&mut self, now: u64) -> std::vec::Drain<'_, T> {
        let n = self.slots.len() as u64;
        self.slots[(now % n) as usize].drain(..)
    }

    /// The items due at step `now`, ordered by `key` (a stable sort, skipped
    /// when they were scheduled in that order).
    #[inline]
    pub fn due_sorted_by_key<K: Ord>(
        &mut self,
        now: u64,
        mut key: impl FnMut(&T) -> K,
    ) -> std::vec::Drain<'_, T> {
        let n = self.slots.len() as u64;
        let slot = &mut self.slots[(now % n) as usize];
        if !slot.is_sorted_by_key(&mut key) {
            slot.sort_by_key(key);
        }
        slot.drain(..)
    }

    /// Items in flight.
    pub fn pending(&self) -> usize {
        self.slots.iter().map(|s| s.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::Burst;

    fn chan(delay: DelayDist, loss: LossModel) -> ChannelParams {
        ChannelParams {
            delay,
            loss,
            reorder: 0.0,
            duplicate: 0.0,
        }
    }

    #[test]
    fn uniform_delays_cover_one_to_tau_bar_evenly() {
        let mut l = Link::new(
            Channel::Sensor,
            0,
            1,
            &chan(DelayDist::Uniform, LossModel::Bernoulli(0.0)),
            3,
            1,
        );
        let n = 60_000;
        for _ in 0..n {
            let f = l.transmit();
            let d = f.first.unwrap();
            assert!((1..=3).contains(&d));
        }
        let h = &l.stats.delay_histogram;
        assert_eq!(h[0], 0);
        for &c in &h[1..] {
            // Each count is Binomial(n, 1/3): sd ~ 115; allow 5 sd.
            assert!((c as f64 - n as f64 / 3.0).abs() < 600.0, "{h:?}");
        }
    }

    #[test]
    fn bernoulli_loss_rate() {
        let mut l = Link::new(
            Channel::Sensor,
            2,
            1,
            &chan(DelayDist::Fixed(2), LossModel::Bernoulli(0.2)),
            3,
            9,
        );
        let n = 50_000;
        for _ in 0..n {
            if let Some(d) = l.transmit().first {
                assert_eq!(d, 2);
            }
        }
        let rate = l.stats.dropped as f64 / n as f64;
        // sd = sqrt(0.2 * 0.8 / n) ~ 0.0018
        assert!((rate - 0.2).abs() < 0.01, "{rate}");
    }

    #[test]
    fn gilbert_elliott_mean_loss_and_burst_length() {
        let g = Burst {
            p_good_bad: 0.05,
            p_bad_good: 0.25,
            loss_good: 0.0,
            loss_bad: 1.0,
        };
        let want = g.mean_loss();
        let mut l = Link::new(
            Channel::Actuator,
            1,
            1,
            &chan(DelayDist::Uniform, LossModel::GilbertElliott(g)),
            2,
            4,
        );
        let n = 200_000;
        let mut bursts = 0u64;
        let mut prev_lost = false;
        for _ in 0..n {
            let lost = l.transmit().first.is_none();
            if lost && !prev_lost {
                bursts += 1;
            }
            prev_lost = lost;
        }
        let rate = l.stats.dropped as f64 / n as f64;
        assert!((rate - want).abs() < 0.01, "{rate} vs {want}");
        // Mean burst length of a Gilbert channel = 1 / p_bad_good = 4.
        let mean_burst = l.stats.dropped as f64 / bursts as f64;
        assert!((mean_burst - 4.0).abs() < 0.2, "{mean_burst}");
    }

    #[test]
    fn pmf_reorder_and_duplicates() {
        let mut p = chan(
            DelayDist::Pmf(vec![1.0, 0.0, 3.0]),
            LossModel::Bernoulli(0.0),
        );
        p.duplicate = 0.1;
        p.reorder = 0.05;
        let mut l = Link::new(Channel::Sensor, 0, 3, &p, 3, 2);
        let n = 100_000;
        for _ in 0..n {
            l.transmit();
        }
        let h = &l.stats.delay_histogram;
        assert_eq!(h[2], 0);
        let copies = (n + l.stats.duplicated) as f64;
        assert_eq!(h.iter().sum::<u64>() as f64, copies);
        let dup = l.stats.duplicated as f64 / n as f64;
        assert!((dup - 0.1).abs() < 0.005, "{dup}");
        let reo = l.stats.reordered as f64 / n as f64;
        assert!((reo - 0.05).abs() < 0.004, "{reo}");
        // P(delay 1) = 0.25 * (1 - 0.05) for first copies, 0.25 for duplicates.
        let want1 = 0.25 * 0.95 * n as f64 + 0.25 * l.stats.duplicated as f64;
        assert!(
            (h[1] as f64 - want1).abs() < 5.0 * want1.sqrt() + 50.0,
            "{h:?}"
        );
    }

    #[test]
    fn same_seed_same_stream_and_loss_does_not_move_delays() {
        let a = chan(DelayDist::Uniform, LossModel::Bernoulli(0.0));
        let b = chan(DelayDist::Uniform, LossModel::Bernoulli(0.5));
        let mut la = Link::new(Channel::Sensor, 0, 1, &a, 5, 11);
        let mut lb = Link::new(Channel::Sensor, 0, 1, &b, 5, 11);
        let mut la2 = Link::new(Channel::Sensor, 0, 1, &a, 5, 11);
        for _ in 0..1000 {
            let fa = la.transmit();
            assert_eq!(fa, la2.transmit());
            if let Some(d) = lb.transmit().first {
                assert_eq!(Some(d), fa.first);
            }
        }
        let mut other = Link::new(Channel::Sensor, 0, 2, &a, 5, 11);
        let same = (0..100)
            .filter(|_| other.transmit() == la.transmit())
            .count();
        assert!(same < 60, "links must have their own streams");
    }

    #[test]
    fn wheel_hands_items_over_when_due() {
        let mut w = Wheel::new(3);
        w.schedule(10, 1, "a");
        w.schedule(10, 3, "b");
        w.schedule(11, 2, "c");
        assert_eq!(w.due(11).collect::<Vec<_>>(), vec!["a"]);
        assert_eq!(w.due(12).count(), 0);
        assert_eq!(w.due(13).collect::<Vec<_>>(), vec!["b", "c"]);
        assert_eq!(w.pending(), 0);
    }
}
