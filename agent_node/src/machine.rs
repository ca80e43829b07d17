//! The agent's protocol as a state machine with no I/O (quinn-proto's
//! shape): [`AgentMachine::handle`] takes one input and the wall-clock time
//! (ns since the Unix epoch), [`AgentMachine::poll_output`] gives what to
//! send, [`AgentMachine::next_wakeup`] when to call it again without an
//! input. Every rule that is not transport lives here: when a step is due,
//! what is refused and why, late deliveries, deadline misses, resume after
//! a restart, republish on a stall, fault commands. The ROS node
//! (`node.rs`, feature `node`) only moves messages in and out.
//!
//! Lockstep: a follower runs step k when the relay's delivery of step k has
//! arrived; the leader when /clock reaches k. Realtime: the leader runs at
//! the start of step k (start + k periods), a follower when the delivery
//! of k has arrived, at the latest [`AGENT_PHASE`] of a period in; with
//! use_sim_time every agent runs when /clock reaches k.

use std::collections::BTreeMap;
use std::sync::Arc;

use ftc_params::machine::{Machine, Steps};
use ftc_params::model::load;
use ftc_params::validate::{self, Reject};
use ftc_params::{Dims, Fault, FaultKind, FaultShape, Model, Scenario, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use serde::{Deserialize, Serialize};

use crate::{DelayCompensator, FaultSet, Offer, Plant};

/// Realtime: a follower runs step k as soon as the relay's delivery of
/// step k has arrived, and at the latest this far (in periods) after the
/// step starts (a delivery later than that is applied at the next step).
/// The leader, which gets no delivery, runs at the start of the step.
pub const AGENT_PHASE: f64 = 0.5;

/// What makes a step due.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clocking {
    /// Followers on the relay's deliveries, the leader on /clock.
    Lockstep,
    /// The wall clock: step k starts at `start_ns + k * period_ns`.
    Schedule { start_ns: u64, period_ns: u64 },
    /// Realtime on someone else's /clock (`use_sim_time`).
    SimTime,
}

impl Clocking {
    pub fn realtime(&self) -> bool {
        *self != Clocking::Lockstep
    }

    /// Whether the agent `agent` reads /clock.
    pub fn wants_clock(&self, agent: usize) -> bool {
        match self {
            Clocking::Lockstep => agent == 0,
            Clocking::Schedule { .. } => false,
            Clocking::SimTime => true,
        }
    }
}

/// When step k starts, plus `phase` of a period (ns since the epoch).
pub fn step_start_ns(start_ns: u64, period_ns: u64, k: u64, phase: f64) -> u64 {
    start_ns + k * period_ns + (phase * period_ns as f64) as u64
}

/// The step the wall clock is in (None before step 0).
pub fn current_step(start_ns: u64, period_ns: u64, now_ns: u64) -> Option<u64> {
    (now_ns >= start_ns).then(|| (now_ns - start_ns) / period_ns)
}

/// A control sequence as the agent reads it (the node's message type, or
/// [`Sequence`] in `ftc sim` and the tests): no copy between the transport
/// and the machine.
pub use ftc_params::view::{Sequence, SequenceView};

/// The sequences the relay hands over to agent `receiver` at `step`.
#[derive(Debug, Clone, Default)]
pub struct Delivery<S> {
    pub step: u64,
    pub receiver: u32,
    pub sequences: Vec<S>,
    /// The run token the sender wrote (`ControlDelivery.run_token`; 0: none).
    pub token: u64,
}

/// A run-time fault command (ftc_msgs/FaultCommand without its header).
#[derive(Debug, Clone, Default)]
pub struct FaultCommand {
    pub agent: u32,
    pub kind: String,
    pub component: u32,
    pub shape: String,
    /// < 0: the next step.
    pub onset: i64,
    /// < 0: never.
    pub end: i64,
    pub amplitude: f64,
    pub frequency: f64,
    pub phase: f64,
    pub offset: f64,
    pub period: u32,
    pub duty: f64,
    pub tau: f64,
}

/// What the agent is given.
#[derive(Debug, Clone)]
pub enum AgentIn<S> {
    Delivery(Delivery<S>),
    /// /clock reached this step.
    Clock(u64),
    Fault(FaultCommand),
    /// The time [`AgentMachine::next_wakeup`] named has come (or the start).
    Wakeup,
    /// The diagnostics period: republish the last step if nothing moved.
    Tick,
}

/// y(k) and u(k), the ground truth of step k (ftc_msgs/AgentOutput and
/// AgentState without their headers).
pub use ftc_params::view::{OutputRow, StateRow};

/// What the agent sends.
#[derive(Debug, Clone, PartialEq)]
pub enum AgentOut {
    Output(OutputRow),
    State(StateRow),
    Log(log::Level, String),
}

ftc_params::counters! {
    /// The agent's counters, on /diagnostics under these names.
    pub struct AgentCounters {
        messages_in,
        arrivals_accepted,
        arrivals_stale,
        arrivals_duplicate,
        arrivals_refused,
        late_deliveries,
        deadline_misses,
        faults_injected,
        republished,
    }
}

