//! The reference simulation: docs/model.md's "A step of the whole system", in
//! lockstep, in one process. It drives the very state machines the ROS
//! nodes run (agent_node's `AgentMachine`, observer_node's `ObserverMachine`,
//! controller_node's `ControllerMachine`, netsim_node's `Relay`) through an
//! in-memory transport: each machine's messages of a step are handed, in
//! place and without a copy into a message, straight to the machine that
//! reads them (their `deliver_direct` / `step_direct`), and the packets
//! and sequences between them go through the relay (`Relay::in_memory`:
//! the links and wheels of `/netsim`, so the same fates in the same order)
//! while what they carry waits in preallocated rings. A warm step
//! allocates nothing. The result depends only on the scenario and its
//! seed; `tests/machines.rs` checks that it is the machines' message path's.
//!
//! At step k: the relay delivers what is due at k; each agent chooses
//! u(k) and emits y(k); each observer completes its estimate of k, runs
//! its trigger and sends packets; each controller reads what has arrived
//! and sends control sequences; the agents apply x(k+1).
//!
//! The in-memory transport loses nothing, so it keeps nothing to send
//! again, and it does not check what it hands over (the machines' checks
//! on received messages are the DDS transport's boundary): a diverging
//! run's non-finite numbers reach the divergence watch instead.

pub mod certify;
pub mod collect;
pub mod divergence;
pub mod export;
pub mod output;
pub mod ring;
pub mod summary;

use std::sync::Arc;

use agent_node::machine::{AgentMachine, Clocking};
use controller_node::machine::ControllerMachine;
use controller_node::{HeldSequence, PacketRef};
use ftc_params::view::{Packet, Sequence};
use ftc_params::{DimVisitor, Model, Scenario, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use netsim_node::relay::Relay;
use netsim_node::{Channel, Fate, Handover};
use observer_node::machine::ObserverMachine;

pub use summary::{LinkSummary, Metrics, RunCounts, Summary};

/// One agent's values at one step, real dimensions only.
#[derive(Debug, Clone, Copy)]
pub struct Row<'a> {
    pub step: u64,
    pub agent: usize,
    pub x: &'a [f64],
    pub y: &'a [f64],
    pub u: &'a [f64],
    pub x_hat: &'a [f64],
    pub f_a: &'a [f64],
    pub f_a_hat: &'a [f64],
    pub f_s: &'a [f64],
    pub f_s_hat: &'a [f64],
    pub triggered: bool,
    pub sigma: f64,
    pub err_norm: f64,
}

/// A packet handed to the relay.
#[derive(Debug, Clone, Copy)]
pub struct PacketEvent {
    pub step: u64,
    pub channel: Channel,
    pub from: usize,
    pub to: usize,
    pub fate: Fate,
}

/// Receives what a run produces, as it goes.
pub trait Recorder {
    fn row(&mut self, _row: &Row<'_>) {}
    /// False: `row` does nothing, and the step loop need not build rows.
    fn wants_rows(&self) -> bool {
        true
    }
    fn packet(&mut self, _p: &PacketEvent) {}
    /// An agent has been silent for `trigger.stall_steps` with ||e|| > eps.
    fn stall(&mut self, _step: u64, _agent: usize, _silent_steps: u64, _err_norm: f64) {}
    /// The loop looks divergent (a warning) or has diverged (the run ends).
    fn divergence(&mut self, _e: &divergence::Event) {}
}

/// Records nothing (benchmarks).
pub struct NoRecorder;
impl Recorder for NoRecorder {
    fn wants_rows(&self) -> bool {
        false
    }
}

/// Counts of what receivers did with arrivals.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ArrivalCounts {
    pub accepted: u64,
    pub stale: u64,
    pub duplicate: u64,
    pub refused: u64,
}

/// A machine's arrival counters (accepted, stale, duplicate, refused).
macro_rules! arrivals {
    ($c:expr) => {{
        let c = $c;
        [
            c.arrivals_accepted,
            c.arrivals_stale,
            c.arrivals_duplicate,
            c.arrivals_refused,
        ]
    }};
}

/// `n` rings of `ring` slots, each made by `slot`.
fn rings<T>(n: usize, ring: u64, slot: impl Fn() -> T) -> Vec<Vec<T>> {
    (0..n)
        .map(|_| (0..ring).map(|_| slot()).collect())
        .collect()
}

/// A packet in flight, as the observer machine made it (padded to D).
struct PacketSlot<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    stamp: u64,
    x_hat: Vect<D>,
    f_a_hat: Vect<D>,
    u: Vect<D>,
    /// With `control.packet_inputs: sequence`: the sequence the sender held
    /// (k*, row-major (tau_bar + 1) x m), as ftc_msgs/TriggerPacket carries it.
    seq: Option<(u64, Vec<f64>)>,
}

