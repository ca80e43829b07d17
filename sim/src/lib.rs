//! The reference simulation: docs/model.md's "A step of the whole system", in
//! lockstep, in one process, composing the very cores the ROS nodes wrap
//! (agent, observer, controller, relay). The result depends only on the
//! scenario and its seed.
//!
//! At step k: the relay delivers what is due at k; each agent chooses
//! u(k) and emits y(k); each observer completes its estimate of k, runs
//! its trigger and sends packets; each controller reads what has arrived
//! and sends control sequences; the agents apply x(k+1).

pub mod certify;
pub mod collect;
pub mod divergence;
pub mod export;
pub mod output;
pub mod ring;
pub mod summary;

use agent_node::{DelayCompensator, FaultSet, Offer, Plant};
use controller_node::{Controller, HeldSequence, PacketRef, Receive};
use ftc_params::{DimVisitor, Model, Scenario, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use netsim_node::{Channel, Fate, Handover, Network};
use observer_node::{Observer, Trigger};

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
    fn packet(&mut self, _p: &PacketEvent) {}
    /// An agent has been silent for `trigger.stall_steps` with ||e|| > eps.
    fn stall(&mut self, _step: u64, _agent: usize, _silent_steps: u64, _err_norm: f64) {}
    /// The loop looks divergent (a warning) or has diverged (the run ends).
    fn divergence(&mut self, _e: &divergence::Event) {}
}

/// Records nothing (benchmarks).
pub struct NoRecorder;
impl Recorder for NoRecorder {}

/// Counts of what receivers did with arrivals.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ArrivalCounts {
    pub accepted: u64,
    pub stale: u64,
    pub duplicate: u64,
    pub refused: u64,
}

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
    pub model: Model<D>,
    n_agents: usize,
    dims: ftc_params::Dims,
    plants: Vec<Plant<D>>,
    comps: Vec<DelayCompensator<D>>,
    observers: Vec<Observer<D>>,
    triggers: Vec<Trigger<D>>,
    controllers: Vec<Controller<D>>,
    us: Vec<Vect<D>>,
    x_leader: Vect<D>,
    /// The relay's links and wheels; payloads stay in the rings below.
    pub network: Network<(), ()>,
    packet_ring: Vec<Vec<PacketSlot<D>>>,
    control_ring: Vec<Vec<ControlSlot<D>>>,
    ring: u64,
    k: u64,
    pub metrics: Metrics,
    /// Divergence at run time (a warning, the end of the run).
    pub watch: divergence::Watch,
    pub sensor_arrivals: ArrivalCounts,
    pub actuator_arrivals: ArrivalCounts,
    pub control_packets: u64,
    /// Packets carry the sender's sequence (`control.packet_inputs`).
    send_sequences: bool,
}

fn count_receive(c: &mut ArrivalCounts, r: Receive) {
    match r {
        Receive::Accepted => c.accepted += 1,
        Receive::Stale => c.stale += 1,
        Receive::Duplicate => c.duplicate += 1,
        Receive::UnknownSource | Receive::FromFuture | Receive::BadSequence => c.refused += 1,
    }
}

fn count_offer(c: &mut ArrivalCounts, r: Offer) {
    match r {
        Offer::Accepted => c.accepted += 1,
        Offer::Stale => c.stale += 1,
        Offer::Duplicate => c.duplicate += 1,
        Offer::FromFuture | Offer::WrongLength => c.refused += 1,
    }
}