/// What a respawned agent continues from: x, u and f_a of its last
/// completed step (`-p resume.*`, given by the launcher).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resume {
    pub step: u64,
    pub x: Vec<f64>,
    pub f_a: Vec<f64>,
    pub u: Vec<f64>,
}

/// What is wrong with a control sequence delivered to agent `i` for step
/// `step`, if anything: another agent's, the wrong length for the horizon
/// and input size, a number that is not finite, a generation far ahead.
pub fn sequence_fault<S: SequenceView>(
    s: &S,
    i: usize,
    tau_bar: usize,
    m: usize,
    step: u64,
) -> Option<Reject> {
    if s.agent() as usize != i {
        Some(Reject::UnknownAgent)
    } else if s.u().len() != (tau_bar + 1) * m
        || s.horizon() as usize != tau_bar
        || s.m() as usize != m
    {
        Some(Reject::WrongLength)
    } else if s.u().iter().any(|x| !x.is_finite()) {
        Some(Reject::NotFinite)
    } else {
        validate::step(s.generation_step(), step.saturating_add(1)).err()
    }
}

/// A run-time fault command as a fault, checked against the scenario.
pub fn fault_of_command(
    c: &FaultCommand,
    agent: usize,
    next_step: u64,
    dims: &Dims,
) -> Result<Fault, String> {
    if c.agent as usize != agent {
        return Err(format!("agent {} is not this agent ({agent})", c.agent));
    }
    let kind = match c.kind.as_str() {
        "actuator" => FaultKind::Actuator,
        "sensor" => FaultKind::Sensor,
        k => return Err(format!("kind '{k}' is not actuator or sensor")),
    };
    let width = if kind == FaultKind::Actuator {
        dims.qa
    } else {
        dims.qs
    };
    if c.component as usize >= width {
        return Err(format!(
            "component {} is out of range 0..{}",
            c.component, width
        ));
    }
    let shape = FaultShape::parse(&c.shape).ok_or_else(|| {
        format!(
            "shape '{}' is not one of {}",
            c.shape,
            FaultShape::NAMES.join(", ")
        )
    })?;
    for (name, v) in [
        ("amplitude", c.amplitude),
        ("frequency", c.frequency),
        ("phase", c.phase),
        ("offset", c.offset),
        ("duty", c.duty),
        ("tau", c.tau),
    ] {
        if !v.is_finite() {
            return Err(format!("{name} is not finite"));
        }
    }
    let onset = if c.onset < 0 {
        next_step
    } else {
        c.onset as u64
    };
    let end = if c.end < 0 { None } else { Some(c.end as u64) };
    if end.is_some_and(|e| e <= onset) {
        return Err(format!("end {} is not after onset {onset}", c.end));
    }
    if shape == FaultShape::Square && (c.period == 0 || !(0.0..=1.0).contains(&c.duty)) {
        return Err("a square fault needs period >= 1 and duty in [0, 1]".into());
    }
    if shape == FaultShape::Exponential && c.tau <= 0.0 {
        return Err("an exponential fault needs tau > 0".into());
    }
    Ok(Fault {
        name: format!("injected@{onset}"),
        agent,
        kind,
        component: c.component as usize,
        shape,
        onset,
        end,
        amplitude: c.amplitude,
        frequency: c.frequency,
        phase: c.phase,
        offset: c.offset,
        period: c.period.max(1) as u64,
        duty: c.duty,
        tau: if c.tau > 0.0 { c.tau } else { 10.0 },
        seed: 0,
    })
}

/// One agent's protocol around its core (plant, faults, compensator).
///
/// `repr(C)`, what a step touches first, from a cache line's start:
/// `ftc sim` steps thousands of machines in turn, and what it reads of
/// each should be as few cache lines as can be.
#[repr(C, align(64))]
pub struct AgentMachine<D: Dim, S>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    plant: Plant<D>,
    comp: DelayCompensator<D>,
    u: Vect<D>,
    /// Shared with every machine of the process (`ftc sim` runs thousands).
    model: Arc<Model<D>>,
    /// Outputs carry the held sequence (`control.packet_inputs`).
    send_sequence: bool,
    /// Agent 0 (`i == 0`, in the same cache line as the model).
    leader: bool,
    /// From the fourth cache line: the arrival counters are written for
    /// every delivery (the compensator's offers), the rest is the node's.
    counters: AgentCounters,
    i: usize,
    /// What was sent for the last step is sent again if the graph stalls
    /// (a sample lost while a peer restarted); receivers drop the copy.
    run: Steps<AgentOut, (OutputRow, StateRow)>,
    dims: Dims,
    clocking: Clocking,
    seq: Vec<Vect<D>>,
    /// Sequences by the step they are due at.
    pending: BTreeMap<u64, Vec<S>>,
    clock_step: Option<u64>,
    /// The run token a delivery must carry (`-p run_token`: only the
    /// launcher's relay has it); None: any sender.
    run_token: Option<u64>,
    /// Realtime: when a deadline miss was last logged, and how many have
    /// not been since. A warning at most every [`MISS_LOG_INTERVAL_NS`]
    /// (the counter has every miss): at overload every step misses, and a
    /// line per miss (250 000 in a 256-follower container) took the CPU
    /// the steps needed.
    miss_log: (Option<u64>, u64),
}

