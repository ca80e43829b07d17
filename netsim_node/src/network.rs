//! The relay's network: every link of a scenario, set up once, and the two
//! timing wheels that hold each copy of a packet until its step, inside the
//! relay machine (`relay.rs`), which the node `/netsim` drives with
//! messages and the reference simulation (`ftc sim`) in memory: they cannot
//! draw different fates or hand over in a different order.
//!
//! What a copy carries is the caller's: the node keeps the message itself,
//! the simulation `()` (its payloads stay in its own preallocated rings,
//! found again by sender and stamp). A warm network does not allocate.

use std::ops::Range;

use ftc_params::{LossModel, Scenario};

use crate::{Channel, Fate, Link, Wheel};

/// Copies handed over by one link, and those among them that reached the
/// relay after their due step (realtime; handed over at the next step).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Handed {
    pub delivered: u64,
    pub late: u64,
}

/// One copy in flight on a channel's link `link`.
#[derive(Debug, Clone)]
struct Held<T> {
    stamp: u64,
    link: u32,
    item: T,
}

/// A copy handed over at its step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arrival<T> {
    pub from: usize,
    pub to: usize,
    /// The step it was sent at (a packet's stamp, a sequence's generation step).
    pub stamp: u64,
    pub item: T,
}

/// One channel: its links and the wheel of their copies in flight.
#[derive(Debug, Clone)]
struct Lane<T> {
    links: Vec<Link>,
    handed: Vec<Handed>,
    wheel: Wheel<Held<T>>,
}

impl<T: Clone> Lane<T> {
    fn new(links: Vec<Link>, slots: usize) -> Lane<T> {
        Lane {
            handed: vec![Handed::default(); links.len()],
            links,
            wheel: Wheel::with_slots(slots),
        }
    }

    /// Sends `item`, sent at step `stamp`, on link `li`; a copy due before
    /// `next` (the first step not handed over yet) goes out at `next`.
    #[inline(always)]
    fn send(&mut self, li: usize, stamp: u64, item: &T, next: u64) -> Fate {
        let fate = self.links[li].transmit();
        for d in fate.delays() {
            let mut due = stamp + d as u64;
            if due < next {
                self.handed[li].late += 1;
                due = next;
            }
            self.wheel.schedule_at(
                next,
                due,
                Held {
                    stamp,
                    link: li as u32,
                    item: item.clone(),
                },
            );
        }
        fate
    }

    /// The copies due at step k, in the canonical order (stamp, then link:
    /// sender, then receiver) whatever order they reached the relay in.
    fn due(&mut self, k: u64) -> Arrivals<'_, T> {
        Arrivals {
            drain: self.wheel.due_sorted_by_key(k, |h| (h.stamp, h.link)),
            links: &self.links,
            handed: &mut self.handed,
        }
    }
}

/// The copies of one channel due at a step (see [`Network::hand_over`]).
pub struct Arrivals<'a, T> {
    drain: std::vec::Drain<'a, Held<T>>,
    links: &'a [Link],
    handed: &'a mut [Handed],
}

impl<T> Iterator for Arrivals<'_, T> {
    type Item = Arrival<T>;

    #[inline]
    fn next(&mut self) -> Option<Arrival<T>> {
        let h = self.drain.next()?;
        let li = h.link as usize;
        self.handed[li].delivered += 1;
        let l = &self.links[li];
        Some(Arrival {
            from: l.from,
            to: l.to,
            stamp: h.stamp,
            item: h.item,
        })
    }
}

/// What is due at one step: the sensor copies (to controllers), then the
/// actuator copies (to agents).
pub struct Handover<'a, S, A> {
    pub sensor: Arrivals<'a, S>,
    pub actuator: Arrivals<'a, A>,
}

/// Every link of a scenario and what is in flight on them.
#[derive(Debug, Clone)]
pub struct Network<S, A> {
    sensor: Lane<S>,
    actuator: Lane<A>,
    /// The sensor links leaving agent j (contiguous: set up sender by sender).
    out: Vec<Range<usize>>,
    /// Steps 0..next have been handed over.
    next: u64,
}

