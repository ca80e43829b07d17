//! The observer's protocol as a state machine with no I/O:
//! [`ObserverMachine::handle`] takes one input, [`ObserverMachine::poll_output`]
//! gives what to send. It runs step k when its agent's output of step k
//! has arrived, in both modes; in realtime a node that (re)starts mid-run,
//! or an output that never comes, does not block it: it goes on with the
//! oldest step at hand (skip-ahead). It owns the checks on the agent's
//! outputs (lengths, finiteness, far future, stale, duplicate, a replay
//! after a respawn), resume, republish on a stall and the run-time trigger
//! parameters. The ROS node (`node.rs`, feature `node`) only moves messages.

use std::collections::BTreeMap;
use std::sync::Arc;

use ftc_params::machine::{Machine, Steps};
use ftc_params::model::load;
use ftc_params::validate::{self, Reject};
use ftc_params::{Dims, Model, ParamValue, Scenario, TriggerLaw, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use serde::{Deserialize, Serialize};

use crate::{Estimate, Observer, Trigger, TriggerResume, TriggerStatus};

/// What the observer is given.
#[derive(Debug, Clone)]
pub enum ObserverIn {
    Output(OutputRow),
    /// A run-time change of a `trigger.*` parameter (already validated).
    SetParam(String, ParamValue),
    /// The diagnostics period: republish the last step if nothing moved.
    Tick,
    /// The start (the observer has no timer).
    Wakeup,
}

/// ftc_msgs/Estimate and TriggerStatus without their headers.
pub use ftc_params::view::{EstimateRow, TriggerRow};

/// An agent's output of one step (ftc_msgs/AgentOutput without its header).
pub use ftc_params::view::OutputRow;

/// ftc_msgs/TriggerPacket without its header.
pub use ftc_params::view::Packet;

/// What the observer sends, in this order per step: the packet and the
/// step report (the relay's critical path), then estimate and trigger.
#[derive(Debug, Clone, PartialEq)]
pub enum ObserverOut {
    Packet(Packet),
    /// Lockstep: done with `step`, having sent `sent` packets.
    StepDone {
        step: u64,
        sent: u32,
    },
    Estimate(EstimateRow),
    Trigger(TriggerRow),
    Log(log::Level, String),
}

ftc_params::counters! {
    /// The observer's counters, on /diagnostics under these names.
    pub struct ObserverCounters {
        messages_in,
        transmissions,
        skipped_steps,
        replayed_ignored,
        republished,
    }
}

/// What a respawned observer continues from (`-p resume.*`): its last
/// estimate, the output it used, its trigger's sigma and last packet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resume {
    pub step: u64,
    pub x_hat: Vec<f64>,
    pub f_a_hat: Vec<f64>,
    pub f_s_hat: Vec<f64>,
    pub y: Vec<f64>,
    pub u: Vec<f64>,
    pub sigma: f64,
    pub err_norm: f64,
    pub last_fire: u64,
    pub ref_x_hat: Vec<f64>,
    pub ref_f_a_hat: Vec<f64>,
    pub ref_u: Vec<f64>,
    #[serde(default)]
    pub in_stall: bool,
    /// The agent's outputs of the steps after `step`, oldest first, that
    /// the observer runs before any other input.
    #[serde(flatten)]
    pub queued: Queued,
}