/// Realtime: deadline misses are logged at most once a second per agent.
pub const MISS_LOG_INTERVAL_NS: u64 = 1_000_000_000;

impl<D: Dim + Copy, S: SequenceView> AgentMachine<D, S>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    /// Agent `i` of the scenario, from step 0 or after `resume`.
    pub fn new(
        sc: &Scenario,
        model: impl Into<Arc<Model<D>>>,
        i: usize,
        clocking: Clocking,
        resume: Option<&Resume>,
    ) -> AgentMachine<D, S> {
        let model = model.into();
        let mut plant = Plant::new(&model, &sc.x0[i], FaultSet::for_agent(sc, i));
        let comp = DelayCompensator::new(&model, sc.control.delay_compensation);
        let mut u = model.zeros();
        // Respawned: continue after the last step the previous process completed.
        if let Some(r) = resume {
            load(&mut plant.x, &r.x);
            load(&mut plant.f_a, &r.f_a);
            load(&mut u, &r.u);
            plant.advance(&model, &u);
        }
        AgentMachine {
            seq: (0..=model.tau_bar).map(|_| model.zeros()).collect(),
            dims: sc.dims,
            i,
            clocking,
            plant,
            comp,
            u,
            pending: BTreeMap::new(),
            clock_step: None,
            run_token: None,
            miss_log: (None, 0),
            run: Steps::new(sc.steps, resume.map(|r| r.step)),
            counters: AgentCounters::default(),
            send_sequence: sc.control.packet_inputs == ftc_params::PacketInputs::Sequence,
            leader: i == 0,
            model,
        }
    }

    /// Accept deliveries only with this run token (`-p run_token:=T`, the
    /// relay's): any other is refused as `wrong_sender`. None: any.
    pub fn with_run_token(mut self, token: Option<u64>) -> Self {
        self.run_token = token;
        self
    }

    /// The step the agent runs next.
    pub fn next_step(&self) -> u64 {
        self.run.next
    }

    pub fn counters(&self) -> &AgentCounters {
        &self.counters
    }

    pub fn wants_clock(&self) -> bool {
        self.clocking.wants_clock(self.i)
    }

    fn reject(&mut self, r: Reject) {
        self.counters.rejected.count(r);
    }

    fn on_delivery(&mut self, d: Delivery<S>) {
        self.counters.messages_in += 1;
        let next = self.run.next;
        let realtime = self.clocking.realtime();
        // A delivery with one malformed sequence is refused as a whole:
        // the relay never sends one, so it is not the relay's and must not
        // stand in for the real one.
        let (i, tau_bar, m) = (self.i, self.model.tau_bar, self.dims.m);
        let bad_seq = d
            .sequences
            .iter()
            .find_map(|s| sequence_fault(s, i, tau_bar, m, d.step));
        let due = if d.receiver as usize != i {
            Err(Reject::WrongReceiver)
        } else if let Some(r) = bad_seq {
            Err(r)
        } else if d.step < next && !realtime && !self.run.resumed {
            Err(Reject::Stale)
        } else if let Err(r) = validate::step(d.step, next) {
            Err(r)
        } else if self.run_token.is_some_and(|t| t != d.token) {
            // Well-formed, but not from this run's relay (checked last, so
            // that a malformed message keeps its own reason).
            Err(Reject::WrongSender)
        } else if realtime && d.step < next {
            // Late in realtime: apply at the next step.
            self.counters.late_deliveries += 1;
            Ok(next)
        } else {
            Ok(d.step)
        };
        match due {
            Err(r) => self.reject(r),
            Ok(k) => match self.pending.entry(k) {
                std::collections::btree_map::Entry::Vacant(e) => {
                    e.insert(d.sequences);
                }
                std::collections::btree_map::Entry::Occupied(mut e) => {
                    e.get_mut().extend(d.sequences);
                }
            },
        }
    }

    fn on_clock(&mut self, k: u64) {
        // Lockstep: a clock far ahead of this agent would run it through
        // every step at once: refused and counted. (With use_sim_time the
        // agent follows whatever clock it gets.)
        let check = if self.clocking.realtime() {
            Ok(())
        } else {
            validate::step(k, self.run.next)
        };
        match check {
            Err(r) => self.reject(r),
            Ok(()) => self.clock_step = Some(self.clock_step.map_or(k, |s| s.max(k))),
        }
    }

    fn on_fault(&mut self, c: &FaultCommand) {
        match fault_of_command(c, self.i, self.run.next, &self.dims) {
            Ok(f) => {
                self.run.out.push_back(AgentOut::Log(
                    log::Level::Info,
                    format!(
                        "fault injected: {} {} component {} {} from step {}",
                        f.shape.name(),
                        f.kind.name(),
                        f.component,
                        f.amplitude,
                        f.onset
                    ),
                ));
                self.counters.faults_injected += 1;
                self.plant.faults.inject(f);
            }
            Err(e) => {
                self.reject(Reject::BadField);
                self.run.out.push_back(AgentOut::Log(
                    log::Level::Warn,
                    format!("fault command refused: {e}"),
                ));
            }
        }
    }

    /// Once per diagnostics period: no step since the last one, so the
    /// last step's messages go out again.
    fn on_tick(&mut self) {
        let resent = self.run.on_tick(|(o, s), out| {
            out.push_back(AgentOut::Output(o.clone()));
            out.push_back(AgentOut::State(s.clone()));
        });
        self.counters.republished += u64::from(resent);
    }

    /// Whether step `next` can run at `now_ns`.
    fn due(&self, now_ns: u64) -> bool {
        let next = self.run.next;
        match self.clocking {
            Clocking::Lockstep if self.i != 0 => self.pending.contains_key(&next),
            Clocking::Lockstep | Clocking::SimTime => self.clock_step.is_some_and(|c| c >= next),
            Clocking::Schedule {
                start_ns,
                period_ns,
            } => {
                current_step(start_ns, period_ns, now_ns).is_some_and(|c| c >= next)
                    && (self.i == 0
                        || self.pending.contains_key(&next)
                        || now_ns >= step_start_ns(start_ns, period_ns, next, AGENT_PHASE))
            }
        }
    }

    /// Runs every step that can run now.
    fn run_due(&mut self, now_ns: u64) {
        while !self.run.finished() && self.due(now_ns) {
            if let Clocking::Schedule {
                start_ns,
                period_ns,
            } = self.clocking
            {
                if current_step(start_ns, period_ns, now_ns).is_some_and(|c| c > self.run.next) {
                    self.counters.deadline_misses += 1;
                    let (last, quiet) = self.miss_log;
                    if last.is_none_or(|t| now_ns.saturating_sub(t) >= MISS_LOG_INTERVAL_NS) {
                        let end = step_start_ns(start_ns, period_ns, self.run.next + 1, 0.0);
                        let more = if quiet > 0 {
                            format!(" ({quiet} more since the last warning, not logged)")
                        } else {
                            String::new()
                        };
                        self.run.out.push_back(AgentOut::Log(
                            log::Level::Warn,
                            format!(
                                "step {}: deadline missed, ran {:.1} ms after the step's period ended{more}",
                                self.run.next,
                                now_ns.saturating_sub(end) as f64 * 1e-6
                            ),
                        ));
                        self.miss_log = (Some(now_ns), 0);
                    } else {
                        self.miss_log.1 += 1;
                    }
                }
            }
            self.hand_over();
            self.step();
        }
    }

    /// Hands over the sequences due by now (eqs. 15-16: newest stamp wins).
    fn hand_over(&mut self) {
        while let Some(e) = self.pending.first_entry() {
            if *e.key() > self.run.next {
                break;
            }
            // Every sequence here passed `sequence_fault` on arrival.
            for s in e.remove() {
                self.offer(&s);
            }
        }
    }

    /// One sequence to the compensator, as of the step the agent runs next.
    #[inline]
    fn offer(&mut self, s: &S) {
        let m = self.dims.m;
        for (h, v) in self.seq.iter_mut().enumerate() {
            load(v, &s.u()[h * m..(h + 1) * m]);
        }
        let r = self
            .comp
            .offer(self.run.next, s.generation_step(), &self.seq);
        self.count(r);
    }

    #[inline(always)]
    fn count(&mut self, r: Offer) {
        match r {
            Offer::Accepted => self.counters.arrivals_accepted += 1,
            Offer::Stale => self.counters.arrivals_stale += 1,
            Offer::Duplicate => self.counters.arrivals_duplicate += 1,
            Offer::FromFuture | Offer::WrongLength => {
                self.counters.arrivals_refused += 1;
                self.counters.rejected.count(Reject::FromFuture);
            }
        }
    }

    /// u(k) (eq. 18) and y(k) (eq. 3) of step k = `run.next`, as views.
    #[inline(always)]
    fn begin_step(&mut self, next: u64) -> AgentStep<'_, D> {
        if self.leader {
            self.u.fill(0.0);
        } else {
            self.comp.control(next, &mut self.u);
        }
        self.plant.output(&self.model, next);
        AgentStep {
            step: next,
            dims: &self.dims,
            x: &self.plant.x,
            y: &self.plant.y,
            u: &self.u,
            f_a: &self.plant.f_a,
            f_s: &self.plant.f_s,
            control_stamp: self.comp.newest,
            control_index: self.comp.index(next),
            sequence: match self.comp.sequence() {
                Some((_, seq)) if self.send_sequence => Some(seq),
                _ => None,
            },
        }
    }

    /// u(k), y(k), the messages of step k, x(k+1).
    fn step(&mut self) {
        let (out, state) = {
            let s = self.begin_step(self.run.next);
            (s.output_row(), s.state_row())
        };
        self.plant.advance(&self.model, &self.u);
        self.run.done_into(
            || (out.clone(), state.clone()),
            |(o, s)| {
                o.clone_from(&out);
                s.clone_from(&state);
            },
        );
        self.run.out.push_back(AgentOut::Output(out));
        self.run.out.push_back(AgentOut::State(state));
    }

    /// `ftc sim`'s in-memory transport, lockstep: the relay's delivery of
    /// step k hands over the sequence U stamped `stamp` in place, padded
    /// to D (made by a controller machine in the same process: no checks,
    /// the checks are the transport boundary's).
    #[inline]
    pub fn deliver_direct(&mut self, k: u64, stamp: u64, seq: &[Vect<D>]) {
        let r = self.comp.offer(k, stamp, seq);
        self.count(r);
    }

    /// `ftc sim`'s in-memory transport, lockstep: runs step `k` (its
    /// delivery, if any, handed over by [`AgentMachine::deliver_direct`]);
    /// `f` reads its messages in place (what the node copies into
    /// `output` and `state`), before x(k+1).
    ///
    /// The caller keeps the step: a machine driven this way leaves its
    /// own step bookkeeping ([`AgentMachine::next_step`]) where it was,
    /// and a step reads nothing but the plant, the compensator, u, the
    /// model and two flags (three cache lines at D = 2: `ftc sim` does this for
    /// every agent at every step).
    #[inline(always)]
    pub fn step_direct<R>(&mut self, k: u64, f: impl FnOnce(&AgentStep<'_, D>) -> R) -> R {
        let r = f(&self.begin_step(k));
        self.plant.advance(&self.model, &self.u);
        r
    }
}