/// A control sequence in flight, as the controller machine made it.
struct ControlSlot<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    stamp: u64,
    seq: Vec<Vect<D>>,
}

/// The whole system at one padded dimension D.
pub struct Sim<D: Dim>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub model: Arc<Model<D>>,
    dims: ftc_params::Dims,
    agents: Vec<AgentMachine<D, Sequence>>,
    observers: Vec<ObserverMachine<D>>,
    controllers: Vec<ControllerMachine<D, Packet>>,
    x_leader: Vect<D>,
    /// The relay (netsim_node's, in memory): its links and wheels carry
    /// no payload, what a copy carries stays in the rings below, found
    /// again by sender and stamp.
    pub relay: Relay<(), ()>,
    /// The packet each agent sent at each step (stamp mod tau_bar + 1).
    packet_ring: Vec<Vec<PacketSlot<D>>>,
    /// The sequence each follower's controller sent at each step.
    control_ring: Vec<Vec<ControlSlot<D>>>,
    /// Follower i's controller was handed a packet since its last step
    /// (index i - 1): only then can its step send (see
    /// `ControllerMachine::step_direct`), so a step of the others skips
    /// it (a byte each, where the controller's check is a cache line).
    handed: Vec<bool>,
    ring: u64,
    k: u64,
    pub metrics: Metrics,
    /// Divergence at run time (a warning, the end of the run).
    pub watch: divergence::Watch,
}