/// The agent's outputs of steps `step + 1`, `step + 2`, ... that a
/// respawned observer runs first (`-p resume.queued_*`). With `--group
/// agent` the agent and the observer die together: the agent resumes after
/// its last step the collector has, and the observer, which may have been a
/// step or two behind, would wait for outputs the new agent never sends
/// again (the dead process held them). The launcher hands them over from
/// the collector's rows. One entry per step in every vector but
/// `control_sequence`, which holds the sequences of the steps whose
/// `has_sequence` is true, (tau_bar + 1) * m numbers each.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Queued {
    #[serde(default, rename = "queued_y", skip_serializing_if = "Vec::is_empty")]
    pub y: Vec<f64>,
    #[serde(default, rename = "queued_u", skip_serializing_if = "Vec::is_empty")]
    pub u: Vec<f64>,
    #[serde(
        default,
        rename = "queued_control_stamp",
        skip_serializing_if = "Vec::is_empty"
    )]
    pub control_stamp: Vec<i64>,
    #[serde(
        default,
        rename = "queued_control_index",
        skip_serializing_if = "Vec::is_empty"
    )]
    pub control_index: Vec<i64>,
    #[serde(
        default,
        rename = "queued_has_sequence",
        skip_serializing_if = "Vec::is_empty"
    )]
    pub has_sequence: Vec<bool>,
    #[serde(
        default,
        rename = "queued_control_sequence",
        skip_serializing_if = "Vec::is_empty"
    )]
    pub control_sequence: Vec<f64>,
}

impl Queued {
    /// Steps queued.
    pub fn len(&self) -> usize {
        self.control_stamp.len()
    }

    pub fn is_empty(&self) -> bool {
        self.control_stamp.is_empty()
    }

    /// Appends the output of the next step.
    pub fn push(&mut self, o: &OutputRow) {
        self.y.extend_from_slice(&o.y);
        self.u.extend_from_slice(&o.u);
        self.control_stamp.push(o.control_stamp);
        self.control_index.push(i64::from(o.control_index));
        self.has_sequence.push(!o.control_sequence.is_empty());
        self.control_sequence.extend_from_slice(&o.control_sequence);
    }

    /// The queued outputs as rows of steps `after + 1, ...`, each checked as
    /// an output from the agent would be; an error names what is wrong.
    pub fn rows(&self, after: u64, dims: &Dims, tau_bar: usize) -> Result<Vec<OutputRow>, String> {
        let n = self.len();
        let (p, m, l) = (dims.p, dims.m, (tau_bar + 1) * dims.m);
        let with_seq = self.has_sequence.iter().filter(|b| **b).count();
        if self.y.len() != n * p
            || self.u.len() != n * m
            || self.control_index.len() != n
            || self.has_sequence.len() != n
            || self.control_sequence.len() != with_seq * l
        {
            return Err(format!(
                "resume.queued_*: lengths do not fit {n} steps of y ({p}), u ({m}) and sequences ({l})"
            ));
        }
        let mut seq = self.control_sequence.chunks(l.max(1));
        (0..n)
            .map(|j| {
                let step = after + 1 + j as u64;
                let o = OutputRow {
                    step,
                    y: self.y[j * p..(j + 1) * p].to_vec(),
                    u: self.u[j * m..(j + 1) * m].to_vec(),
                    control_stamp: self.control_stamp[j],
                    control_index: i32::try_from(self.control_index[j]).map_err(|_| {
                        format!(
                            "resume.queued_control_index: {} out of range",
                            self.control_index[j]
                        )
                    })?,
                    control_sequence: if self.has_sequence[j] {
                        seq.next().unwrap_or_default().to_vec()
                    } else {
                        Vec::new()
                    },
                };
                validate::vector(&o.y, p)
                    .and_then(|_| validate::vector(&o.u, m))
                    .and_then(|_| {
                        validate::control_sequence(&o.control_sequence, o.control_stamp, step, l)
                    })
                    .map_err(|r| format!("resume.queued_*: the output of step {step}: {r:?}"))?;
                Ok(o)
            })
            .collect()
    }
}

fn set_number(p: &mut ftc_params::TriggerParams, name: &str, x: f64) {
    match name {
        "trigger.eps" => p.eps = x,
        "trigger.lambda" => p.lambda = x,
        "trigger.mu" => p.mu = x,
        "trigger.h" => p.h = x,
        _ => {}
    }
}

/// The messages of the last step: sent again when the graph stalls.
struct Sent {
    estimate: EstimateRow,
    trigger: TriggerRow,
    packet: Option<Packet>,
    sent: u32,
}

