//! The relay's protocol as a state machine with no I/O (the node `/netsim`
//! is its transport, `node.rs`): what it accepts and refuses, when a step
//! starts, when a step is closed, and what it hands over.
//!
//! [`Relay::handle`] takes one input (a message that arrived, a timer, a
//! parameter change) and the wall-clock time, [`Relay::poll_output`] gives
//! what to publish, in order; [`Relay::next_wakeup`] says when the next period starts
//! (realtime). Every rule of the node apart from moving messages is here,
//! and unit-tested below with a virtual clock:
//!
//! - Lockstep: step k starts (`/clock` = k, then one `control_in` and one
//!   `packets_in` per follower) once the graph is up (every node on
//!   `/ftc/ready`), step k - 1 is closed, and the collector, if there is
//!   one, has reported every row up to k - [`COLLECTOR_WINDOW`]. Step k is
//!   closed (`/ftc/step_closed`) once every observer and controller has
//!   reported it on `/ftc/step_done` and every packet they announced there
//!   has arrived.
//! - Realtime: step k starts at start + k period (or when an outside
//!   `/clock` reaches it, with use_sim_time); late copies go out at the
//!   next step and count as late.
//! - Refused, and counted by reason: packets and sequences from the wrong
//!   sender, malformed, from the far future, stale (lockstep), duplicated;
//!   step reports from unknown nodes or the far future; undecodable samples.
//! - A relay respawned after step s continues at s + 1, takes the replays
//!   of older steps for what they are (`replayed_ignored`), and does not
//!   wait for the graph to come up again.
//! - A lockstep graph that has not moved for a diagnostics period gets the
//!   last deliveries again (a sample lost while a peer restarted).

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};

use ftc_params::machine::Machine;
use ftc_params::validate::{self, Reject};
use ftc_params::{agent_namespace, Scenario};

use crate::{Channel, Fate, Handed, Handover, Link, Network};

/// Lockstep: how many steps the collector may be behind the step handed over
/// (every per-step writer keeps the last `STEP_HISTORY_DEPTH` samples: what
/// it missed is still there).
pub const COLLECTOR_WINDOW: u64 = 32;

/// Realtime: step 0 starts this long after the relay has seen every node
/// READY (time for `/ftc/start_time` to reach every agent).
pub const START_MARGIN_MS: u64 = 500;
const _: () = assert!(COLLECTOR_WINDOW < validate::STEP_HISTORY_DEPTH as u64);

/// Duplicate guards this many steps before the first step not closed are
/// forgotten.
const GUARD_HORIZON: u64 = 256;

/// The relay's parameters that may be set at run time (Bernoulli loss).
pub const SETTABLE: &[&str] = &[
    "network.loss",
    "network.sensor.loss",
    "network.actuator.loss",
];

/// The channel a loss parameter of [`SETTABLE`] sets (None: both).
pub fn loss_channel(param: &str) -> Option<Channel> {
    match param {
        "network.sensor.loss" => Some(Channel::Sensor),
        "network.actuator.loss" => Some(Channel::Actuator),
        _ => None,
    }
}

/// What the relay reads of a trigger packet and of a control sequence
/// (the node's messages, or the plain structs in the tests).
pub use ftc_params::view::{PacketView, SequenceView};

/// What starts a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// The graph: step k once step k - 1 is closed (and flow control).
    Lockstep,
    /// The wall clock: step k at `start_ns + k * period_ns` (ns since the epoch).
    Realtime { start_ns: u64, period_ns: u64 },
    /// The wall clock, step 0 not fixed yet: once every node of the graph
    /// is up (READY), step 0 is fixed `margin_ns` later and announced
    /// ([`Output::StartTime`], `/ftc/start_time`); then as `Realtime`.
    RealtimeOnReady { period_ns: u64, margin_ns: u64 },
    /// Someone else's `/clock` (use_sim_time); in lockstep mode a step
    /// also waits for the previous one to close.
    SimTime { realtime: bool },
}

impl Pace {
    fn realtime(&self) -> bool {
        !matches!(self, Pace::Lockstep | Pace::SimTime { realtime: false })
    }
}

/// How the relay runs, from the node's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub pace: Pace,
    /// The collector's node name (`-p collector:=/ftc_launch`), lockstep flow control.
    pub collector: Option<String>,
    /// Nodes besides the control graph that lockstep waits for (`expected_nodes`).
    pub expected_nodes: Vec<String>,
    /// Benchmark mode: every packet forwarded at once, no link model, no clock.
    pub passthrough: bool,
    /// Respawned: the last step closed before (`resume.step`).
    pub resume: Option<u64>,
}

impl Config {
    pub fn lockstep() -> Config {
        Config {
            pace: Pace::Lockstep,
            collector: None,
            expected_nodes: Vec::new(),
            passthrough: false,
            resume: None,
        }
    }
}

/// Something that reached the relay, or a time that came.
#[derive(Debug, Clone, PartialEq)]
pub enum Input<P, C> {
    /// A timer fired, or the node has just started: only time has passed.
    Wake,
    /// A node is up (`/ftc/ready`).
    Ready { node: String },
    /// A node has finished `step` having sent `sent` messages to the relay
    /// (`/ftc/step_done`; also the collector's rows).
    StepDone { node: String, step: u64, sent: u32 },
    /// On `/<agent>/packet` of agent `topic`.
    Packet { topic: usize, packet: P },
    /// On `/follower_<topic>/control`.
    Sequence { topic: usize, sequence: C },
    /// A sample on one of the relay's inputs that could not be decoded.
    Undecodable,
    /// An outside `/clock` reached `step` (use_sim_time).
    Clock { step: u64 },
    /// Bernoulli loss `p` on `channel` (both if None), set at run time.
    SetLoss { channel: Option<Channel>, p: f64 },
    /// The diagnostics period has passed.
    Tick,
}

/// What one follower receives at a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery<P, C> {
    /// 1..=N.
    pub receiver: usize,
    /// For its controller (`packets_in`), by stamp then sender.
    pub packets: Vec<P>,
    /// For its agent (`control_in`), by generation step.
    pub sequences: Vec<C>,
}

/// What to publish, in this order.
#[derive(Debug, Clone, PartialEq)]
pub enum Output<P, C> {
    /// `/clock` = step.
    Clock(u64),
    /// Step `step` starts: every follower's `control_in`, then every `packets_in`.
    Deliver {
        step: u64,
        deliveries: Vec<Delivery<P, C>>,
    },
    /// Passthrough: a packet to a receiver at once.
    Forward { receiver: usize, packet: P },
    /// `/netsim/link_stats` as of step `step` ([`Relay::link_reports`]).
    LinkStats { step: u64 },
    /// `/ftc/step_closed` of `step` (lockstep).
    StepClosed { step: u64 },
    /// The graph has stalled: the last deliveries again.
    Republish,
    /// Realtime: step 0 starts at this wall-clock time (ns since the
    /// epoch), on `/ftc/start_time`; every agent waits for it.
    StartTime(u64),
}

/// Refused messages by reason (`rejected:<reason>` on /diagnostics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Refused {
    pub wrong_length: u64,
    pub not_finite: u64,
    pub unknown_agent: u64,
    pub from_future: u64,
    pub stale: u64,
    pub duplicate: u64,
    pub wrong_receiver: u64,
    pub bad_field: u64,
    pub wrong_sender: u64,
    pub undecodable: u64,
}

impl Refused {
    fn count(&mut self, r: Reject) {
        *match r {
            Reject::WrongLength => &mut self.wrong_length,
            Reject::NotFinite => &mut self.not_finite,
            Reject::UnknownAgent => &mut self.unknown_agent,
            Reject::FromFuture => &mut self.from_future,
            Reject::Stale => &mut self.stale,
            Reject::Duplicate => &mut self.duplicate,
            Reject::WrongReceiver => &mut self.wrong_receiver,
            Reject::BadField => &mut self.bad_field,
            Reject::WrongSender => &mut self.wrong_sender,
        } += 1;
    }