/// The messages of one step as views of the agent's state (padded to D):
/// what the node copies into ftc_msgs/AgentOutput and AgentState, and what
/// `ftc sim` hands straight to the observer.
#[derive(Clone, Copy)]
pub struct AgentStep<'a, D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    pub step: u64,
    pub dims: &'a Dims,
    /// x(k), before x(k+1) is applied.
    pub x: &'a Vect<D>,
    pub y: &'a Vect<D>,
    pub u: &'a Vect<D>,
    pub f_a: &'a Vect<D>,
    pub f_s: &'a Vect<D>,
    /// k* of the applied sequence, if any.
    pub control_stamp: Option<u64>,
    /// The index into U applied, if any.
    pub control_index: Option<usize>,
    /// With `control.packet_inputs: sequence`: the held sequence, if any.
    pub sequence: Option<&'a [Vect<D>]>,
}

impl<D: Dim> AgentStep<'_, D>
where
    DefaultAllocator: Allocator<D>,
{
    /// The held sequence, row-major (tau_bar + 1) x m, appended to `out`
    /// (nothing when the outputs carry none).
    #[inline]
    pub fn sequence_into(&self, out: &mut Vec<f64>) {
        if let Some(seq) = self.sequence {
            for v in seq {
                out.extend_from_slice(&v.as_slice()[..self.dims.m]);
            }
        }
    }

    /// ftc_msgs/AgentOutput without its header.
    pub fn output_row(&self) -> OutputRow {
        let mut control_sequence = Vec::new();
        self.sequence_into(&mut control_sequence);
        OutputRow {
            step: self.step,
            y: self.y.as_slice()[..self.dims.p].to_vec(),
            u: self.u.as_slice()[..self.dims.m].to_vec(),
            control_stamp: self.control_stamp.map_or(-1, |s| s as i64),
            control_index: self.control_index.map_or(-1, |x| x as i32),
            control_sequence,
        }
    }

    /// ftc_msgs/AgentState without its header.
    pub fn state_row(&self) -> StateRow {
        StateRow {
            step: self.step,
            x: self.x.as_slice()[..self.dims.n].to_vec(),
            f_a: self.f_a.as_slice()[..self.dims.qa].to_vec(),
            f_s: self.f_s.as_slice()[..self.dims.qs].to_vec(),
        }
    }
}