/// One observer's protocol around its core (observer, trigger).
///
/// `repr(C)`, what a step touches first, from a cache line's start:
/// `ftc sim` steps thousands of machines in turn, and what it reads of
/// each should be as few cache lines as can be.
#[repr(C, align(64))]
pub struct ObserverMachine<D: Dim>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    observer: Observer<D>,
    trigger: Trigger<D>,
    /// Shared with every machine of the process (`ftc sim` runs thousands).
    model: Arc<Model<D>>,
    i: usize,
    run: Steps<ObserverOut, Sent>,
    warning: Option<String>,
    counters: ObserverCounters,
    dims: Dims,
    realtime: bool,
    y: Vect<D>,
    u: Vect<D>,
    pending: BTreeMap<u64, OutputRow>,
}

impl<D: Dim + Copy> ObserverMachine<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    /// The observer of agent `i`, from step 0 or after `resume` (whose
    /// queued outputs, if they do not read back as rows, are left out: see
    /// [`ObserverMachine::checked`]).
    pub fn new(
        sc: &Scenario,
        model: impl Into<Arc<Model<D>>>,
        i: usize,
        realtime: bool,
        resume: Option<&Resume>,
    ) -> ObserverMachine<D> {
        let model: Arc<Model<D>> = model.into();
        let queued = resume
            .and_then(|r| r.queued.rows(r.step, &sc.dims, model.tau_bar).ok())
            .unwrap_or_default();
        Self::with_queued(sc, model, i, realtime, resume, queued)
    }

    /// As [`ObserverMachine::new`], but queued outputs of `resume` that do
    /// not read back as rows are an error that names what is wrong (what a
    /// node given `-p resume.queued_*` says).
    pub fn checked(
        sc: &Scenario,
        model: impl Into<Arc<Model<D>>>,
        i: usize,
        realtime: bool,
        resume: Option<&Resume>,
    ) -> Result<ObserverMachine<D>, String> {
        let model: Arc<Model<D>> = model.into();
        let queued = match resume {
            Some(r) => r.queued.rows(r.step, &sc.dims, model.tau_bar)?,
            None => Vec::new(),
        };
        Ok(Self::with_queued(sc, model, i, realtime, resume, queued))
    }

    fn with_queued(
        sc: &Scenario,
        model: Arc<Model<D>>,
        i: usize,
        realtime: bool,
        resume: Option<&Resume>,
        queued: Vec<OutputRow>,
    ) -> ObserverMachine<D> {
        let mut observer = Observer::new(&model, &sc.x_hat0[i], &sc.f_a_hat0[i]);
        let mut trigger = Trigger::new(&model, sc.trigger[i].clone());
        let mut y = model.zeros();
        let mut u = model.zeros();
        // Respawned: continue after the last step the previous process completed.
        if let Some(r) = resume {
            let mut est = observer.estimate().clone();
            load(&mut est.x_hat, &r.x_hat);
            load(&mut est.f_a_hat, &r.f_a_hat);
            load(&mut est.f_s_hat, &r.f_s_hat);
            load(&mut y, &r.y);
            load(&mut u, &r.u);
            observer.resume(&model, &est, &y, &u);
            let (mut xt, mut ft, mut ut) = (model.zeros(), model.zeros(), model.zeros());
            load(&mut xt, &r.ref_x_hat);
            load(&mut ft, &r.ref_f_a_hat);
            load(&mut ut, &r.ref_u);
            let t = TriggerResume {
                k_t: r.last_fire,
                x_hat_t: &xt,
                f_a_hat_t: &ft,
                u_t: &ut,
                s: r.step,
                sigma_s: r.sigma,
                err_s: r.err_norm,
                in_stall: r.in_stall,
            };
            trigger.resume(&model, &t);
        }
        // The agent's outputs the dead process held (`Queued::rows`), run
        // first.
        let pending = queued.into_iter().map(|o| (o.step, o)).collect();
        ObserverMachine {
            dims: sc.dims,
            i,
            realtime,
            observer,
            trigger,
            y,
            u,
            pending,
            run: Steps::new(sc.steps, resume.map(|r| r.step)),
            counters: ObserverCounters::default(),
            warning: None,
            model,
        }
    }

    pub fn next_step(&self) -> u64 {
        self.run.next
    }

    pub fn counters(&self) -> &ObserverCounters {
        &self.counters
    }

    pub fn trigger(&self) -> &Trigger<D> {
        &self.trigger
    }

    fn on_output(&mut self, m: OutputRow) {
        self.counters.messages_in += 1;
        let next = self.run.next;
        let check = validate::vector(&m.y, self.dims.p)
            .and_then(|_| validate::vector(&m.u, self.dims.m))
            .and_then(|_| {
                let len = (self.model.tau_bar + 1) * self.dims.m;
                validate::control_sequence(&m.control_sequence, m.control_stamp, m.step, len)
            })
            .and_then(|_| validate::step(m.step, next))
            .and(validate::refuse(
                m.step < next && !self.run.resumed,
                Reject::Stale,
            ))
            .and(validate::refuse(
                self.pending.contains_key(&m.step),
                Reject::Duplicate,
            ));
        match check {
            // A respawned observer's agent sends its history again.
            Ok(()) if m.step < next => self.counters.replayed_ignored += 1,
            Ok(()) => {
                self.pending.insert(m.step, m);
            }
            Err(r) => self.counters.rejected.count(r),
        }
    }

    /// A run-time `trigger.*` change (validated by the node).
    fn set_param(&mut self, name: &str, v: &ParamValue) {
        let mut p = self.trigger.params();
        match (name, v) {
            ("trigger.law", ParamValue::String(s)) => p.law = TriggerLaw::parse(s).unwrap_or(p.law),
            ("trigger.max_silence", ParamValue::Integer(i)) => p.max_silence = *i as u64,
            ("trigger.stall_steps", ParamValue::Integer(i)) => p.stall_steps = *i as u64,
            (_, ParamValue::Double(x)) => set_number(&mut p, name, *x),
            (_, ParamValue::Integer(i)) => set_number(&mut p, name, *i as f64),
            _ => {}
        }
        self.trigger.set_params(p);
    }

    fn on_tick(&mut self) {
        let resent = self.run.on_tick(|s, out| {
            out.push_back(ObserverOut::Estimate(s.estimate.clone()));
            out.push_back(ObserverOut::Trigger(s.trigger));
            out.extend(s.packet.clone().map(ObserverOut::Packet));
            out.push_back(ObserverOut::StepDone {
                step: s.estimate.step,
                sent: s.sent,
            });
        });
        self.counters.republished += u64::from(resent);
    }

    fn run_due(&mut self) {
        if !self.run.finished() {
            self.counters.skipped_steps += self.run.skip_ahead(&self.pending, self.realtime);
            while let Some(o) = self.pending.remove(&self.run.next) {
                self.step(o);
            }
        }
    }

    /// Estimate and trigger of step k on the agent's output of step k.
    fn step(&mut self, o: OutputRow) {
        load(&mut self.y, &o.y);
        load(&mut self.u, &o.u);
        let (next, i) = (self.run.next, self.i as u32);
        let est = self.observer.step(&self.model, &self.y, &self.u);
        let status = self.trigger.step(&self.model, next, est, &self.u);
        let s = ObserverStep {
            step: next,
            agent: i,
            dims: &self.dims,
            est,
            status,
            u: &self.u,
        };
        let e = s.estimate_row();
        let t = s.trigger_row();
        let packet = status.fired.then(|| {
            let mut p = Packet::default();
            s.fill_packet(&mut p, o.control_stamp, |v| {
                v.extend_from_slice(&o.control_sequence)
            });
            p
        });
        if status.stall_started {
            self.run.out.push_back(ObserverOut::Log(log::Level::Warn, format!(
                "step {next}: no transmission for {} steps while ||e|| = {:.4} > eps: the trigger has stalled",
                status.silent_steps, status.err_norm
            )));
        }
        self.note(next, &status);
        // What the relay waits for first (the step's critical path), then
        // what the collector and the recorder read.
        let sent = u32::from(packet.is_some());
        self.run.done_into(
            || Sent {
                estimate: e.clone(),
                trigger: t,
                packet: packet.clone(),
                sent,
            },
            |last| {
                last.estimate.clone_from(&e);
                last.trigger = t;
                last.packet.clone_from(&packet);
                last.sent = sent;
            },
        );
        if let Some(p) = packet {
            self.run.out.push_back(ObserverOut::Packet(p));
        }
        self.run
            .out
            .push_back(ObserverOut::StepDone { step: next, sent });
        self.run.out.push_back(ObserverOut::Estimate(e));
        self.run.out.push_back(ObserverOut::Trigger(t));
    }

    /// The counters and the warning of a step's trigger decision.
    #[inline(always)]
    fn note(&mut self, next: u64, st: &TriggerStatus) {
        if st.stall_started {
            self.warning = Some(format!(
                "trigger stalled at step {next}: silent {} steps with ||e|| = {:.4}",
                st.silent_steps, st.err_norm
            ));
        } else if st.fired && self.warning.is_some() {
            self.warning = None;
        }
        if st.fired {
            self.counters.transmissions += 1;
        }
    }

    /// `ftc sim`'s in-memory transport, lockstep: runs step `k` of agent
    /// `i` (this machine's) with `model` (the one it was made with) on its
    /// agent's y(k) and u(k) handed over in place (made by the agent
    /// machine in the same process: no checks, the checks are the
    /// transport boundary's); `f` reads its messages in place (what the
    /// node copies into its estimate, trigger status and packet). Nothing
    /// is logged (the stall is in the status).
    ///
    /// The caller keeps the step: a machine driven this way leaves its
    /// own step bookkeeping ([`ObserverMachine::next_step`]) where it
    /// was, and a step reads nothing but the observer and the trigger
    /// (four cache lines at D = 2, five when it fires: `ftc sim` does
    /// this for every agent at every step).
    #[inline(always)]
    pub fn step_direct<R>(
        &mut self,
        k: u64,
        i: u32,
        model: &Model<D>,
        y: &Vect<D>,
        u: &Vect<D>,
        f: impl FnOnce(&ObserverStep<'_, D>) -> R,
    ) -> R {
        debug_assert!(std::ptr::eq(model, &*self.model) && i as usize == self.i);
        let est = self.observer.step(model, y, u);
        let status = self.trigger.step(model, k, est, u);
        let r = f(&ObserverStep {
            step: k,
            agent: i,
            dims: &self.dims,
            est,
            status,
            u,
        });
        self.note(k, &status);
        r
    }
}