    /// Every reason with its `rejected:<reason>` key.
    pub fn by_key(&self) -> [(&'static str, u64); 10] {
        [
            ("rejected:wrong_length", self.wrong_length),
            ("rejected:not_finite", self.not_finite),
            ("rejected:unknown_agent", self.unknown_agent),
            ("rejected:from_future", self.from_future),
            ("rejected:stale", self.stale),
            ("rejected:duplicate", self.duplicate),
            ("rejected:wrong_receiver", self.wrong_receiver),
            ("rejected:bad_field", self.bad_field),
            ("rejected:wrong_sender", self.wrong_sender),
            ("rejected:undecodable", self.undecodable),
        ]
    }

    pub fn total(&self) -> u64 {
        self.by_key().iter().map(|(_, n)| n).sum()
    }
}

/// The relay's counters (/diagnostics keys in [`Counters::by_key`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Packets and sequences received (passthrough: none counted).
    pub messages_in: u64,
    pub refused: Refused,
    /// Stale messages after a respawn: replays of steps closed before.
    pub replayed_ignored: u64,
    /// Stalls that got the last deliveries again.
    pub republished: u64,
    /// Copies of a packet or sequence already taken (its sender's
    /// republish after a stall, [`Machine::handle_copy`]): neither used
    /// again nor rejected.
    pub repeats: u64,
    /// Realtime: steps started after their period had passed.
    pub deadline_misses: u64,
    /// The last step closed by this relay (None before the first).
    pub last_step: Option<u64>,
}

impl Counters {
    /// Every counter with its /diagnostics key (`rejected` is the sum of
    /// the `rejected:<reason>` ones).
    pub fn by_key(&self) -> impl Iterator<Item = (&'static str, u64)> {
        [
            ("messages_in", self.messages_in),
            ("rejected", self.refused.total()),
            ("replayed_ignored", self.replayed_ignored),
            ("republished", self.republished),
            ("repeats", self.repeats),
            ("deadline_misses", self.deadline_misses),
        ]
        .into_iter()
        .chain(self.refused.by_key())
    }

    fn refuse(&mut self, r: Reject) {
        self.refused.count(r);
    }
}

/// One link's counters for `/netsim/link_stats`.
#[derive(Debug, Clone, Copy)]
pub struct LinkReport<'a> {
    pub link: &'a Link,
    pub handed: Handed,
}

/// Per step, lockstep: what each observer and controller announced and
/// what has arrived from it (index: [`Relay`]'s reporters).
#[derive(Debug, Clone)]
struct Book {
    announced: Vec<Option<u32>>,
    arrived: Vec<u32>,
}

impl Book {
    fn new(reporters: usize) -> Book {
        Book {
            announced: vec![None; reporters],
            arrived: vec![0; reporters],
        }
    }

    fn complete(&self) -> bool {
        self.announced
            .iter()
            .zip(&self.arrived)
            .all(|(a, &r)| a.is_some_and(|s| r >= s))
    }
}

/// Duplicate guard: (step, agent, control sequence?).
type Guard = (u64, u32, bool);

/// The relay: the network of links and the step protocol around it.
pub struct Relay<P, C> {
    network: Network<P, C>,
    config: Config,
    realtime: bool,
    steps: u64,
    followers: usize,
    /// Lengths a packet's x_hat, f_a_hat, u and a sequence's control must have.
    n: usize,
    qa: usize,
    m: usize,
    tau_bar: u32,
    /// Followers listening to each agent (passthrough).
    subscribers: Vec<Vec<usize>>,
    /// Observers (agents 0..=N) then controllers (followers 1..=N), by name.
    reporters: HashMap<String, usize>,
    names: Vec<String>,
    /// Lockstep: nodes not yet up.
    waiting: BTreeSet<String>,
    /// The collector has every row up to this step.
    collected: Option<u64>,
    /// The last step of an outside /clock.
    clock_step: Option<u64>,
    books: BTreeMap<u64, Book>,
    seen: BTreeSet<Guard>,
    /// Steps 0..closed are closed.
    closed: u64,
    /// (closed, next step) at the last tick.
    progress_mark: (u64, u64),
    delivered_any: bool,
    counters: Counters,
    /// What to publish, in order ([`Relay::poll_output`]).
    out: VecDeque<Output<P, C>>,
}

impl<P: Clone, C: Clone> Relay<P, C> {
    /// The relay of scenario `sc`, started at wall-clock time `now_ns`.
    pub fn new(sc: &Scenario, config: Config, now_ns: u64) -> Relay<P, C> {
        Relay::with_lead(sc, config, now_ns, validate::FUTURE_WINDOW)
    }

    /// `ftc sim`'s in-memory transport: the relay of a lockstep run whose
    /// machines are all in this process, driven by [`Relay::start_direct`],
    /// [`Relay::packet_direct`], [`Relay::sequence_direct`] and
    /// [`Relay::close_direct`] instead of messages. There is no graph to
    /// wait for and no copy is sent ahead of the step being run (its
    /// wheels span tau_bar + 1 steps).
    pub fn in_memory(sc: &Scenario) -> Relay<P, C> {
        let mut r = Relay::with_lead(sc, Config::lockstep(), 0, 0);
        r.waiting.clear();
        r
    }

    /// The relay, accepting copies up to `lead` steps after the first step
    /// not handed over yet.
    fn with_lead(sc: &Scenario, config: Config, now_ns: u64, lead: u64) -> Relay<P, C> {
        let dims = sc.dims;
        let na = dims.agents();
        let names: Vec<String> = (0..na)
            .map(|j| format!("{}/observer", agent_namespace(j)))
            .chain((1..na).map(|i| format!("{}/controller", agent_namespace(i))))
            .collect();
        let reporters = names.iter().cloned().zip(0..).collect();
        let mut waiting: BTreeSet<String> = (0..na)
            .map(|j| format!("{}/agent", agent_namespace(j)))
            .chain(names.iter().cloned())
            .collect();
        waiting.extend(config.expected_nodes.iter().cloned());
        let mut network = Network::new(sc, lead);
        let mut closed = 0;
        if let Some(s) = config.resume {
            // The links start their random streams afresh and packets in
            // flight are lost (docs/model.md, "Restarts").
            closed = s + 1;
            waiting.clear();
        } else if let Pace::Realtime { .. } = config.pace {
            // Started late (respawned without resume state): at the step
            // the wall clock is in.
            if let Some(c) = current_step(&config.pace, now_ns) {
                closed = c;
            }
        }
        network.start_at(closed);
        Relay {
            network,
            realtime: config.pace.realtime(),
            config,
            steps: sc.steps,
            followers: dims.followers,
            n: dims.n,
            qa: dims.qa,
            m: dims.m,
            tau_bar: sc.network.tau_bar,
            subscribers: sc.subscriber_lists(),
            reporters,
            names,
            waiting,
            collected: None,
            clock_step: None,
            books: BTreeMap::new(),
            seen: BTreeSet::new(),
            closed,
            progress_mark: (u64::MAX, u64::MAX),
            delivered_any: false,
            counters: Counters::default(),
            out: VecDeque::new(),
        }
    }

    /// Steps 0..closed() are closed.
    pub fn closed(&self) -> u64 {
        self.closed
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Every link with its counters, sensor links first.
    pub fn link_reports(&self) -> impl Iterator<Item = LinkReport<'_>> {
        self.network
            .handed()
            .map(|(link, handed)| LinkReport { link, handed })
    }