impl<D: Dim + Copy> Sim<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(sc: &Scenario, d: D) -> Sim<D> {
        let model = Arc::new(Model::new(sc, d));
        let na = sc.dims.agents();
        let ring = sc.network.tau_bar as u64 + 1;
        let agents = (0..na)
            .map(|i| AgentMachine::new(sc, model.clone(), i, Clocking::Lockstep, None))
            .collect();
        let observers = (0..na)
            .map(|i| ObserverMachine::new(sc, model.clone(), i, false, None))
            .collect();
        let controllers = (1..na)
            .map(|i| ControllerMachine::new(sc, model.clone(), i, false, None))
            .collect();
        let packet_ring = rings(na, ring, || PacketSlot {
            stamp: u64::MAX,
            x_hat: model.zeros(),
            f_a_hat: model.zeros(),
            u: model.zeros(),
            seq: None,
        });
        let control_ring = rings(na.saturating_sub(1), ring, || ControlSlot {
            stamp: u64::MAX,
            seq: (0..ring).map(|_| model.zeros()).collect(),
        });
        Sim {
            x_leader: model.zeros(),
            model,
            dims: sc.dims,
            agents,
            observers,
            controllers,
            relay: Relay::in_memory(sc),
            packet_ring,
            control_ring,
            handed: vec![false; na.saturating_sub(1)],
            ring,
            k: 0,
            metrics: Metrics::new(sc),
            watch: divergence::Watch::new(sc),
        }
    }

    /// The next step to run.
    pub fn step_index(&self) -> u64 {
        self.k
    }

    /// Every agent's observer machine (its trigger, its counters).
    pub fn observers(&self) -> &[ObserverMachine<D>] {
        &self.observers
    }

    /// Phase 1 of step k: the relay hands the packets and control
    /// sequences due at k to the controllers and agents.
    #[inline]
    fn deliver(&mut self, k: u64) {
        let ring = self.ring;
        let Handover { sensor, actuator } = self.relay.start_direct();
        for a in sensor {
            let slot = &self.packet_ring[a.from][(a.stamp % ring) as usize];
            debug_assert_eq!(slot.stamp, a.stamp);
            let p = PacketRef {
                agent: a.from,
                stamp: a.stamp,
                x_hat: &slot.x_hat,
                f_a_hat: &slot.f_a_hat,
                u: &slot.u,
                sequence: slot
                    .seq
                    .as_ref()
                    .map(|(stamp, u)| HeldSequence { stamp: *stamp, u }),
            };
            self.controllers[a.to - 1].deliver_direct(k, p);
            self.handed[a.to - 1] = true;
        }
        for a in actuator {
            let slot = &self.control_ring[a.to - 1][(a.stamp % ring) as usize];
            debug_assert_eq!(slot.stamp, a.stamp);
            self.agents[a.to].deliver_direct(k, a.stamp, &slot.seq);
        }
    }

    /// Runs one step of the whole system.
    pub fn step<R: Recorder>(&mut self, rec: &mut R) {
        let k = self.k;
        // 1. The relay delivers what is due at k.
        self.deliver(k);
        let slot = (k % self.ring) as usize;
        let dm = self.dims;
        let Sim {
            agents,
            observers,
            controllers,
            x_leader,
            relay,
            packet_ring,
            control_ring,
            handed,
            metrics,
            watch,
            model,
            ..
        } = self;
        let model: &Model<D> = model;
        // Phases 2-5 for each agent in turn. Within a step nothing one agent
        // does reaches another (every packet sent at k is due at k + 1 or
        // later, and each link has its own random stream), so this is the
        // order of docs/model.md's phases, agent by agent, with better locality.
        for (i, agent) in agents.iter_mut().enumerate() {
            // 2. The agent chooses u(k) and emits y(k) ...
            agent.step_direct(k, |a| {
                if i == 0 {
                    // The leader's x(k), for the tracking errors.
                    x_leader.copy_from(a.x);
                }
                // 3. ... its observer estimates step k, runs the trigger, sends ...
                observers[i].step_direct(k, i as u32, model, a.y, a.u, |o| {
                    let st = &o.status;
                    if st.stall_started {
                        rec.stall(k, i, st.silent_steps, st.err_norm);
                    }
                    if st.fired {
                        // The packet (ftc_msgs/TriggerPacket's fields, padded).
                        let p = &mut packet_ring[i][slot];
                        p.stamp = k;
                        p.x_hat.copy_from(&o.est.x_hat);
                        p.f_a_hat.copy_from(&o.est.f_a_hat);
                        p.u.copy_from(o.u);
                        match (a.control_stamp, a.sequence) {
                            (Some(stamp), Some(_)) => {
                                let mut flat = p.seq.take().map(|(_, v)| v).unwrap_or_default();
                                flat.clear();
                                a.sequence_into(&mut flat);
                                p.seq = Some((stamp, flat));
                            }
                            _ => p.seq = None,
                        }
                        relay.packet_direct(i, k, &(), |link, fate| {
                            rec.packet(&PacketEvent {
                                step: k,
                                channel: Channel::Sensor,
                                from: i,
                                to: link.to,
                                fate,
                            })
                        });
                    }
                    // 4. ... its controller reads what has arrived and sends its sequence ...
                    let c = i.wrapping_sub(1);
                    if i > 0
                        && std::mem::take(&mut handed[c])
                        && controllers[c].step_direct(k, &mut control_ring[c][slot].seq)
                    {
                        control_ring[c][slot].stamp = k;
                        let fate = relay.sequence_direct(i, k, &());
                        rec.packet(&PacketEvent {
                            step: k,
                            channel: Channel::Actuator,
                            from: i,
                            to: i,
                            fate,
                        });
                    }
                    // 5. ... the step is recorded, then the agent applies x(k+1).
                    let e = o.est;
                    let row = || Row {
                        step: k,
                        agent: i,
                        x: &a.x.as_slice()[..dm.n],
                        y: &a.y.as_slice()[..dm.p],
                        u: &a.u.as_slice()[..dm.m],
                        x_hat: &e.x_hat.as_slice()[..dm.n],
                        f_a: &a.f_a.as_slice()[..dm.qa],
                        f_a_hat: &e.f_a_hat.as_slice()[..dm.qa],
                        f_s: &a.f_s.as_slice()[..dm.qs],
                        f_s_hat: &e.f_s_hat.as_slice()[..dm.qs],
                        triggered: st.fired,
                        sigma: st.sigma,
                        err_norm: st.err_norm,
                    };
                    // Built only for a recorder that keeps rows.
                    if rec.wants_rows() {
                        rec.row(&row());
                    }
                    let track = if i == 0 {
                        0.0
                    } else {
                        a.x.metric_distance(x_leader)
                    };
                    // The bounds on the padded vectors (a superset of the
                    // row's values, of a length the compiler knows); the row
                    // is built and decides only if that check fails.
                    let within = divergence::sum_within(&[
                        a.x.as_slice(),
                        e.x_hat.as_slice(),
                        e.f_a_hat.as_slice(),
                        e.f_s_hat.as_slice(),
                    ]);
                    if let Some(e) = watch.observe_at(k, i, track, within, row) {
                        rec.divergence(&e);
                    }
                    // The padded vectors: the faults' components are < qa, qs.
                    metrics.observe(
                        k,
                        i,
                        track,
                        a.f_a.as_slice(),
                        a.f_s.as_slice(),
                        e.f_a_hat.as_slice(),
                        e.f_s_hat.as_slice(),
                    );
                })
            });
        }
        self.relay.close_direct();
        self.k += 1;
    }

    /// The summary of the run so far.
    pub fn summary(&self, sc: &Scenario) -> Summary {
        Summary::build(sc, self)
    }
}