/// The messages of one observer step as views of its state (padded to D):
/// what the node copies into ftc_msgs/Estimate, TriggerStatus and
/// TriggerPacket, and what `ftc sim` reads in place.
pub struct ObserverStep<'a, D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    pub step: u64,
    pub agent: u32,
    pub dims: &'a Dims,
    pub est: &'a Estimate<D>,
    pub status: TriggerStatus,
    /// The u(k) the agent applied.
    pub u: &'a Vect<D>,
}

impl<D: Dim> ObserverStep<'_, D>
where
    DefaultAllocator: Allocator<D>,
{
    pub fn estimate_row(&self) -> EstimateRow {
        let (e, d) = (self.est, self.dims);
        EstimateRow {
            step: self.step,
            x_hat: e.x_hat.as_slice()[..d.n].to_vec(),
            f_a_hat: e.f_a_hat.as_slice()[..d.qa].to_vec(),
            f_s_hat: e.f_s_hat.as_slice()[..d.qs].to_vec(),
            residual: e.residual.as_slice()[..d.p].to_vec(),
        }
    }

    pub fn trigger_row(&self) -> TriggerRow {
        let st = &self.status;
        TriggerRow {
            step: self.step,
            fired: st.fired,
            err_norm: st.err_norm,
            threshold: st.threshold,
            sigma: st.sigma,
            silent_steps: st.silent_steps,
            stall: st.stall_started,
        }
    }

    /// The packet of this step (sent when the trigger fired) into `p`,
    /// keeping its buffers: the estimate, the u(k) applied, and the
    /// agent's held sequence (`sequence` appends it, row-major, or nothing)
    /// stamped `control_stamp`.
    #[inline]
    pub fn fill_packet(
        &self,
        p: &mut Packet,
        control_stamp: i64,
        sequence: impl FnOnce(&mut Vec<f64>),
    ) {
        let (e, d) = (self.est, self.dims);
        p.agent = self.agent;
        p.stamp_step = self.step;
        p.x_hat.clear();
        p.x_hat.extend_from_slice(&e.x_hat.as_slice()[..d.n]);
        p.f_a_hat.clear();
        p.f_a_hat.extend_from_slice(&e.f_a_hat.as_slice()[..d.qa]);
        p.u.clear();
        p.u.extend_from_slice(&self.u.as_slice()[..d.m]);
        p.control_sequence.clear();
        sequence(&mut p.control_sequence);
        p.control_stamp = if p.control_sequence.is_empty() {
            -1
        } else {
            control_stamp
        };
    }
}