    /// What the relay waits for (for a log): realtime before step 0 is
    /// fixed, the nodes not READY yet; lockstep, what the first step not
    /// closed waits for.
    pub fn waiting_for(&self) -> Vec<String> {
        if let Pace::RealtimeOnReady { .. } = self.config.pace {
            return self
                .waiting
                .iter()
                .map(|n| format!("{n}: no READY"))
                .collect();
        }
        if self.realtime {
            return Vec::new();
        }
        let k = self.network.next_step();
        if self.closed >= k {
            // Every started step closed: the next waits for the collector's
            // rows (flow control, `may_start`), or for nothing.
            return match &self.config.collector {
                Some(c) if k < self.steps && self.held_by_collector(k) => {
                    vec![format!(
                        "{c}: no rows of step {} yet (step {k} starts within {COLLECTOR_WINDOW} \
                         steps of them)",
                        k - COLLECTOR_WINDOW
                    )]
                }
                _ => Vec::new(),
            };
        }
        let book = self.books.get(&self.closed);
        self.names
            .iter()
            .enumerate()
            .filter_map(|(r, n)| {
                let a = book.and_then(|b| b.announced[r]);
                let got = book.map_or(0, |b| b.arrived[r]);
                match a {
                    None => Some(format!("{n}: no step-done")),
                    Some(s) if got < s => Some(format!("{n}: {got} of {s} messages")),
                    _ => None,
                }
            })
            .collect()
    }

    fn book(&mut self, step: u64) -> Option<&mut Book> {
        let reporters = self.names.len();
        (step >= self.closed).then(|| {
            self.books
                .entry(step)
                .or_insert_with(|| Book::new(reporters))
        })
    }

    fn on_step_done(&mut self, node: &str, step: u64, sent: u32) {
        let reporter = self.reporters.get(node).copied();
        let collector = self.config.collector.as_deref() == Some(node);
        if reporter.is_none() && !collector {
            self.counters.refuse(Reject::UnknownAgent);
        } else if let Err(r) = validate::step(step, self.closed) {
            self.counters.refuse(r);
        } else if collector {
            self.collected = Some(self.collected.map_or(step, |c| c.max(step)));
        } else if let (Some(r), Some(b)) = (reporter, self.book(step)) {
            b.announced[r] = Some(sent);
        }
    }

    /// Stale: in lockstep, of a step already closed.
    fn stale(&self, step: u64) -> Result<(), Reject> {
        validate::refuse(!self.realtime && step < self.closed, Reject::Stale)
    }

    /// A refused message: counted, or after a respawn a replay of a step
    /// closed before it.
    fn refuse(&mut self, r: Reject) {
        if r == Reject::Stale && self.config.resume.is_some() {
            self.counters.replayed_ignored += 1;
        } else {
            self.counters.refuse(r);
        }
    }

    /// Lockstep: a graph that has not moved since the last tick gets the
    /// last deliveries again.
    fn on_tick(&mut self, out: &mut Vec<Output<P, C>>) {
        let mark = (self.closed, self.network.next_step());
        if self.progress_mark == mark && !self.realtime && self.delivered_any {
            out.push(Output::Republish);
            self.counters.republished += 1;
            // Whom the stalled step waits for: what a stall's cause is
            // found from afterwards (a lost sample, a starved node).
            log::warn!(
                "lockstep step {} has not moved for a diagnostics period: the last deliveries \
                 again (republish {}); it waits for {:?}",
                self.closed,
                self.counters.republished,
                self.waiting_for()
            );
        }
        self.progress_mark = mark;
    }

    /// Forgets duplicate guards far in the past (ordered by step: a split,
    /// not a scan of the whole set on every event).
    fn forget_old_guards(&mut self) {
        if self.closed > GUARD_HORIZON {
            let horizon = self.closed - GUARD_HORIZON;
            if self.seen.first().is_some_and(|&(s, _, _)| s < horizon) {
                self.seen = self.seen.split_off(&(horizon, 0, false));
            }
        }
    }

    /// Starts and closes steps as far as possible. The closing reports come
    /// last: the collector reads them, no node of the next step waits for them.
    fn advance(&mut self, now_ns: u64, out: &mut Vec<Output<P, C>>) {
        let mut closed = Vec::new();
        loop {
            let mut progressed = false;
            if self.may_start(now_ns) {
                self.start_step(now_ns, out);
                progressed = true;
            }
            if self.closed < self.network.next_step() && self.complete(self.closed) {
                let k = self.close(out);
                if !self.realtime {
                    closed.push(Output::StepClosed { step: k });
                }
                progressed = true;
            }
            if !progressed {
                break;
            }
        }
        out.extend(closed);
    }

    /// Realtime: once every node is up, step 0 is fixed (`margin_ns`
    /// from now) and announced.
    fn fix_start(&mut self, now_ns: u64, out: &mut Vec<Output<P, C>>) {
        if let Pace::RealtimeOnReady {
            period_ns,
            margin_ns,
        } = self.config.pace
        {
            if self.waiting.is_empty() {
                let start_ns = now_ns + margin_ns;
                self.config.pace = Pace::Realtime {
                    start_ns,
                    period_ns,
                };
                out.push(Output::StartTime(start_ns));
            }
        }
    }

    /// Whether the next step may start now.
    fn may_start(&self, now_ns: u64) -> bool {
        let k = self.network.next_step();
        if k >= self.steps || self.config.passthrough {
            return false;
        }
        match self.config.pace {
            Pace::SimTime { realtime } => {
                self.clock_step.is_some_and(|c| c >= k) && (realtime || self.closed == k)
            }
            Pace::Realtime { .. } => {
                current_step(&self.config.pace, now_ns).is_some_and(|c| c >= k)
            }
            Pace::RealtimeOnReady { .. } => false,
            Pace::Lockstep => {
                self.waiting.is_empty() && self.closed == k && !self.held_by_collector(k)
            }
        }
    }

    /// Lockstep flow control: step `k` waits for the collector's rows of
    /// step `k - COLLECTOR_WINDOW` (none without a collector).
    fn held_by_collector(&self, k: u64) -> bool {
        self.config.collector.is_some()
            && k >= COLLECTOR_WINDOW
            && self.collected.is_none_or(|c| c + COLLECTOR_WINDOW < k)
    }

    /// Step k starts: /clock (unless it follows someone else's), then what
    /// is due at k.
    fn start_step(&mut self, now_ns: u64, out: &mut Vec<Output<P, C>>) {
        let k = self.network.next_step();
        if current_step(&self.config.pace, now_ns).is_some_and(|c| c > k) {
            self.counters.deadline_misses += 1;
        }
        if !matches!(self.config.pace, Pace::SimTime { .. }) {
            out.push(Output::Clock(k));
        }
        let mut deliveries: Vec<Delivery<P, C>> = (1..=self.followers)
            .map(|receiver| Delivery {
                receiver,
                packets: Vec::new(),
                sequences: Vec::new(),
            })
            .collect();
        let due = self.network.hand_over(k);
        for a in due.sensor {
            deliveries[a.to - 1].packets.push(a.item);
        }
        for a in due.actuator {
            deliveries[a.to - 1].sequences.push(a.item);
        }
        self.delivered_any = true;
        out.push(Output::Deliver {
            step: k,
            deliveries,
        });
    }

    /// Whether step k may be closed: realtime always; lockstep once every
    /// observer and controller has reported it and all it announced is in.
    fn complete(&self, k: u64) -> bool {
        self.realtime || self.books.get(&k).is_some_and(Book::complete)
    }