impl<S: Clone, A: Clone> Network<S, A> {
    /// The links of `sc`: a sensor link j -> i for every follower i that
    /// listens to agent j (followers in order), and an actuator link i -> i
    /// for every follower. Copies may be sent up to `lead` steps after the
    /// first step not handed over yet (the node accepts packets up to its
    /// future window ahead; the simulation sends only at the current step).
    pub fn new(sc: &Scenario, lead: u64) -> Network<S, A> {
        let tau_bar = sc.network.tau_bar;
        let seed = sc.network.seed;
        let mut sensor_links = Vec::new();
        let mut out = Vec::with_capacity(sc.dims.agents());
        for (j, list) in sc.subscriber_lists().iter().enumerate() {
            let first = sensor_links.len();
            for &i in list {
                let l = Link::new(Channel::Sensor, j, i, &sc.network.sensor, tau_bar, seed);
                sensor_links.push(l);
            }
            out.push(first..sensor_links.len());
        }
        let actuator_links = (1..sc.dims.agents())
            .map(|i| Link::new(Channel::Actuator, i, i, &sc.network.actuator, tau_bar, seed))
            .collect();
        // A copy sent at next + lead is due at most tau_bar steps later.
        let slots = (lead + tau_bar as u64 + 1) as usize;
        Network {
            sensor: Lane::new(sensor_links, slots),
            actuator: Lane::new(actuator_links, slots),
            out,
            next: 0,
        }
    }

    /// The first step not handed over yet.
    pub fn next_step(&self) -> u64 {
        self.next
    }

    /// Starts at step k instead of 0 (a relay respawned, or started late in
    /// realtime), before anything is sent.
    pub fn start_at(&mut self, k: u64) {
        debug_assert_eq!(
            self.sensor.wheel.pending() + self.actuator.wheel.pending(),
            0
        );
        self.next = k;
    }

    /// A packet of agent `from` of step `stamp` enters every sensor link
    /// leaving `from`; `seen` is told each link's fate.
    #[inline]
    pub fn send_packet(
        &mut self,
        from: usize,
        stamp: u64,
        item: &S,
        mut seen: impl FnMut(&Link, Fate),
    ) {
        for li in self.out[from].clone() {
            let fate = self.sensor.send(li, stamp, item, self.next);
            seen(&self.sensor.links[li], fate);
        }
    }

    /// A control sequence of follower `to` computed at step `stamp` enters
    /// its actuator link; returns its fate.
    #[inline]
    pub fn send_sequence(&mut self, to: usize, stamp: u64, item: &A) -> Fate {
        self.actuator.send(to - 1, stamp, item, self.next)
    }

    /// Hands over everything due at step k, the step after the last one
    /// handed over. The caller must drain both channels.
    #[inline]
    pub fn hand_over(&mut self, k: u64) -> Handover<'_, S, A> {
        debug_assert_eq!(k, self.next, "steps are handed over in order");
        self.next = k + 1;
        Handover {
            sensor: self.sensor.due(k),
            actuator: self.actuator.due(k),
        }
    }

    /// Every link, sensor links first (in set-up order), then actuator links.
    pub fn links(&self) -> impl Iterator<Item = &Link> {
        self.sensor.links.iter().chain(&self.actuator.links)
    }

    /// Every link (in the order of [`Network::links`]) with what it handed over.
    pub fn handed(&self) -> impl Iterator<Item = (&Link, Handed)> {
        let s = self
            .sensor
            .links
            .iter()
            .zip(self.sensor.handed.iter().copied());
        s.chain(
            self.actuator
                .links
                .iter()
                .zip(self.actuator.handed.iter().copied()),
        )
    }

    /// Bernoulli loss `p` on every link of `channel` (all links if None).
    pub fn set_loss(&mut self, channel: Option<Channel>, p: f64) {
        let links = self.sensor.links.iter_mut().chain(&mut self.actuator.links);
        for l in links {
            if channel.is_none_or(|c| c == l.channel) {
                l.set_loss(LossModel::Bernoulli(p));
            }
        }
    }

    /// Copies in flight.
    pub fn pending(&self) -> usize {
        self.sensor.wheel.pending() + self.actuator.wheel.pending()
    }
}