impl<D: Dim + Copy> Machine for ObserverMachine<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    type Input = ObserverIn;
    type Output = ObserverOut;

    fn handle(&mut self, input: ObserverIn, _now_ns: u64) {
        match input {
            ObserverIn::Output(o) => self.on_output(o),
            ObserverIn::SetParam(name, v) => self.set_param(&name, &v),
            ObserverIn::Tick => self.on_tick(),
            ObserverIn::Wakeup => {}
        }
        self.run_due();
    }

    ftc_params::steps_machine!(
        run = run,
        counters = counters,
        wakeup = ObserverIn::Wakeup,
        tick = ObserverIn::Tick
    );

    /// The trigger's stall, while it lasts.
    fn warning(&self) -> Option<&str> {
        self.warning.as_deref()
    }
}

#[cfg(test)]
mod tests {
    //! The protocol with a virtual clock, no DDS.
    use super::*;
    use nalgebra::Const;

    #[test]
    fn a_direct_step_reads_the_first_five_cache_lines() {
        // What step_direct reads (`repr(C, align(64))`): the observer and
        // the trigger.
        type M = ObserverMachine<Const<2>>;
        let end = std::mem::offset_of!(M, trigger) + std::mem::size_of::<Trigger<Const<2>>>();
        assert!(end <= 5 * 64, "{end}");
    }