impl<D: Dim + Copy, S: SequenceView> Machine for AgentMachine<D, S>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    type Input = AgentIn<S>;
    type Output = AgentOut;

    fn handle(&mut self, input: AgentIn<S>, now_ns: u64) {
        match input {
            AgentIn::Delivery(d) => self.on_delivery(d),
            AgentIn::Clock(k) => self.on_clock(k),
            AgentIn::Fault(c) => self.on_fault(&c),
            AgentIn::Tick => self.on_tick(),
            AgentIn::Wakeup => {}
        }
        self.run_due(now_ns);
    }

    /// When a step may become due with no input (realtime on the wall clock).
    fn next_wakeup(&self) -> Option<u64> {
        match self.clocking {
            Clocking::Schedule {
                start_ns,
                period_ns,
            } if !self.run.finished() => {
                let phase = if self.i == 0 { 0.0 } else { AGENT_PHASE };
                Some(step_start_ns(start_ns, period_ns, self.run.next, phase))
            }
            _ => None,
        }
    }

    ftc_params::steps_machine!(
        run = run,
        counters = counters,
        wakeup = AgentIn::Wakeup,
        tick = AgentIn::Tick
    );
}

#[cfg(test)]
mod tests {
    //! The protocol with a virtual clock (ns), no DDS.
    use super::*;
    use nalgebra::Const;

    #[test]
    fn a_direct_step_reads_the_first_three_cache_lines_and_a_delivery_the_fourth() {
        // What step_direct reads (`repr(C, align(64))`): plant,
        // compensator, u, model and the two flags; deliver_direct adds
        // the arrival counters.
        type M = AgentMachine<Const<2>, Sequence>;
        assert!(std::mem::offset_of!(M, leader) < 3 * 64);
        let arrivals = std::mem::offset_of!(M, counters)
            + std::mem::offset_of!(AgentCounters, arrivals_refused);
        assert!(arrivals + 8 <= 4 * 64, "{arrivals}");
    }