    /// Closes the first step not closed (link stats every 100 steps and at
    /// the end); returns it.
    fn close(&mut self, out: &mut Vec<Output<P, C>>) -> u64 {
        let k = self.close_step();
        if self.closed.is_multiple_of(100) || self.closed == self.steps {
            out.push(Output::LinkStats { step: k });
        }
        k
    }

    #[inline]
    fn close_step(&mut self) -> u64 {
        let k = self.closed;
        self.books.remove(&k);
        self.counters.last_step = Some(k);
        self.closed += 1;
        k
    }

    /// The network of links and wheels.
    pub fn network(&self) -> &Network<P, C> {
        &self.network
    }

    /// In memory ([`Relay::in_memory`]): step k, the first not started,
    /// starts (step k - 1 is closed): what is due at k, to hand to the
    /// machines. The caller must drain both channels.
    #[inline]
    pub fn start_direct(&mut self) -> Handover<'_, P, C> {
        let k = self.network.next_step();
        debug_assert!(k == self.closed && self.waiting.is_empty());
        self.delivered_any = true;
        self.network.hand_over(k)
    }

    /// In memory: the packet `p` of agent `j`, stamped with the step
    /// being run, enters its links (made by an observer machine in this
    /// process: no checks and no duplicate guard, the checks are the
    /// transport boundary's); `seen` is told each link's fate.
    #[inline]
    pub fn packet_direct(&mut self, j: usize, stamp: u64, p: &P, seen: impl FnMut(&Link, Fate)) {
        debug_assert_eq!(stamp, self.closed);
        self.network.send_packet(j, stamp, p, seen);
    }

    /// In memory: the control sequence `s` of follower `i`, of the step
    /// being run, enters its actuator link; returns its fate.
    #[inline]
    pub fn sequence_direct(&mut self, i: usize, stamp: u64, s: &C) -> Fate {
        debug_assert_eq!(stamp, self.closed);
        self.network.send_sequence(i, stamp, s)
    }

    /// In memory: every machine has run the step started last, which
    /// closes; returns it.
    #[inline]
    pub fn close_direct(&mut self) -> u64 {
        debug_assert_eq!(self.closed + 1, self.network.next_step());
        self.close_step()
    }
}

/// What needs to read the messages: the checks on arrival.
impl<P: PacketView + Clone, C: SequenceView + Clone> Relay<P, C> {
    fn check_packet(&self, j: usize, p: &P) -> Result<(), Reject> {
        if p.agent() as usize != j {
            return Err(Reject::UnknownAgent);
        }
        validate::vector(p.x_hat(), self.n)
            .and_then(|_| validate::vector(p.f_a_hat(), self.qa))
            .and_then(|_| validate::vector(p.u(), self.m))
            .and_then(|_| {
                let len = (self.tau_bar as usize + 1) * self.m;
                validate::control_sequence(
                    p.control_sequence(),
                    p.control_stamp(),
                    p.stamp_step(),
                    len,
                )
            })
            .and_then(|_| validate::step(p.stamp_step(), self.closed))
            .and_then(|_| self.stale(p.stamp_step()))
            .and(validate::refuse(
                self.seen.contains(&(p.stamp_step(), p.agent(), false)),
                Reject::Duplicate,
            ))
    }

    fn check_sequence(&self, i: usize, s: &C) -> Result<(), Reject> {
        if s.agent() as usize != i {
            return Err(Reject::UnknownAgent);
        }
        let len = (s.horizon() as usize + 1) * self.m;
        if s.m() as usize != self.m || s.horizon() != self.tau_bar || s.u().len() != len {
            return Err(Reject::WrongLength);
        }
        validate::refuse(s.u().iter().any(|x| !x.is_finite()), Reject::NotFinite)
            .and_then(|_| validate::step(s.generation_step(), self.closed))
            .and_then(|_| self.stale(s.generation_step()))
            .and(validate::refuse(
                self.seen.contains(&(s.generation_step(), s.agent(), true)),
                Reject::Duplicate,
            ))
    }

    fn on_packet(&mut self, j: usize, p: P, out: &mut Vec<Output<P, C>>) {
        if self.config.passthrough {
            for &receiver in &self.subscribers[j] {
                let packet = p.clone();
                out.push(Output::Forward { receiver, packet });
            }
            return;
        }
        self.counters.messages_in += 1;
        match self.check_packet(j, &p) {
            Ok(()) => {
                self.seen.insert((p.stamp_step(), p.agent(), false));
                if let Some(b) = self.book(p.stamp_step()) {
                    b.arrived[j] += 1;
                }
                self.network.send_packet(j, p.stamp_step(), &p, |_, _| {});
            }
            Err(r) => self.refuse(r),
        }
    }

    fn on_sequence(&mut self, i: usize, s: C) {
        self.counters.messages_in += 1;
        match self.check_sequence(i, &s) {
            Ok(()) => {
                let k = s.generation_step();
                self.seen.insert((k, s.agent(), true));
                let reporter = self.followers + i;
                if let Some(b) = self.book(k) {
                    b.arrived[reporter] += 1;
                }
                self.network.send_sequence(i, k, &s);
            }
            Err(r) => self.refuse(r),
        }
    }
}

impl<P: PacketView + Clone, C: SequenceView + Clone> Machine for Relay<P, C> {
    type Input = Input<P, C>;
    type Output = Output<P, C>;

    /// Takes one input at wall-clock time `now_ns`; what it causes is
    /// queued for [`Relay::poll_output`], in order.
    fn handle(&mut self, input: Input<P, C>, now_ns: u64) {
        let mut out = Vec::new();
        let tick = matches!(input, Input::Tick);
        match input {
            Input::Wake => {}
            Input::Ready { node } => {
                self.waiting.remove(&node);
            }
            Input::StepDone { node, step, sent } => self.on_step_done(&node, step, sent),
            Input::Packet { topic, packet } => self.on_packet(topic, packet, &mut out),
            Input::Sequence { topic, sequence } => self.on_sequence(topic, sequence),
            Input::Undecodable => self.counters.refused.undecodable += 1,
            Input::Clock { step } => {
                self.clock_step = Some(self.clock_step.map_or(step, |s| s.max(step)));
            }
            Input::SetLoss { channel, p } => self.network.set_loss(channel, p),
            Input::Tick => self.on_tick(&mut out),
        }
        self.fix_start(now_ns, &mut out);
        self.forget_old_guards();
        self.advance(now_ns, &mut out);
        self.out.extend(out);
        let waiting = if tick { self.waiting_for() } else { Vec::new() };
        if !waiting.is_empty() {
            if let Pace::RealtimeOnReady { .. } = self.config.pace {
                // Once per diagnostics period while the graph comes up: whom
                // step 0 waits for (the first few, and how many).
                let shown = &waiting[..waiting.len().min(8)];
                log::info!(
                    "step 0 is not fixed yet: {} node(s) not READY: {shown:?}{}",
                    waiting.len(),
                    if waiting.len() > shown.len() {
                        " ..."
                    } else {
                        ""
                    }
                );
            } else {
                log::debug!("step {} waits for {waiting:?}", self.closed);
            }
        }
    }

    /// What to publish next, in order.
    fn poll_output(&mut self) -> Option<Output<P, C>> {
        self.out.pop_front()
    }

    /// When the next step starts on the wall clock (realtime without
    /// use_sim_time), in ns since the epoch; None: on inputs only.
    fn next_wakeup(&self) -> Option<u64> {
        match self.config.pace {
            Pace::Realtime {
                start_ns,
                period_ns,
            } => Some(start_ns + self.network.next_step() * period_ns),
            _ => None,
        }
    }

    fn wakeup() -> Input<P, C> {
        Input::Wake
    }

    fn tick() -> Input<P, C> {
        Input::Tick
    }

    fn finished(&self) -> bool {
        self.closed >= self.steps
    }