/// A simulation at whatever padded dimension its scenario needs.
pub trait Stepper {
    /// Runs one step.
    fn step(&mut self);
    /// Runs `n` steps, or fewer if the loop diverges.
    fn run_steps(&mut self, n: u64) {
        for _ in 0..n {
            if self.diverged().is_some() {
                return;
            }
            self.step();
        }
    }
    /// The step at which the loop diverged (the run ends after it).
    fn diverged(&self) -> Option<u64>;
    fn summary(&self) -> Summary;
}

struct Boxed<'a, D: Dim, R>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    sim: Sim<D>,
    sc: &'a Scenario,
    rec: R,
}

impl<D: Dim + Copy, R: Recorder> Stepper for Boxed<'_, D, R>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    fn step(&mut self) {
        self.sim.step(&mut self.rec);
    }
    fn run_steps(&mut self, n: u64) {
        for _ in 0..n {
            if self.sim.watch.diverged.is_some() {
                return;
            }
            self.sim.step(&mut self.rec);
        }
    }
    fn diverged(&self) -> Option<u64> {
        self.sim.watch.diverged
    }
    fn summary(&self) -> Summary {
        self.sim.summary(self.sc)
    }
}

/// Builds the simulation of `sc`, recording into `rec`.
pub fn build<'a, R: Recorder + 'a>(sc: &'a Scenario, rec: R) -> Box<dyn Stepper + 'a> {
    struct V<'a, R> {
        sc: &'a Scenario,
        rec: R,
    }
    impl<'a, R: Recorder + 'a> DimVisitor for V<'a, R> {
        type Output = Box<dyn Stepper + 'a>;
        fn visit<D: Dim + Copy + Send + Sync + 'static>(self, d: D) -> Self::Output
        where
            DefaultAllocator: Allocator<D, D> + Allocator<D>,
        {
            Box::new(Boxed {
                sim: Sim::new(self.sc, d),
                sc: self.sc,
                rec: self.rec,
            })
        }
    }
    ftc_params::dispatch(sc.dims.max_dim(), V { sc, rec })
}

/// Runs every step of `sc` at padded dimension `d` into `rec`, past a
/// divergence too (`ftc sim` stops there: [`run`]); the simulation at the end.
pub fn run_all<D: Dim + Copy, R: Recorder>(sc: &Scenario, d: D, rec: &mut R) -> Sim<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let mut sim = Sim::new(sc, d);
    for _ in 0..sc.steps {
        sim.step(rec);
    }
    sim
}

/// Runs a whole scenario (`steps` of it) and returns the summary.
pub fn run<R: Recorder>(sc: &Scenario, rec: &mut R) -> Summary {
    let mut sim = build(sc, rec);
    sim.run_steps(sc.steps);
    sim.summary()
}

impl<R: Recorder + ?Sized> Recorder for &mut R {
    fn row(&mut self, row: &Row<'_>) {
        (**self).row(row)
    }
    fn wants_rows(&self) -> bool {
        (**self).wants_rows()
    }
    fn packet(&mut self, p: &PacketEvent) {
        (**self).packet(p)
    }
    fn divergence(&mut self, e: &divergence::Event) {
        (**self).divergence(e)
    }
    fn stall(&mut self, step: u64, agent: usize, silent: u64, err: f64) {
        (**self).stall(step, agent, silent, err)
    }
}

// Accessors the summary needs: the machines' counters.
impl<D: Dim + Copy> Sim<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub(crate) fn trigger_counts(&self) -> Vec<(u64, u64)> {
        self.observers
            .iter()
            .map(|o| (o.trigger().transmissions, o.trigger().stalls))
            .collect()
    }
    pub(crate) fn steps_run(&self) -> u64 {
        self.k
    }
    /// Control sequences the controllers sent.
    pub fn control_packets(&self) -> u64 {
        self.controllers
            .iter()
            .map(|c| c.counters().sequences)
            .sum()
    }
    /// What the controllers did with the packets that arrived.
    pub fn sensor_arrivals(&self) -> ArrivalCounts {
        ArrivalCounts::total(self.controllers.iter().map(|c| arrivals!(c.counters())))
    }
    /// What the agents did with the sequences that arrived.
    pub fn actuator_arrivals(&self) -> ArrivalCounts {
        ArrivalCounts::total(self.agents.iter().map(|a| arrivals!(a.counters())))
    }
}

impl ArrivalCounts {
    /// The sum of machines' arrival counters.
    fn total(counts: impl Iterator<Item = [u64; 4]>) -> ArrivalCounts {
        counts.fold(ArrivalCounts::default(), |a, [acc, st, dup, re]| {
            ArrivalCounts {
                accepted: a.accepted + acc,
                stale: a.stale + st,
                duplicate: a.duplicate + dup,
                refused: a.refused + re,
            }
        })
    }
}