    const T0: u64 = 1_000_000_000;
    const PERIOD: u64 = 10_000_000;

    fn scenario() -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
        Scenario::load(&path, &Default::default()).unwrap()
    }

    fn agent(
        i: usize,
        clocking: Clocking,
        resume: Option<&Resume>,
    ) -> AgentMachine<Const<2>, Sequence> {
        let sc = scenario();
        AgentMachine::new(&sc, Model::new(&sc, Const::<2>), i, clocking, resume)
    }

    fn seq(agent: u32, stamp: u64, value: f64) -> Sequence {
        Sequence {
            agent,
            generation_step: stamp,
            horizon: 3,
            m: 1,
            u: vec![value; 4],
        }
    }

    fn delivery(step: u64, receiver: u32, sequences: Vec<Sequence>) -> AgentIn<Sequence> {
        AgentIn::Delivery(Delivery {
            step,
            receiver,
            sequences,
            token: 0,
        })
    }

    /// The output rows sent since the last call.
    fn outputs_sent(a: &mut AgentMachine<Const<2>, Sequence>) -> Vec<OutputRow> {
        std::iter::from_fn(|| a.poll_output())
            .filter_map(|o| match o {
                AgentOut::Output(r) => Some(r),
                _ => None,
            })
            .collect()
    }

    /// The steps of the output rows sent since the last call.
    fn steps_sent(a: &mut AgentMachine<Const<2>, Sequence>) -> Vec<u64> {
        outputs_sent(a).iter().map(|r| r.step).collect()
    }

    #[test]
    fn lockstep_follower_runs_on_deliveries_in_step_order() {
        let mut a = agent(1, Clocking::Lockstep, None);
        a.handle(AgentIn::Wakeup, 0);
        assert_eq!(a.next_wakeup(), None);
        // Step 1's delivery before step 0's: held until step 0 has run.
        a.handle(delivery(1, 1, vec![seq(1, 0, 2.0)]), 0);
        assert_eq!(steps_sent(&mut a), Vec::<u64>::new());
        a.handle(delivery(0, 1, vec![]), 0);
        assert_eq!(steps_sent(&mut a), [0, 1]);
        assert_eq!(a.counters().arrivals_accepted, 1);
        // The same delivery again, now in the past: stale.
        a.handle(delivery(1, 1, vec![seq(1, 0, 2.0)]), 0);
        assert_eq!(a.counters().rejected.of(Reject::Stale), 1);
        assert_eq!(a.counters().messages_in, 3);
        assert_eq!(a.last_step(), Some(1));
    }

    #[test]
    fn deliveries_refused_whole_with_reasons() {
        let mut a = agent(2, Clocking::Lockstep, None);
        a.handle(delivery(0, 1, vec![]), 0);
        a.handle(delivery(0, 2, vec![seq(2, 0, 1.0), seq(3, 0, 1.0)]), 0);
        let mut short = seq(2, 0, 1.0);
        short.u.pop();
        a.handle(delivery(0, 2, vec![short]), 0);
        a.handle(delivery(0, 2, vec![seq(2, 0, f64::NAN)]), 0);
        a.handle(delivery(validate::FUTURE_WINDOW, 2, vec![]), 0);
        a.handle(
            delivery(0, 2, vec![seq(2, 1 + validate::FUTURE_WINDOW, 1.0)]),
            0,
        );
        let r = &a.counters().rejected;
        assert_eq!(
            [
                r.of(Reject::WrongReceiver),
                r.of(Reject::UnknownAgent),
                r.of(Reject::WrongLength),
                r.of(Reject::NotFinite),
                r.of(Reject::FromFuture)
            ],
            [1, 1, 1, 1, 2]
        );
        assert_eq!(steps_sent(&mut a), Vec::<u64>::new());
        // A second delivery of a pending step adds its sequences: the
        // compensator sees the copy as a duplicate.
        a.handle(delivery(1, 2, vec![seq(2, 0, 1.0)]), 0);
        a.handle(delivery(1, 2, vec![seq(2, 0, 1.0)]), 0);
        a.handle(delivery(0, 2, vec![]), 0);
        assert_eq!(steps_sent(&mut a), [0, 1]);
        let c = a.counters();
        assert_eq!((c.arrivals_accepted, c.arrivals_duplicate), (1, 1));
    }

    #[test]
    fn lockstep_leader_runs_on_the_clock_and_refuses_a_far_one() {
        let mut a = agent(0, Clocking::Lockstep, None);
        assert!(a.wants_clock());
        a.handle(AgentIn::Clock(validate::FUTURE_WINDOW), 0);
        assert_eq!(a.counters().rejected.of(Reject::FromFuture), 1);
        assert_eq!(steps_sent(&mut a), Vec::<u64>::new());
        a.handle(AgentIn::Clock(2), 0);
        assert_eq!(steps_sent(&mut a), [0, 1, 2]);
        // An older clock does not move it back.
        a.handle(AgentIn::Clock(1), 0);
        a.handle(AgentIn::Clock(3), 0);
        assert_eq!(steps_sent(&mut a), [3]);
    }

    #[test]
    fn resume_continues_after_the_step_and_replays_history() {
        let r = Resume {
            step: 9,
            x: vec![1.0, 2.0],
            f_a: vec![0.0],
            u: vec![0.5],
        };
        let mut a = agent(1, Clocking::Lockstep, Some(&r));
        assert_eq!(a.next_step(), 10);
        // The relay's history from before the respawn is not stale: its
        // sequence is applied at the first step.
        a.handle(delivery(8, 1, vec![seq(1, 7, 3.0)]), 0);
        assert_eq!(a.counters().rejected.total(), 0);
        a.handle(delivery(10, 1, vec![]), 0);
        match (a.poll_output(), a.poll_output()) {
            (Some(AgentOut::Output(o)), Some(AgentOut::State(s))) => {
                assert_eq!(
                    (o.step, o.control_stamp, o.u.as_slice()),
                    (10, 7, &[3.0][..])
                );
                assert_eq!(s.step, 10);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn realtime_schedule_due_rules_and_deadline_misses() {
        let sch = Clocking::Schedule {
            start_ns: T0,
            period_ns: PERIOD,
        };
        // A follower: its delivery runs the step at once ...
        let mut f = agent(1, sch, None);
        f.handle(AgentIn::Wakeup, T0 - 1);
        assert_eq!(f.next_wakeup(), Some(T0 + PERIOD / 2));
        f.handle(delivery(0, 1, vec![]), T0 + 1_000);
        assert_eq!(steps_sent(&mut f), [0]);
        // ... without one, half a period in.
        f.handle(AgentIn::Wakeup, T0 + PERIOD + PERIOD / 2 - 1);
        assert_eq!(steps_sent(&mut f), Vec::<u64>::new());
        f.handle(AgentIn::Wakeup, T0 + PERIOD + PERIOD / 2);
        assert_eq!(steps_sent(&mut f), [1]);
        // Late (step 0's delivery at step 2): applied at the next step.
        f.handle(delivery(1, 1, vec![seq(1, 1, 4.0)]), T0 + 2 * PERIOD + 1);
        assert_eq!(f.counters().late_deliveries, 1);
        assert_eq!(steps_sent(&mut f), [2]);
        assert_eq!(f.counters().arrivals_accepted, 1);
        // The leader at the period start; behind the clock, every step it
        // runs late is a deadline miss.
        let mut l = agent(0, sch, None);
        assert!(!l.wants_clock());
        assert_eq!(l.next_wakeup(), Some(T0));
        l.handle(AgentIn::Wakeup, T0 + 2 * PERIOD + PERIOD / 2);
        assert_eq!(steps_sent(&mut l), [0, 1, 2]);
        assert_eq!(l.counters().deadline_misses, 2);
        assert_eq!(l.next_wakeup(), Some(T0 + 3 * PERIOD));
    }

    /// Every deadline miss is counted, but logged at most once a second,
    /// the next warning saying how many were not.
    #[test]
    fn deadline_misses_are_counted_each_and_logged_once_a_second() {
        let sch = Clocking::Schedule {
            start_ns: T0,
            period_ns: PERIOD,
        };
        let warnings = |a: &mut AgentMachine<Const<2>, Sequence>| {
            let mut w = Vec::new();
            while let Some(o) = a.poll_output() {
                if let AgentOut::Log(log::Level::Warn, t) = o {
                    w.push(t);
                }
            }
            w
        };
        let mut l = agent(0, sch, None);
        // 5 steps due at once: 4 misses, one warning.
        l.handle(AgentIn::Wakeup, T0 + 4 * PERIOD + 1);
        assert_eq!(l.counters().deadline_misses, 4);
        let w = warnings(&mut l);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].starts_with("step 0: deadline missed"), "{w:?}");
        // Later, but within the second: counted, not logged.
        let behind = 4 * PERIOD;
        l.handle(AgentIn::Wakeup, T0 + 5 * PERIOD + behind);
        assert_eq!(l.counters().deadline_misses, 8);
        assert!(warnings(&mut l).is_empty());
        // A second after the warning: the next one, with the count between.
        let t = T0 + 4 * PERIOD + 1 + MISS_LOG_INTERVAL_NS;
        l.handle(AgentIn::Wakeup, t);
        let n = l.counters().deadline_misses;
        let w = warnings(&mut l);
        assert_eq!(w.len(), 1, "{w:?}");
        // 8 misses before it, the first of them logged.
        assert!(
            w[0].contains("(7 more since the last warning, not logged)"),
            "{w:?}"
        );
        assert!(n > 8);
    }

    #[test]
    fn sim_time_follows_any_clock() {
        let mut a = agent(1, Clocking::SimTime, None);
        assert!(a.wants_clock());
        a.handle(AgentIn::Clock(validate::FUTURE_WINDOW + 1), 0);
        assert_eq!(a.counters().rejected.total(), 0);
        assert_eq!(steps_sent(&mut a).len() as u64, validate::FUTURE_WINDOW + 2);
    }

    #[test]
    fn a_stalled_step_is_republished_once_per_quiet_period() {
        let mut a = agent(1, Clocking::Lockstep, None);
        a.handle(AgentIn::Tick, 0);
        a.handle(AgentIn::Tick, 0);
        assert_eq!(a.poll_output(), None); // nothing sent yet: nothing again
        a.handle(delivery(0, 1, vec![]), 0);
        let sent: Vec<AgentOut> = std::iter::from_fn(|| a.poll_output()).collect();
        a.handle(AgentIn::Tick, 0); // progress since the last tick
        assert_eq!(a.poll_output(), None);
        a.handle(AgentIn::Tick, 0); // none: the same messages again
        let again: Vec<AgentOut> = std::iter::from_fn(|| a.poll_output()).collect();
        assert_eq!(again, sent);
        assert_eq!(a.counters().republished, 1);
    }

    #[test]
    fn fault_commands_checked_and_injected() {
        let mut a = agent(1, Clocking::Lockstep, None);
        let mut c = FaultCommand {
            agent: 1,
            kind: "actuator".into(),
            shape: "step".into(),
            onset: -1,
            end: -1,
            amplitude: 2.0,
            ..Default::default()
        };
        a.handle(AgentIn::Fault(c.clone()), 0);
        assert!(
            matches!(a.poll_output(), Some(AgentOut::Log(log::Level::Info, t)) if t.contains("fault injected"))
        );
        c.kind = "motor".into();
        a.handle(AgentIn::Fault(c), 0);
        assert!(
            matches!(a.poll_output(), Some(AgentOut::Log(log::Level::Warn, t)) if t.contains("refused"))
        );
        assert_eq!(a.counters().faults_injected, 1);
        assert_eq!(a.counters().rejected.of(Reject::BadField), 1);
        a.handle(delivery(0, 1, vec![]), 0);
        let _ = a.poll_output();
        match a.poll_output() {
            Some(AgentOut::State(s)) => assert_eq!(s.f_a, [2.0]),
            other => panic!("{other:?}"),
        }
    }

    /// `d` with the run token `token`.
    fn signed(d: AgentIn<Sequence>, token: u64) -> AgentIn<Sequence> {
        match d {
            AgentIn::Delivery(mut x) => {
                x.token = token;
                AgentIn::Delivery(x)
            }
            other => other,
        }
    }

    /// The u(k) of the output rows sent since the last call.
    fn u_sent(a: &mut AgentMachine<Const<2>, Sequence>) -> Vec<f64> {
        outputs_sent(a).into_iter().flat_map(|r| r.u).collect()
    }

    #[test]
    fn with_a_run_token_only_the_relays_deliveries_are_applied() {
        const T: u64 = 0x5eed_1234;
        // Without a token (a graph started by hand) a well-formed forgery
        // is applied: what the token is for.
        let mut open = agent(1, Clocking::Lockstep, None);
        open.handle(delivery(0, 1, vec![seq(1, 0, 5.0)]), 0);
        assert_eq!(u_sent(&mut open), [5.0]);
        for clocking in [
            Clocking::Lockstep,
            Clocking::Schedule {
                start_ns: 0,
                period_ns: 10_000_000,
            },
        ] {
            let mut a = agent(1, clocking, None).with_run_token(Some(T));
            a.handle(AgentIn::Wakeup, 0);
            // Well-formed forgeries of step 0 (no token, another token)
            // before the relay's delivery: refused, no step runs on them.
            a.handle(delivery(0, 1, vec![seq(1, 0, 5.0)]), 0);
            a.handle(signed(delivery(0, 1, vec![seq(1, 0, 5.0)]), T + 1), 0);
            assert_eq!(u_sent(&mut a), Vec::<f64>::new(), "{clocking:?}");
            // A malformed one keeps its own reason.
            a.handle(delivery(0, 1, vec![seq(1, 0, f64::NAN)]), 0);
            a.handle(signed(delivery(0, 1, vec![seq(1, 0, 0.25)]), T), 0);
            assert_eq!(u_sent(&mut a), [0.25], "{clocking:?}");
            // A late forgery: stale in lockstep; in realtime refused, not
            // taken for a late delivery.
            a.handle(delivery(0, 1, vec![seq(1, 0, 5.0)]), 0);
            let rt = u64::from(clocking.realtime());
            let c = a.counters();
            assert_eq!(
                (
                    c.rejected.of(Reject::WrongSender),
                    c.rejected.of(Reject::NotFinite),
                    c.rejected.total(),
                    c.arrivals_accepted,
                    c.late_deliveries
                ),
                (2 + rt, 1, 4, 1, 0),
                "{clocking:?}"
            );
        }
    }

    #[test]
    fn counters_under_their_diagnostics_names() {
        let mut a = agent(1, Clocking::Lockstep, None);
        a.handle(delivery(0, 2, vec![]), 0);
        let mut got = Vec::new();
        a.counters().for_each(&mut |k, v| got.push((k, v)));
        assert_eq!(
            got,
            [
                ("messages_in", 1),
                ("rejected", 1),
                ("rejected:wrong_receiver", 1)
            ]
        );
    }
}