    /// The last step closed.
    fn last_step(&self) -> Option<u64> {
        self.counters.last_step
    }

    fn for_each_counter(&self, f: &mut dyn FnMut(&'static str, u64)) {
        for (key, n) in self.counters.by_key() {
            if n > 0 {
                f(key, n);
            }
        }
    }

    fn refusals(&self) -> u64 {
        self.counters.refused.total()
    }

    /// As `steps_machine!`'s: what the copy was refused for as stale or a
    /// duplicate (`validate::REPEAT_REASONS`, the fields of [`Refused`]) is a
    /// repeat.
    fn handle_copy(&mut self, input: Input<P, C>, now_ns: u64) {
        let r = &self.counters.refused;
        let before = (r.stale, r.duplicate);
        self.handle(input, now_ns);
        let r = &mut self.counters.refused;
        self.counters.repeats += (r.stale - before.0) + (r.duplicate - before.1);
        (r.stale, r.duplicate) = before;
    }
}

/// The step the wall clock is in at `now_ns` (realtime on the wall clock;
/// None before step 0 and otherwise).
fn current_step(pace: &Pace, now_ns: u64) -> Option<u64> {
    match *pace {
        Pace::Realtime {
            start_ns,
            period_ns,
        } => (now_ns >= start_ns).then(|| (now_ns - start_ns) / period_ns),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::{ParamMap, ParamValue};

    type Pk = ftc_params::view::Packet;
    type Sq = ftc_params::view::Sequence;

    type In = Input<Pk, Sq>;
    type Out = Output<Pk, Sq>;

    /// The paper's graph (n = 2, m = qa = 1, tau_bar = 3; each follower
    /// listens to itself and its neighbours: follower 1 to the leader and
    /// followers 2, 3; follower 2 to 1, 3, 4; follower 3 to 1, 2; follower
    /// 4 to 2), every delay 1 step unless `extra` says otherwise.
    fn scenario(extra: &[(&str, ParamValue)]) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
        let mut over = ParamMap::new();
        over.insert("network.delay".into(), ParamValue::String("fixed".into()));
        over.insert("network.delay_fixed".into(), ParamValue::Integer(1));
        for (k, v) in extra {
            over.insert(k.to_string(), v.clone());
        }
        Scenario::load(&path, &over).unwrap()
    }

    fn pk(agent: u32, stamp: u64) -> Pk {
        Pk {
            agent,
            stamp_step: stamp,
            x_hat: vec![0.5, -0.5],
            f_a_hat: vec![0.0],
            u: vec![0.1],
            ..Pk::default()
        }
    }

    fn sq(agent: u32, k: u64) -> Sq {
        Sq {
            agent,
            generation_step: k,
            horizon: 3,
            m: 1,
            u: vec![0.25; 4],
        }
    }

    fn packet(p: Pk) -> In {
        Input::Packet {
            topic: p.agent as usize,
            packet: p,
        }
    }

    fn sequence(s: Sq) -> In {
        Input::Sequence {
            topic: s.agent as usize,
            sequence: s,
        }
    }

    fn done(node: &str, step: u64, sent: u32) -> In {
        Input::StepDone {
            node: node.to_string(),
            step,
            sent,
        }
    }

    fn observer(j: usize) -> String {
        format!("{}/observer", agent_namespace(j))
    }

    fn controller(i: usize) -> String {
        format!("{}/controller", agent_namespace(i))
    }

    /// A relay on a virtual clock (ns).
    struct Rig {
        relay: Relay<Pk, Sq>,
        agents: usize,
        now: u64,
    }

    impl Rig {
        fn new(sc: &Scenario, config: Config, now: u64) -> Rig {
            Rig {
                relay: Relay::new(sc, config, now),
                agents: sc.dims.agents(),
                now,
            }
        }

        /// Lockstep on `sc`, every node of the graph up: step 0 has started.
        fn running(sc: &Scenario, config: Config) -> Rig {
            let mut r = Rig::new(sc, config, 0);
            assert_eq!(r.up(), vec![Output::Clock(0), deliver_empty(0, 4)]);
            r
        }

        fn send(&mut self, input: In) -> Vec<Out> {
            self.relay.handle(input, self.now);
            std::iter::from_fn(|| self.relay.poll_output()).collect()
        }

        /// Every agent, observer and controller announces itself.
        fn up(&mut self) -> Vec<Out> {
            let mut out = Vec::new();
            for j in 0..self.agents {
                let ns = agent_namespace(j);
                let mut nodes = vec![format!("{ns}/agent"), observer(j)];
                if j > 0 {
                    nodes.push(controller(j));
                }
                for node in nodes {
                    assert!(out.is_empty(), "started before {node} was up");
                    out = self.send(Input::Ready { node });
                }
            }
            out
        }

        /// Every observer, then every controller, reports step k, having
        /// sent `sent(node)` messages.
        fn report_with(&mut self, k: u64, sent: impl Fn(&str) -> u32) -> Vec<Out> {
            let nodes: Vec<String> = (0..self.agents)
                .map(observer)
                .chain((1..self.agents).map(controller))
                .collect();
            let mut out = Vec::new();
            for n in nodes {
                out.extend(self.send(done(&n, k, sent(&n))));
            }
            out
        }

        /// Every observer and controller reports step k having sent nothing.
        fn report(&mut self, k: u64) -> Vec<Out> {
            self.report_with(k, |_| 0)
        }
    }

    fn realtime(start_ns: u64, period_ns: u64) -> Config {
        Config {
            pace: Pace::Realtime {
                start_ns,
                period_ns,
            },
            ..Config::lockstep()
        }
    }

    fn deliver_empty(step: u64, followers: usize) -> Out {
        Output::Deliver {
            step,
            deliveries: (1..=followers)
                .map(|receiver| Delivery {
                    receiver,
                    packets: Vec::new(),
                    sequences: Vec::new(),
                })
                .collect(),
        }
    }

    fn started(out: &[Out]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                Output::Deliver { step, .. } => Some(*step),
                _ => None,
            })
            .collect()
    }

    fn closed(out: &[Out]) -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                Output::StepClosed { step } => Some(*step),
                _ => None,
            })
            .collect()
    }

    fn deliveries(out: &[Out]) -> &[Delivery<Pk, Sq>] {
        out.iter()
            .find_map(|o| match o {
                Output::Deliver { deliveries, .. } => Some(deliveries.as_slice()),
                _ => None,
            })
            .expect("a delivery")
    }

    fn senders(d: &Delivery<Pk, Sq>) -> Vec<(u64, u32)> {
        d.packets.iter().map(|p| (p.stamp_step, p.agent)).collect()
    }

    #[test]
    fn lockstep_starts_once_every_node_is_up() {
        let sc = scenario(&[]);
        let mut r = Rig::new(&sc, Config::lockstep(), 0);
        assert!(r.send(Input::Wake).is_empty());
        // Rig::up checks that nothing starts before the last node is up.
        assert_eq!(r.up(), vec![Output::Clock(0), deliver_empty(0, 4)]);
    }

    #[test]
    fn a_step_closes_once_every_report_and_every_announced_message_is_in() {
        let sc = scenario(&[]);
        let mut r = Rig::running(&sc, Config::lockstep());
        // The leader's observer sent a packet, follower 2's controller a sequence.
        let sent = |node: &str| match node {
            "/leader/observer" | "/follower_2/controller" => 1,
            _ => 0,
        };
        let reporters: Vec<String> = (0..5).map(observer).chain((1..5).map(controller)).collect();
        for node in &reporters[1..] {
            assert!(r.send(done(node, 0, sent(node))).is_empty(), "{node}");
        }
        assert!(
            r.send(packet(pk(0, 0))).is_empty(),
            "no report of the leader's observer"
        );
        assert!(
            r.send(done(&reporters[0], 0, 1)).is_empty(),
            "the sequence is missing"
        );
        let out = r.send(sequence(sq(2, 0)));
        // Step 1 first (clock, deliveries), then the report that 0 is closed.
        assert_eq!(out.len(), 3, "{out:?}");
        assert_eq!(out[0], Output::Clock(1));
        assert_eq!(started(&out), vec![1]);
        assert_eq!(out[2], Output::StepClosed { step: 0 });
        let d = deliveries(&out);
        assert_eq!(
            senders(&d[0]),
            vec![(0, 0)],
            "follower 1 listens to the leader"
        );
        assert!(d[1..].iter().all(|d| d.packets.is_empty()), "{d:?}");
        assert_eq!(d[1].sequences, vec![sq(2, 0)]);
        assert!(d
            .iter()
            .enumerate()
            .all(|(i, d)| i == 1 || d.sequences.is_empty()));
        assert_eq!(r.relay.counters().last_step, Some(0));
        assert_eq!(r.relay.counters().messages_in, 2);
    }

    #[test]
    fn a_report_that_comes_before_its_step_counts_and_a_later_one_replaces_it() {
        let sc = scenario(&[]);
        let mut r = Rig::running(&sc, Config::lockstep());
        // Follower 1's observer reports step 1 (one packet) before step 0
        // is closed, and its packet comes once step 1 has started.
        assert!(r.send(done(&observer(1), 1, 1)).is_empty());
        let out = r.report(0);
        assert_eq!((started(&out), closed(&out)), (vec![1], vec![0]));
        assert!(r.send(packet(pk(1, 1))).is_empty());
        let mut out = Vec::new();
        for n in (0..5)
            .filter(|&j| j != 1)
            .map(observer)
            .chain((1..5).map(controller))
        {
            assert!(out.is_empty());
            out = r.send(done(&n, 1, 0));
        }
        assert_eq!((started(&out), closed(&out)), (vec![2], vec![1]));
        // A report replaces the one before: one packet, then none after all.
        let out = r.report_with(2, |n| (n == observer(3)) as u32);
        assert!(out.is_empty(), "follower 3's packet is missing");
        let out = r.send(done(&observer(3), 2, 0));
        assert_eq!((started(&out), closed(&out)), (vec![3], vec![2]));
    }

    #[test]
    fn arrival_order_does_not_change_what_is_handed_over() {
        // Random delays, reordering and duplicates: copies of several
        // stamps are due at the same step.
        let sc = scenario(&[
            ("network.delay", ParamValue::String("uniform".into())),
            ("network.reorder", ParamValue::Double(0.3)),
            ("network.duplicate", ParamValue::Double(0.3)),
        ]);
        let mut a = Rig::running(&sc, Config::lockstep());
        let mut b = Rig::running(&sc, Config::lockstep());
        for k in 0..60 {
            let mut inputs: Vec<In> = (0..5).map(|j| packet(pk(j, k))).collect();
            inputs.extend((1..5).map(|i| sequence(sq(i, k))));
            inputs.extend((0..5).map(|j| done(&observer(j), k, 1)));
            inputs.extend((1..5).map(|i| done(&controller(i), k, 1)));
            let out_a: Vec<Out> = inputs.iter().flat_map(|x| a.send(x.clone())).collect();
            let out_b: Vec<Out> = inputs.into_iter().rev().flat_map(|x| b.send(x)).collect();
            assert_eq!(out_a, out_b, "step {k}");
            assert_eq!(started(&out_a), vec![k + 1]);
            for d in deliveries(&out_a) {
                let s = senders(d);
                assert!(s.is_sorted(), "step {}: {s:?}", k + 1);
                let stamps: Vec<u64> = d.sequences.iter().map(|q| q.generation_step).collect();
                assert!(stamps.is_sorted(), "step {}: {stamps:?}", k + 1);
            }
        }
        let handed: u64 = a.relay.link_reports().map(|l| l.handed.delivered).sum();
        assert!(handed > 400, "{handed} copies handed over");
    }

    /// A packet's control sequence (`control.packet_inputs: sequence`) is
    /// checked as the controller checks it: a malformed one never reaches
    /// a delivery (which the controller would refuse whole).
    #[test]
    fn packets_with_malformed_sequences_are_refused() {
        let sc = scenario(&[]);
        let mut r = Rig::running(&sc, Config::lockstep());
        let with = |len: usize, stamp: i64, x: f64| {
            let mut p = pk(1, 0);
            p.control_stamp = stamp;
            p.control_sequence = vec![x; len];
            packet(p)
        };
        for bad in [
            with(3, 0, 0.5),
            with(4, 0, f64::NAN),
            with(4, 1, 0.5),
            with(4, -1, 0.5),
        ] {
            assert!(r.send(bad).is_empty());
        }
        assert!(r.send(with(4, 0, 0.5)).is_empty());
        let c = r.relay.counters();
        assert_eq!(
            (
                c.refused.wrong_length,
                c.refused.not_finite,
                c.refused.bad_field
            ),
            (1, 1, 2)
        );
        let out = r.report_with(0, |n| (n == observer(1)) as u32);
        let d = deliveries(&out);
        let seqs: Vec<Vec<f64>> = d
            .iter()
            .flat_map(|x| x.packets.iter().map(|p| p.control_sequence.clone()))
            .collect();
        assert!(
            !seqs.is_empty() && seqs.iter().all(|s| s == &vec![0.5; 4]),
            "{seqs:?}"
        );
    }

    #[test]
    fn refused_messages_are_counted_by_reason_and_never_handed_over() {
        let sc = scenario(&[]);
        let mut r = Rig::running(&sc, Config::lockstep());
        let mut bad = Vec::new();
        // On follower 1's topic, from someone else.
        bad.push(Input::Packet {
            topic: 1,
            packet: pk(2, 0),
        });
        let mut p = pk(1, 0);
        p.x_hat.push(0.0);
        bad.push(packet(p));
        let mut p = pk(1, 0);
        p.u[0] = f64::NAN;
        bad.push(packet(p));
        bad.push(packet(pk(1, validate::FUTURE_WINDOW)));
        let mut s = sq(1, 0);
        s.horizon = 2;
        bad.push(sequence(s));
        let mut s = sq(1, 0);
        s.u.pop();
        bad.push(sequence(s));
        let mut s = sq(1, 0);
        s.u[3] = f64::INFINITY;
        bad.push(sequence(s));
        bad.push(Input::Sequence {
            topic: 2,
            sequence: sq(1, 0),
        });
        bad.push(sequence(sq(1, 100)));
        bad.push(done("/intruder", 0, 0));
        bad.push(done(&observer(1), 64, 0));
        bad.push(Input::Undecodable);
        for x in bad {
            assert!(r.send(x).is_empty());
        }
        // Accepted once, refused as a duplicate.
        assert!(r.send(packet(pk(1, 0))).is_empty());
        assert!(r.send(packet(pk(1, 0))).is_empty());
        assert!(r.send(sequence(sq(3, 0))).is_empty());
        assert!(r.send(sequence(sq(3, 0))).is_empty());
        let out = r.report_with(0, |n| (n == observer(1) || n == controller(3)) as u32);
        assert_eq!((started(&out), closed(&out)), (vec![1], vec![0]));
        let d = deliveries(&out);
        // Follower 1's one packet, to itself and its listeners 2 and 3; one
        // sequence to agent 3.
        let got: Vec<Vec<(u64, u32)>> = d.iter().map(senders).collect();
        assert_eq!(got, vec![vec![(0, 1)], vec![(0, 1)], vec![(0, 1)], vec![]]);
        assert_eq!(d[2].sequences, vec![sq(3, 0)]);
        // Step 0 is closed: its messages are stale now.
        assert!(r.send(packet(pk(1, 0))).is_empty());
        assert!(r.send(sequence(sq(4, 0))).is_empty());
        let c = r.relay.counters();
        let want = Refused {
            wrong_length: 3,
            not_finite: 2,
            unknown_agent: 3,
            from_future: 3,
            stale: 2,
            duplicate: 2,
            wrong_receiver: 0,
            bad_field: 0,
            wrong_sender: 0,
            undecodable: 1,
        };
        assert_eq!(c.refused, want);
        assert_eq!(c.messages_in, 15);
        assert_eq!(c.replayed_ignored, 0);
        let keys: BTreeMap<&str, u64> = c.by_key().filter(|(_, n)| *n > 0).collect();
        let want: BTreeMap<&str, u64> = [
            ("messages_in", 15),
            ("rejected", 16),
            ("rejected:wrong_length", 3),
            ("rejected:not_finite", 2),
            ("rejected:unknown_agent", 3),
            ("rejected:from_future", 3),
            ("rejected:stale", 2),
            ("rejected:duplicate", 2),
            ("rejected:undecodable", 1),
        ]
        .into();
        assert_eq!(keys, want);
    }

    #[test]
    fn flow_control_holds_the_graph_for_a_stopped_collector() {
        let sc = scenario(&[("steps", ParamValue::Integer(1000))]);
        let config = Config {
            collector: Some("/ftc_launch".into()),
            ..Config::lockstep()
        };
        let mut r = Rig::running(&sc, config);
        // The collector has reported nothing: steps 0..32 run, 32 waits.
        for k in 0..COLLECTOR_WINDOW - 1 {
            assert_eq!(started(&r.report(k)), vec![k + 1]);
        }
        let out = r.report(COLLECTOR_WINDOW - 1);
        assert_eq!((started(&out), closed(&out)), (vec![], vec![31]));
        assert!(r.send(Input::Wake).is_empty());
        // What the held step waits for names the collector (the stall's log).
        assert_eq!(
            r.relay.waiting_for(),
            vec!["/ftc_launch: no rows of step 0 yet (step 32 starts within 32 steps of them)"]
        );
        // Another node's report does not count as the collector's.
        assert!(r.send(done("/someone", 0, 0)).is_empty());
        // The collector has row 0: step 32 may start, not 33.
        assert_eq!(started(&r.send(done("/ftc_launch", 0, 0))), vec![32]);
        assert!(started(&r.report(32)).is_empty());
        // Rows up to 10: steps up to 42 (an older report changes nothing).
        assert_eq!(started(&r.send(done("/ftc_launch", 10, 0))), vec![33]);
        assert!(r.send(done("/ftc_launch", 3, 0)).is_empty());
        for k in 33..42 {
            assert_eq!(started(&r.report(k)), vec![k + 1]);
        }
        assert!(started(&r.report(42)).is_empty());
        assert_eq!(
            r.relay.waiting_for(),
            vec!["/ftc_launch: no rows of step 11 yet (step 43 starts within 32 steps of them)"]
        );
        // Rows from the far future are refused.
        assert!(r.send(done("/ftc_launch", 43 + 64, 0)).is_empty());
        assert_eq!(r.relay.counters().refused.from_future, 1);
        assert_eq!(r.relay.counters().refused.unknown_agent, 1);
        assert_eq!(r.relay.closed(), 43);
    }

    /// The copies of a packet and a sequence taken (their senders'
    /// republish after a stall: [`Machine::handle_copy`]) are repeats,
    /// whether the step is still open (duplicate) or closed (stale); a copy
    /// refused for another reason keeps it.
    #[test]
    fn copies_of_what_was_taken_are_repeats_not_rejections() {
        let sc = scenario(&[]);
        let mut r = Rig::running(&sc, Config::lockstep());
        assert!(r.send(packet(pk(1, 0))).is_empty());
        assert!(r.send(sequence(sq(3, 0))).is_empty());
        r.relay.handle_copy(packet(pk(1, 0)), 0);
        r.relay.handle_copy(sequence(sq(3, 0)), 0);
        let out = r.report_with(0, |n| (n == observer(1) || n == controller(3)) as u32);
        assert_eq!(closed(&out), vec![0]);
        r.relay.handle_copy(packet(pk(1, 0)), 0);
        r.relay.handle_copy(sequence(sq(3, 0)), 0);
        assert_eq!(r.relay.counters().repeats, 4);
        assert_eq!(r.relay.refusals(), 0);
        // Not copies: the same, sent again by hand; and a copy that is
        // malformed.
        assert!(r.send(packet(pk(1, 0))).is_empty());
        let mut p = pk(1, 1);
        p.u[0] = f64::NAN;
        r.relay.handle_copy(packet(p), 0);
        let c = r.relay.counters();
        assert_eq!((c.refused.stale, c.refused.not_finite), (1, 1));
        assert_eq!((c.repeats, r.relay.refusals()), (4, 2));
        let mut keys = Vec::new();
        r.relay.for_each_counter(&mut |k, v| keys.push((k, v)));
        assert!(keys.contains(&("repeats", 4)), "{keys:?}");
    }

    #[test]
    fn a_stalled_step_is_handed_over_again_every_tick() {
        let sc = scenario(&[]);
        let mut r = Rig::new(&sc, Config::lockstep(), 0);
        // Nothing handed over yet: nothing to repeat.
        assert!(r.send(Input::Tick).is_empty());
        assert!(r.send(Input::Tick).is_empty());
        assert_eq!(started(&r.up()), vec![0]);
        // The first tick after progress only takes note.
        assert!(r.send(Input::Tick).is_empty());
        assert_eq!(r.send(Input::Tick), vec![Output::Republish]);
        assert_eq!(r.send(Input::Tick), vec![Output::Republish]);
        assert_eq!(r.relay.counters().republished, 2);
        assert_eq!(started(&r.report(0)), vec![1]);
        assert!(r.send(Input::Tick).is_empty());
        assert_eq!(r.send(Input::Tick), vec![Output::Republish]);
        assert_eq!(r.relay.counters().republished, 3);
        assert_eq!(
            r.relay.waiting_for().len(),
            9,
            "{:?}",
            r.relay.waiting_for()
        );
    }

    #[test]
    fn a_respawned_relay_continues_after_its_last_step() {
        let sc = scenario(&[]);
        let config = Config {
            resume: Some(9),
            ..Config::lockstep()
        };
        let mut r = Rig::new(&sc, config, 0);
        // The graph is up already: no READY awaited.
        assert_eq!(
            r.send(Input::Wake),
            vec![Output::Clock(10), deliver_empty(10, 4)]
        );
        assert_eq!(r.relay.counters().last_step, None);
        // Replays of steps closed before the restart are ignored, not refused.
        assert!(r.send(packet(pk(1, 9))).is_empty());
        assert!(r.send(sequence(sq(1, 3))).is_empty());
        let c = r.relay.counters();
        assert_eq!((c.replayed_ignored, c.refused.total()), (2, 0));
        assert!(r.send(packet(pk(1, 10))).is_empty());
        let out = r.report_with(10, |n| (n == observer(1)) as u32);
        assert_eq!((started(&out), closed(&out)), (vec![11], vec![10]));
        assert_eq!(senders(&deliveries(&out)[1]), vec![(10, 1)]);
        assert_eq!(r.relay.counters().last_step, Some(10));
    }

    #[test]
    fn realtime_steps_start_on_the_period_and_late_copies_go_out_next() {
        let sc = scenario(&[]);
        let (start, period) = (1_000_000_000, 10_000_000);
        let config = realtime(start, period);
        let mut r = Rig::new(&sc, config, start - 1);
        assert!(r.send(Input::Wake).is_empty(), "before step 0");
        assert_eq!(r.relay.next_wakeup(), Some(start));
        // No READY awaited, no report: closed as soon as started.
        r.now = start;
        assert_eq!(
            r.send(Input::Wake),
            vec![Output::Clock(0), deliver_empty(0, 4)]
        );
        assert_eq!(r.relay.closed(), 1);
        assert_eq!(r.relay.next_wakeup(), Some(start + period));
        // Woken 3.5 periods in: steps 1, 2 and 3, the first two late.
        r.now = start + 7 * period / 2;
        assert_eq!(started(&r.send(Input::Wake)), vec![1, 2, 3]);
        assert_eq!(r.relay.counters().deadline_misses, 2);
        // The leader's packet of step 0 (due at 1) goes out at 4, counted late;
        // a packet of a past step is not refused as stale in realtime.
        assert!(r.send(packet(pk(0, 0))).is_empty());
        r.now = start + 4 * period;
        let out = r.send(Input::Wake);
        assert_eq!(started(&out), vec![4]);
        assert_eq!(senders(&deliveries(&out)[0]), vec![(0, 0)]);
        let leader_link = r.relay.link_reports().find(|l| l.link.from == 0).unwrap();
        assert_eq!(
            leader_link.handed,
            Handed {
                delivered: 1,
                late: 1
            }
        );
        assert!(closed(&out).is_empty(), "no step reports in realtime");
        // Never republished: a quiet period is no stall.
        r.send(Input::Tick);
        assert!(r.send(Input::Tick).is_empty());
        assert_eq!(r.relay.counters().refused.total(), 0);
    }

    #[test]
    fn a_realtime_relay_started_late_starts_at_the_current_step() {
        let sc = scenario(&[]);
        let (start, period) = (1_000_000_000, 10_000_000);
        let config = realtime(start, period);
        let mut r = Rig::new(&sc, config, start + 11 * period / 2);
        assert_eq!(started(&r.send(Input::Wake)), vec![5]);
        assert_eq!(r.relay.counters().deadline_misses, 0);
    }

    #[test]
    fn realtime_step_0_is_fixed_once_every_node_is_up() {
        let sc = scenario(&[]);
        let (period, margin) = (10_000_000, 500_000_000);
        let config = Config {
            pace: Pace::RealtimeOnReady {
                period_ns: period,
                margin_ns: margin,
            },
            expected_nodes: vec!["/recorder".into()],
            ..Config::lockstep()
        };
        let mut r = Rig::new(&sc, config, 1_000);
        assert!(r.send(Input::Wake).is_empty());
        assert_eq!(
            r.relay.next_wakeup(),
            None,
            "no step before the graph is up"
        );
        // However long the graph takes to come up.
        r.now = 60_000_000_000;
        assert!(r.up().is_empty(), "the recorder is not up yet");
        assert_eq!(r.relay.waiting_for(), vec!["/recorder: no READY"]);
        assert!(r.send(Input::Tick).is_empty());
        r.now += 7;
        let t0 = r.now + margin;
        let out = r.send(Input::Ready {
            node: "/recorder".into(),
        });
        assert_eq!(out, vec![Output::StartTime(t0)]);
        assert!(r.relay.waiting_for().is_empty());
        assert_eq!(r.relay.next_wakeup(), Some(t0));
        // Fixed once: a late READY changes nothing.
        assert!(r
            .send(Input::Ready {
                node: "/recorder".into()
            })
            .is_empty());
        r.now = t0;
        assert_eq!(
            r.send(Input::Wake),
            vec![Output::Clock(0), deliver_empty(0, 4)]
        );
        assert_eq!(r.relay.counters().deadline_misses, 0);
    }

    #[test]
    fn with_sim_time_steps_follow_the_outside_clock() {
        let sc = scenario(&[]);
        let config = Config {
            pace: Pace::SimTime { realtime: false },
            ..Config::lockstep()
        };
        let mut r = Rig::new(&sc, config, 0);
        assert!(r.send(Input::Wake).is_empty());
        // No /clock of its own.
        assert_eq!(r.send(Input::Clock { step: 0 }), vec![deliver_empty(0, 4)]);
        // Lockstep: the clock is ahead, step 1 still waits for 0 to close.
        assert!(r.send(Input::Clock { step: 5 }).is_empty());
        let out = r.report(0);
        assert_eq!((started(&out), closed(&out)), (vec![1], vec![0]));
        assert!(
            r.send(Input::Clock { step: 3 }).is_empty(),
            "an older clock"
        );
        assert_eq!(r.relay.next_wakeup(), None);
    }

    #[test]
    fn passthrough_forwards_every_packet_at_once() {
        let sc = scenario(&[]);
        let config = Config {
            passthrough: true,
            ..Config::lockstep()
        };
        let mut r = Rig::new(&sc, config, 0);
        assert!(r.up().is_empty(), "no step in passthrough");
        let out = r.send(packet(pk(1, 7)));
        let forwarded = |receiver| Output::Forward {
            receiver,
            packet: pk(1, 7),
        };
        assert_eq!(out, vec![forwarded(1), forwarded(2), forwarded(3)]);
        assert_eq!(r.relay.counters().messages_in, 0);
    }

    #[test]
    fn the_run_ends_with_its_last_step_and_link_stats_every_100_steps() {
        let sc = scenario(&[("steps", ParamValue::Integer(250))]);
        let mut r = Rig::running(&sc, Config::lockstep());
        let mut stats = Vec::new();
        for k in 0..250 {
            assert!(!r.relay.finished());
            let out = r.report(k);
            stats.extend(out.iter().filter_map(|o| match o {
                Output::LinkStats { step } => Some(*step),
                _ => None,
            }));
            let next = if k < 249 { vec![k + 1] } else { vec![] };
            assert_eq!((started(&out), closed(&out)), (next, vec![k]));
        }
        assert!(r.relay.finished());
        assert_eq!(stats, vec![99, 199, 249]);
        assert_eq!(r.relay.counters().last_step, Some(249));
    }

    #[test]
    fn loss_set_at_run_time_applies_to_its_channel() {
        let sc = scenario(&[]);
        let mut r = Rig::running(&sc, Config::lockstep());
        let set = Input::SetLoss {
            channel: loss_channel("network.sensor.loss"),
            p: 1.0,
        };
        assert!(r.send(set).is_empty());
        let loss = |r: &Rig, ch| {
            r.relay
                .link_reports()
                .filter(|l| l.link.channel == ch)
                .map(|l| l.link.params().loss.clone())
                .collect::<Vec<_>>()
        };
        assert!(loss(&r, Channel::Sensor)
            .iter()
            .all(|l| *l == ftc_params::LossModel::Bernoulli(1.0)));
        assert!(loss(&r, Channel::Actuator)
            .iter()
            .all(|l| *l == ftc_params::LossModel::Bernoulli(0.0)));
        // Every sensor packet is lost now, every sequence goes through.
        for j in 0..5 {
            r.send(packet(pk(j, 0)));
        }
        r.send(sequence(sq(1, 0)));
        let out = r.report_with(0, |n| {
            (n.ends_with("observer") || n == controller(1)) as u32
        });
        assert_eq!((started(&out), closed(&out)), (vec![1], vec![0]));
        let d = deliveries(&out);
        assert!(d.iter().all(|d| d.packets.is_empty()));
        assert_eq!(d[0].sequences, vec![sq(1, 0)]);
        assert_eq!(loss_channel("network.loss"), None);
        assert_eq!(
            loss_channel("network.actuator.loss"),
            Some(Channel::Actuator)
        );
    }
}