impl<D: Dim + Copy> Sim<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(sc: &Scenario, d: D) -> Sim<D> {
        let model = Model::new(sc, d);
        let na = sc.dims.agents();
        let tau_bar = sc.network.tau_bar;
        let plants = (0..na)
            .map(|i| Plant::new(&model, &sc.x0[i], FaultSet::for_agent(sc, i)))
            .collect();
        let comps = (0..na)
            .map(|_| DelayCompensator::new(&model, sc.control.delay_compensation))
            .collect();
        let observers = (0..na)
            .map(|i| Observer::new(&model, &sc.x_hat0[i], &sc.f_a_hat0[i]))
            .collect();
        let triggers = (0..na)
            .map(|i| Trigger::new(&model, sc.trigger[i].clone()))
            .collect();
        let controllers = (1..na).map(|i| Controller::new(sc, &model, i)).collect();
        let ring = tau_bar as u64 + 1;
        let packet_ring = (0..na)
            .map(|_| {
                (0..ring)
                    .map(|_| PacketSlot {
                        stamp: u64::MAX,
                        x_hat: model.zeros(),
                        f_a_hat: model.zeros(),
                        u: model.zeros(),
                        seq: None,
                    })
                    .collect()
            })
            .collect();
        let control_ring = (1..na)
            .map(|_| {
                (0..ring)
                    .map(|_| ControlSlot {
                        stamp: u64::MAX,
                        seq: (0..ring).map(|_| model.zeros()).collect(),
                    })
                    .collect()
            })
            .collect();
        let us = (0..na).map(|_| model.zeros()).collect();
        Sim {
            x_leader: model.zeros(),
            model,
            n_agents: na,
            dims: sc.dims,
            plants,
            comps,
            observers,
            triggers,
            controllers,
            us,
            // Packets are sent at the step being run only.
            network: Network::new(sc, 0),
            packet_ring,
            control_ring,
            ring,
            k: 0,
            metrics: Metrics::new(sc),
            watch: divergence::Watch::new(sc),
            sensor_arrivals: ArrivalCounts::default(),
            actuator_arrivals: ArrivalCounts::default(),
            control_packets: 0,
            send_sequences: sc.control.packet_inputs == ftc_params::PacketInputs::Sequence,
        }
    }

    /// The next step to run.
    pub fn step_index(&self) -> u64 {
        self.k
    }

    pub fn triggers(&self) -> &[Trigger<D>] {
        &self.triggers
    }

    /// Phase 1 of step k: the relay hands the packets and control
    /// sequences due at k to the controllers and agents.
    fn deliver(&mut self, k: u64) {
        let ring = self.ring;
        let Handover { sensor, actuator } = self.network.hand_over(k);
        for a in sensor {
            let slot = &self.packet_ring[a.from][(a.stamp % ring) as usize];
            debug_assert_eq!(slot.stamp, a.stamp);
            let r = self.controllers[a.to - 1].receive(
                k,
                PacketRef {
                    agent: a.from,
                    stamp: a.stamp,
                    x_hat: &slot.x_hat,
                    f_a_hat: &slot.f_a_hat,
                    u: &slot.u,
                    sequence: slot
                        .seq
                        .as_ref()
                        .map(|(stamp, u)| HeldSequence { stamp: *stamp, u }),
                },
            );
            count_receive(&mut self.sensor_arrivals, r);
        }
        for a in actuator {
            let slot = &self.control_ring[a.to - 1][(a.stamp % ring) as usize];
            debug_assert_eq!(slot.stamp, a.stamp);
            let r = self.comps[a.to].offer(k, a.stamp, &slot.seq);
            count_offer(&mut self.actuator_arrivals, r);
        }
    }

    /// Runs one step of the whole system.
    pub fn step<R: Recorder>(&mut self, rec: &mut R) {
        let k = self.k;
        // 1. The relay delivers what is due at k.
        self.deliver(k);
        let model = &self.model;
        let ring = self.ring;
        // The leader's x(k), for the tracking errors after it has advanced.
        self.x_leader.copy_from(&self.plants[0].x);
        // Phases 2-5 for each agent in turn. Within a step nothing one agent
        // does reaches another (every packet sent at k is due at k + 1 or
        // later, and each link has its own random stream), so this is the
        // order of docs/model.md's phases, agent by agent, with better locality.
        let dm = self.dims;
        for i in 0..self.n_agents {
            // 2. The agent chooses u(k) and emits y(k).
            if i == 0 {
                self.us[0].fill(0.0);
            } else {
                self.comps[i].control(k, &mut self.us[i]);
            }
            self.plants[i].output(model, k);
            // 3. Its observer estimates step k, runs the trigger, sends.
            let est = self.observers[i].step(model, &self.plants[i].y, &self.us[i]);
            let st = self.triggers[i].step(model, k, est, &self.us[i]);
            if st.stall_started {
                rec.stall(k, i, st.silent_steps, st.err_norm);
            }
            if st.fired {
                let slot = &mut self.packet_ring[i][(k % ring) as usize];
                slot.stamp = k;
                slot.x_hat.copy_from(&est.x_hat);
                slot.f_a_hat.copy_from(&est.f_a_hat);
                slot.u.copy_from(&self.us[i]);
                if self.send_sequences {
                    fill_sequence(&mut slot.seq, self.comps[i].sequence(), dm.m);
                }
                self.network.send_packet(i, k, &(), |link, fate| {
                    rec.packet(&PacketEvent {
                        step: k,
                        channel: Channel::Sensor,
                        from: i,
                        to: link.to,
                        fate,
                    })
                });
            }
            // 4. Its controller reads what has arrived and sends its sequence.
            if i > 0 {
                let c = i - 1;
                if let Some(seq) = self.controllers[c].step(model, k) {
                    let slot = &mut self.control_ring[c][(k % ring) as usize];
                    slot.stamp = k;
                    for (dst, src) in slot.seq.iter_mut().zip(seq) {
                        dst.copy_from(src);
                    }
                    self.control_packets += 1;
                    let fate = self.network.send_sequence(i, k, &());
                    rec.packet(&PacketEvent {
                        step: k,
                        channel: Channel::Actuator,
                        from: i,
                        to: i,
                        fate,
                    });
                }
            }
            // 5. Record, then x(k+1).
            let p = &self.plants[i];
            let row = Row {
                step: k,
                agent: i,
                x: &p.x.as_slice()[..dm.n],
                y: &p.y.as_slice()[..dm.p],
                u: &self.us[i].as_slice()[..dm.m],
                x_hat: &est.x_hat.as_slice()[..dm.n],
                f_a: &p.f_a.as_slice()[..dm.qa],
                f_a_hat: &est.f_a_hat.as_slice()[..dm.qa],
                f_s: &p.f_s.as_slice()[..dm.qs],
                f_s_hat: &est.f_s_hat.as_slice()[..dm.qs],
                triggered: st.fired,
                sigma: st.sigma,
                err_norm: st.err_norm,
            };
            rec.row(&row);
            let track = if i == 0 {
                0.0
            } else {
                p.x.metric_distance(&self.x_leader)
            };
            if let Some(e) = self.watch.observe(&row, track) {
                rec.divergence(&e);
            }
            self.metrics.observe(
                k,
                i,
                track,
                &p.f_a.as_slice()[..dm.qa],
                &p.f_s.as_slice()[..dm.qs],
                &est.f_a_hat.as_slice()[..dm.qa],
                &est.f_s_hat.as_slice()[..dm.qs],
            );
            self.plants[i].advance(model, &self.us[i]);
        }
        self.k += 1;
    }

    /// The summary of the run so far.
    pub fn summary(&self, sc: &Scenario) -> Summary {
        Summary::build(sc, self)
    }
}

/// `slot` := the sequence an agent holds, flat as in a packet (None before any).
fn fill_sequence<D: Dim>(
    slot: &mut Option<(u64, Vec<f64>)>,
    held: Option<(u64, &[Vect<D>])>,
    m: usize,
) where
    DefaultAllocator: Allocator<D>,
{
    match held {
        Some((stamp, seq)) => {
            let mut flat = slot.take().map(|(_, v)| v).unwrap_or_default();
            flat.clear();
            for v in seq {
                flat.extend_from_slice(&v.as_slice()[..m]);
            }
            *slot = Some((stamp, flat));
        }
        None => *slot = None,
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

// Accessors the summary needs.
impl<D: Dim + Copy> Sim<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub(crate) fn trigger_counts(&self) -> Vec<(u64, u64)> {
        self.triggers
            .iter()
            .map(|t| (t.transmissions, t.stalls))
            .collect()
    }
    pub(crate) fn steps_run(&self) -> u64 {
        self.k
    }
}