    /// What a step of the trigger reads ends before sigma(0) and the
    /// counters a firing writes: with the observer before it, four lines.
    #[test]
    fn a_direct_step_without_a_firing_reads_the_first_four_cache_lines() {
        type M = ObserverMachine<Const<2>>;
        type T = Trigger<Const<2>>;
        let hot = std::mem::offset_of!(M, trigger) + std::mem::offset_of!(T, sigma0);
        assert!(hot <= 4 * 64, "{hot}");
        for cold in [
            std::mem::offset_of!(T, transmissions),
            std::mem::offset_of!(T, stalls),
        ] {
            assert!(cold >= std::mem::offset_of!(T, sigma0), "{cold}");
        }
    }

    fn scenario() -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
        Scenario::load(&path, &Default::default()).unwrap()
    }

    fn observer(realtime: bool, resume: Option<&Resume>) -> ObserverMachine<Const<2>> {
        let sc = scenario();
        ObserverMachine::new(&sc, Model::new(&sc, Const::<2>), 1, realtime, resume)
    }

    fn output(step: u64) -> ObserverIn {
        ObserverIn::Output(OutputRow {
            step,
            y: vec![0.1 * step as f64, 0.2],
            u: vec![0.0],
            ..OutputRow::default()
        })
    }

    fn sent(o: &mut ObserverMachine<Const<2>>) -> Vec<ObserverOut> {
        std::iter::from_fn(|| o.poll_output()).collect()
    }

    fn estimate_steps(v: &[ObserverOut]) -> Vec<u64> {
        v.iter()
            .filter_map(|o| match o {
                ObserverOut::Estimate(e) => Some(e.step),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_step_sends_packet_and_report_first() {
        let mut o = observer(false, None);
        o.handle(output(0), 0);
        let v = sent(&mut o);
        // The first step always fires.
        assert!(matches!(&v[0], ObserverOut::Packet(p) if p.stamp_step == 0 && p.agent == 1));
        assert_eq!(v[1], ObserverOut::StepDone { step: 0, sent: 1 });
        assert!(matches!(&v[2], ObserverOut::Estimate(e) if e.step == 0));
        assert!(matches!(&v[3], ObserverOut::Trigger(t) if t.fired));
        assert_eq!(v.len(), 4);
        assert_eq!(o.counters().transmissions, 1);
    }

    #[test]
    fn out_of_order_duplicate_stale_and_far_future() {
        let mut o = observer(false, None);
        o.handle(output(2), 0);
        o.handle(output(1), 0);
        o.handle(output(2), 0); // pending already
        o.handle(output(validate::FUTURE_WINDOW), 0);
        o.handle(
            ObserverIn::Output(OutputRow {
                step: 0,
                y: vec![0.0],
                u: vec![0.0],
                ..OutputRow::default()
            }),
            0,
        );
        assert_eq!(estimate_steps(&sent(&mut o)), Vec::<u64>::new());
        o.handle(output(0), 0);
        assert_eq!(estimate_steps(&sent(&mut o)), [0, 1, 2]);
        o.handle(output(1), 0); // done already
        let r = &o.counters().rejected;
        assert_eq!(
            [
                r.of(Reject::Duplicate),
                r.of(Reject::FromFuture),
                r.of(Reject::WrongLength),
                r.of(Reject::Stale)
            ],
            [1, 1, 1, 1]
        );
        assert_eq!(o.counters().messages_in, 7);
    }

    #[test]
    fn resume_continues_exactly_and_ignores_the_replay() {
        // A run from step 0 ...
        let mut a = observer(false, None);
        for k in 0..6 {
            a.handle(output(k), 0);
        }
        let full = sent(&mut a);
        let rows = |v: &[ObserverOut], k: u64| -> (EstimateRow, TriggerRow) {
            let e = v.iter().find_map(|o| match o {
                ObserverOut::Estimate(e) if e.step == k => Some(e.clone()),
                _ => None,
            });
            let t = v.iter().find_map(|o| match o {
                ObserverOut::Trigger(t) if t.step == k => Some(*t),
                _ => None,
            });
            (e.unwrap(), t.unwrap())
        };
        // ... and one respawned after step 3 (the launcher's resume state).
        let (e3, t3) = rows(&full, 3);
        let kt = (0..=3).rev().find(|&k| rows(&full, k).1.fired).unwrap();
        let (et, _) = rows(&full, kt);
        let r = Resume {
            step: 3,
            x_hat: e3.x_hat,
            f_a_hat: e3.f_a_hat,
            f_s_hat: e3.f_s_hat,
            y: vec![0.1 * 3.0, 0.2], // output(3)
            u: vec![0.0],
            sigma: t3.sigma,
            err_norm: t3.err_norm,
            last_fire: kt,
            ref_x_hat: et.x_hat,
            ref_f_a_hat: et.f_a_hat,
            ref_u: vec![0.0],
            in_stall: false,
            queued: Queued::default(),
        };
        let mut b = observer(false, Some(&r));
        assert_eq!(b.next_step(), 4);
        b.handle(output(2), 0); // the agent's history again
        assert_eq!(b.counters().replayed_ignored, 1);
        assert_eq!(b.counters().rejected.total(), 0);
        b.handle(output(4), 0);
        b.handle(output(5), 0);
        let resumed = sent(&mut b);
        for k in 4..6 {
            assert_eq!(rows(&resumed, k), rows(&full, k), "step {k}");
        }
    }

    #[test]
    fn queued_outputs_read_back_as_rows_and_bad_lengths_are_named() {
        let sc = scenario();
        let tau = sc.network.tau_bar as usize;
        let l = (tau + 1) * sc.dims.m;
        let rows = [
            OutputRow {
                step: 8,
                y: vec![0.5, -0.25],
                u: vec![1.5],
                control_stamp: -1,
                control_index: -1,
                control_sequence: vec![],
            },
            OutputRow {
                step: 9,
                y: vec![0.75, 0.125],
                u: vec![-2.0],
                control_stamp: 7,
                control_index: 2,
                control_sequence: (0..l).map(|j| j as f64 * 0.5).collect(),
            },
        ];
        let mut q = Queued::default();
        for r in &rows {
            q.push(r);
        }
        assert_eq!(q.len(), 2);
        assert_eq!(q.rows(7, &sc.dims, tau).unwrap(), rows);
        let mut short = q.clone();
        short.y.pop();
        let e = short.rows(7, &sc.dims, tau).unwrap_err();
        assert!(e.contains("lengths do not fit 2 steps"), "{e}");
        let mut nan = q.clone();
        nan.u[1] = f64::NAN;
        let e = nan.rows(7, &sc.dims, tau).unwrap_err();
        assert!(e.contains("step 9") && e.contains("NotFinite"), "{e}");
        // A sequence stamped after its step.
        let mut late = q;
        late.control_stamp[1] = 10;
        assert!(late.rows(7, &sc.dims, tau).is_err());
    }

    #[test]
    fn realtime_skips_ahead_to_the_oldest_output_at_hand() {
        let mut o = observer(true, None);
        o.handle(output(5), 0);
        assert_eq!(estimate_steps(&sent(&mut o)), [5]);
        assert_eq!(o.counters().skipped_steps, 5);
        // Lockstep waits instead.
        let mut l = observer(false, None);
        l.handle(output(5), 0);
        assert_eq!(estimate_steps(&sent(&mut l)), Vec::<u64>::new());
    }

    #[test]
    fn a_stalled_step_is_republished_with_its_report() {
        let mut o = observer(false, None);
        o.handle(output(0), 0);
        let _ = sent(&mut o);
        o.handle(ObserverIn::Tick, 0);
        assert!(sent(&mut o).is_empty());
        o.handle(ObserverIn::Tick, 0);
        let v = sent(&mut o);
        assert!(matches!(&v[0], ObserverOut::Estimate(e) if e.step == 0));
        assert!(matches!(&v[1], ObserverOut::Trigger(_)));
        assert!(matches!(&v[2], ObserverOut::Packet(_)));
        assert_eq!(v[3], ObserverOut::StepDone { step: 0, sent: 1 });
        assert_eq!(o.counters().republished, 1);
    }

    #[test]
    fn run_time_trigger_parameters() {
        let mut o = observer(false, None);
        o.handle(
            ObserverIn::SetParam("trigger.eps".into(), ParamValue::Integer(2)),
            0,
        );
        o.handle(
            ObserverIn::SetParam("trigger.law".into(), ParamValue::String("periodic".into())),
            0,
        );
        o.handle(
            ObserverIn::SetParam("trigger.max_silence".into(), ParamValue::Integer(7)),
            0,
        );
        let p = &o.trigger().params();
        assert_eq!(
            (p.eps, p.law, p.max_silence),
            (2.0, TriggerLaw::Periodic, 7)
        );
    }
}
