//! The controller's protocol as a state machine with no I/O:
//! [`ControllerMachine::handle`] takes one input,
//! [`ControllerMachine::poll_output`] gives what to send. It runs step k
//! when the relay's delivery of step k has arrived, in both modes (in
//! realtime it skips ahead to the oldest delivery at hand). It owns the
//! checks on deliveries (receiver, each packet's sender, lengths,
//! finiteness and stamp, far future, stale, duplicate), resume (the
//! relay's history rebuilds the held packets) and republish on a stall.
//! The ROS node (`node.rs`, feature `node`) only moves messages.

use std::collections::BTreeMap;
use std::sync::Arc;

use ftc_params::machine::{Machine, Steps};
use ftc_params::validate::{self, Reject};
use ftc_params::{model::load, Dims, Model, Scenario, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use serde::{Deserialize, Serialize};

use crate::{Controller, HeldSequence, PacketRef, Receive};

/// A trigger packet as the controller reads it (the node's message type,
/// or [`Packet`] in `ftc sim` and the tests): no copy between the
/// transport and the machine.
pub use ftc_params::view::{Packet, PacketView};

/// The packets the relay hands over to controller `receiver` at `step`.
#[derive(Debug, Clone, Default)]
pub struct Delivery<P> {
    pub step: u64,
    pub receiver: u32,
    pub packets: Vec<P>,
    /// The run token the sender wrote (`PacketDelivery.run_token`; 0: none).
    pub token: u64,
}

/// What the controller is given.
#[derive(Debug, Clone)]
pub enum ControllerIn<P> {
    Delivery(Delivery<P>),
    /// The diagnostics period: republish the last step if nothing moved.
    Tick,
    /// The start (the controller has no timer).
    Wakeup,
}

/// A control sequence (ftc_msgs/ControlSequence without its header).
pub use ftc_params::view::Sequence as SequenceOut;

/// What the controller sends, in this order per step.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerOut {
    Sequence(SequenceOut),
    /// Lockstep: done with `step`, having sent `sent` sequences.
    StepDone {
        step: u64,
        sent: u32,
    },
}

ftc_params::counters! {
    /// The controller's counters, on /diagnostics under these names.
    pub struct ControllerCounters {
        sequences,
        messages_in,
        arrivals_accepted,
        arrivals_stale,
        arrivals_duplicate,
        arrivals_refused,
        skipped_steps,
        replayed,
        republished,
    }
}

/// What a respawned controller continues after (`-p resume.step`): the
/// last step the relay closed; the relay's delivery history, replayed,
/// rebuilds the held packets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Resume {
    pub step: u64,
}

/// What is wrong with a packet delivered for step `step`, if anything: a
/// sender this controller does not use, wrong lengths, a number that is
/// not finite, a stamp far ahead.
pub fn packet_fault<P: PacketView>(
    p: &P,
    sources: &[usize],
    dims: &Dims,
    tau_bar: usize,
    step: u64,
) -> Option<Reject> {
    if !sources.contains(&(p.agent() as usize)) {
        return Some(Reject::UnknownAgent);
    }
    validate::vector(p.x_hat(), dims.n)
        .and_then(|_| validate::vector(p.f_a_hat(), dims.qa))
        .and_then(|_| validate::vector(p.u(), dims.m))
        .and_then(|_| validate::step(p.stamp_step(), step.saturating_add(1)))
        .and_then(|_| {
            validate::control_sequence(
                p.control_sequence(),
                p.control_stamp(),
                p.stamp_step(),
                (tau_bar + 1) * dims.m,
            )
        })
        .err()
}

/// One controller's protocol around its core.
///
/// `repr(C)`, what a step touches first, from a cache line's start:
/// `ftc sim` steps thousands of machines in turn, and what it reads of
/// each should be as few cache lines as can be.
#[repr(C, align(64))]
pub struct ControllerMachine<D: Dim, P>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    ctl: Controller<D>,
    /// Shared with every machine of the process (`ftc sim` runs thousands).
    model: Arc<Model<D>>,
    /// `sequences` first: the one counter a step of `ftc sim` writes,
    /// in the cache line of the model.
    counters: ControllerCounters,
    /// Sent again if the graph stalls: the sequence, if any, and the report.
    run: Steps<ControllerOut, (Option<SequenceOut>, ControllerOut)>,
    dims: Dims,
    i: usize,
    realtime: bool,
    sources: Vec<usize>,
    bufs: (Vect<D>, Vect<D>, Vect<D>),
    pending: BTreeMap<u64, Delivery<P>>,
    /// The run token a delivery must carry (`-p run_token`: only the
    /// launcher's relay has it); None: any sender.
    run_token: Option<u64>,
}

impl<D: Dim + Copy, P: PacketView> ControllerMachine<D, P>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    /// The controller of follower `i`, from step 0 or after `resume`.
    pub fn new(
        sc: &Scenario,
        model: impl Into<Arc<Model<D>>>,
        i: usize,
        realtime: bool,
        resume: Option<&Resume>,
    ) -> ControllerMachine<D, P> {
        let model: Arc<Model<D>> = model.into();
        let ctl = Controller::new(sc, &model, i);
        ControllerMachine {
            sources: ctl.source_agents().collect(),
            bufs: (model.zeros(), model.zeros(), model.zeros()),
            ctl,
            dims: sc.dims,
            i,
            realtime,
            pending: BTreeMap::new(),
            run_token: None,
            run: Steps::new(sc.steps, resume.map(|r| r.step)),
            counters: ControllerCounters::default(),
            model,
        }
    }

    /// Accept deliveries only with this run token (`-p run_token:=T`, the
    /// relay's): any other is refused as `wrong_sender`. None: any.
    pub fn with_run_token(mut self, token: Option<u64>) -> Self {
        self.run_token = token;
        self
    }

    pub fn next_step(&self) -> u64 {
        self.run.next
    }

    pub fn counters(&self) -> &ControllerCounters {
        &self.counters
    }

    fn on_delivery(&mut self, d: Delivery<P>) {
        self.counters.messages_in += 1;
        let next = self.run.next;
        // A delivery with one malformed packet is refused as a whole (the
        // relay never sends one), so it cannot take the place of the
        // relay's delivery of that step.
        let bad_packet = d
            .packets
            .iter()
            .find_map(|p| packet_fault(p, &self.sources, &self.dims, self.model.tau_bar, d.step));
        // Not from this run's relay: checked after the shape and the step,
        // so that a malformed message keeps its own reason.
        let foreign = self.run_token.is_some_and(|t| t != d.token);
        let refused = if d.receiver as usize != self.i {
            Some(Reject::WrongReceiver)
        } else if let Some(r) = bad_packet {
            Some(r)
        } else if d.step < next && self.run.resumed && foreign {
            Some(Reject::WrongSender)
        } else if d.step < next && self.run.resumed {
            // History from before a respawn: rebuild the held packets only.
            self.absorb(&d, d.step);
            self.ctl.clear_fresh();
            self.counters.replayed += 1;
            None
        } else if d.step < next {
            log::debug!("delivery of step {} refused as stale (next {next})", d.step);
            Some(Reject::Stale)
        } else if let Err(r) = validate::step(d.step, next) {
            Some(r)
        } else if foreign {
            Some(Reject::WrongSender)
        } else if let std::collections::btree_map::Entry::Vacant(e) = self.pending.entry(d.step) {
            e.insert(d);
            None
        } else {
            log::debug!(
                "delivery of step {} refused as duplicate (next {next})",
                d.step
            );
            Some(Reject::Duplicate)
        };
        if let Some(r) = refused {
            self.counters.rejected.count(r);
        }
    }

    fn on_tick(&mut self) {
        let resent = self.run.on_tick(|(c, done), out| {
            out.extend(c.clone().map(ControllerOut::Sequence));
            out.push_back(done.clone());
        });
        self.counters.republished += u64::from(resent);
    }

    fn run_due(&mut self) {
        if !self.run.finished() {
            self.counters.skipped_steps += self.run.skip_ahead(&self.pending, self.realtime);
            while let Some(del) = self.pending.remove(&self.run.next) {
                self.step(&del);
            }
        }
    }

    fn step(&mut self, del: &Delivery<P>) {
        let next = self.run.next;
        self.absorb(del, next);
        let mut sent = 0;
        let mut last = None;
        let mut s = SequenceOut::default();
        if self.compute(&mut s) {
            self.run.out.push_back(ControllerOut::Sequence(s.clone()));
            last = Some(s);
            sent = 1;
        }
        let done = ControllerOut::StepDone { step: next, sent };
        self.run.out.push_back(done.clone());
        log::trace!("step {next} done, sent {sent}");
        self.run.done((last, done));
    }

    /// The control law at step `run.next`: true if it computed a sequence,
    /// written into `out` (keeping its buffer).
    #[inline]
    fn compute(&mut self, out: &mut SequenceOut) -> bool {
        let next = self.run.next;
        let Some(seq) = self.ctl.step(&self.model, next) else {
            return false;
        };
        let m = self.dims.m;
        out.agent = self.i as u32;
        out.generation_step = next;
        out.horizon = self.model.tau_bar as u32;
        out.m = m as u32;
        out.u.clear();
        for v in seq {
            out.u.extend_from_slice(&v.as_slice()[..m]);
        }
        self.counters.sequences += 1;
        true
    }

    /// `ftc sim`'s in-memory transport, lockstep: the relay's delivery of
    /// step k hands over the packet `p` in place, padded to D (made by an
    /// observer machine in the same process: no checks, the checks are
    /// the transport boundary's).
    #[inline]
    pub fn deliver_direct(&mut self, k: u64, p: PacketRef<'_, D>) {
        let r = self.ctl.receive(k, p);
        self.count(r);
    }

    /// `ftc sim`'s in-memory transport, lockstep: runs step `k`; true if
    /// it sent a sequence, copied into `out` (tau_bar + 1 controls padded
    /// to D).
    ///
    /// The caller keeps the step: a machine driven this way leaves its
    /// own step bookkeeping ([`ControllerMachine::next_step`]) where it
    /// was, and a step reads nothing but the controller, the model and
    /// the `sequences` counter (four cache lines at D = 2).
    ///
    /// Only a packet handed over since the last call can make it send: a
    /// call with no [`ControllerMachine::deliver_direct`] since the last
    /// one returns false and changes nothing, so `ftc sim` skips those
    /// (most steps, most followers) without reading the controller.
    #[inline(always)]
    pub fn step_direct(&mut self, k: u64, out: &mut [Vect<D>]) -> bool {
        let sent = match self.ctl.step(&self.model, k) {
            Some(seq) => {
                for (dst, src) in out.iter_mut().zip(seq) {
                    dst.copy_from(src);
                }
                self.counters.sequences += 1;
                true
            }
            None => false,
        };
        sent
    }

    /// Hands every packet of a delivery to the core, as of step `now`.
    fn absorb(&mut self, del: &Delivery<P>, now: u64) {
        // Every packet here passed `packet_fault` on arrival.
        for p in &del.packets {
            self.absorb_one(p, now);
        }
    }

    /// Hands one packet to the core, as of step `now`.
    #[inline]
    fn absorb_one(&mut self, p: &P, now: u64) {
        load(&mut self.bufs.0, p.x_hat());
        load(&mut self.bufs.1, p.f_a_hat());
        load(&mut self.bufs.2, p.u());
        let r = self.ctl.receive(
            now,
            PacketRef {
                agent: p.agent() as usize,
                stamp: p.stamp_step(),
                x_hat: &self.bufs.0,
                f_a_hat: &self.bufs.1,
                u: &self.bufs.2,
                sequence: (!p.control_sequence().is_empty()).then(|| HeldSequence {
                    stamp: p.control_stamp() as u64,
                    u: p.control_sequence(),
                }),
            },
        );
        self.count(r);
    }

    #[inline(always)]
    fn count(&mut self, r: Receive) {
        match r {
            Receive::Accepted => self.counters.arrivals_accepted += 1,
            Receive::Stale => self.counters.arrivals_stale += 1,
            Receive::Duplicate => self.counters.arrivals_duplicate += 1,
            Receive::UnknownSource | Receive::FromFuture => {
                self.counters.arrivals_refused += 1;
                self.counters.rejected.count(Reject::FromFuture);
            }
            Receive::BadSequence => {
                self.counters.arrivals_refused += 1;
                self.counters.rejected.count(Reject::BadField);
            }
        }
    }
}

impl<D: Dim + Copy, P: PacketView> Machine for ControllerMachine<D, P>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    type Input = ControllerIn<P>;
    type Output = ControllerOut;

    fn handle(&mut self, input: ControllerIn<P>, _now_ns: u64) {
        match input {
            ControllerIn::Delivery(d) => self.on_delivery(d),
            ControllerIn::Tick => self.on_tick(),
            ControllerIn::Wakeup => {}
        }
        self.run_due();
    }

    ftc_params::steps_machine!(
        run = run,
        counters = counters,
        wakeup = ControllerIn::Wakeup,
        tick = ControllerIn::Tick
    );
}

#[cfg(test)]
mod tests {
    //! The protocol with a virtual clock, no DDS.
    use super::*;
    use nalgebra::Const;

    #[test]
    fn a_direct_step_reads_the_first_four_cache_lines() {
        // What step_direct reads (`repr(C, align(64))`): the controller,
        // the model and the sequences counter.
        type M = ControllerMachine<Const<2>, Packet>;
        let end =
            std::mem::offset_of!(M, counters) + std::mem::offset_of!(ControllerCounters, sequences);
        assert!(end + 8 <= 4 * 64, "{end}");
    }

    /// What `ftc sim` relies on to skip a step: without a packet handed
    /// over since the last direct step, a direct step sends nothing and
    /// changes nothing; a packet that leaves the controller not ready
    /// (not every source known) sends nothing either, until the packet
    /// that completes its sources.
    #[test]
    fn a_direct_step_sends_only_after_a_packet_was_handed_over() {
        let src = sources();
        let mut c = controller(false, None);
        let n = c.ctl.sequence().len();
        let mut out = vec![nalgebra::Vector2::zeros(); n];
        let x = nalgebra::Vector2::new(1.0, 0.5);
        let z = nalgebra::Vector2::zeros();
        let pkt = |agent: usize, stamp: u64| PacketRef {
            agent,
            stamp,
            x_hat: &x,
            f_a_hat: &z,
            u: &z,
            sequence: None,
        };
        let mut sent = Vec::new();
        for k in 0..12u64 {
            // Source j's first packet at step 2 j + 1: ready once all are in.
            for (j, &a) in src.iter().enumerate() {
                if k == 2 * j as u64 + 1 || k == 10 && j == 0 {
                    c.deliver_direct(k, pkt(a as usize, k - 1));
                }
            }
            let before = c.counters.sequences;
            let s = c.step_direct(k, &mut out);
            assert_eq!(c.counters.sequences, before + s as u64);
            if s {
                sent.push(k);
            }
            // Again at the same step, nothing handed over: nothing sent.
            let again = c.step_direct(k, &mut out);
            assert!(!again, "step {k}");
        }
        let ready_at = 2 * (src.len() as u64 - 1) + 1;
        assert_eq!(sent, vec![ready_at, 10], "sources {src:?}");
    }

    fn scenario() -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
        Scenario::load(&path, &Default::default()).unwrap()
    }

    fn controller(realtime: bool, resume: Option<&Resume>) -> ControllerMachine<Const<2>, Packet> {
        let sc = scenario();
        ControllerMachine::new(&sc, Model::new(&sc, Const::<2>), 1, realtime, resume)
    }

    fn packet(agent: u32, stamp: u64) -> Packet {
        Packet {
            agent,
            stamp_step: stamp,
            x_hat: vec![1.0, 0.5],
            f_a_hat: vec![0.0],
            u: vec![0.0],
            ..Packet::default()
        }
    }

    fn delivery(step: u64, receiver: u32, packets: Vec<Packet>) -> ControllerIn<Packet> {
        ControllerIn::Delivery(Delivery {
            step,
            receiver,
            packets,
            token: 0,
        })
    }

    fn done_steps(c: &mut ControllerMachine<Const<2>, Packet>) -> Vec<u64> {
        std::iter::from_fn(|| c.poll_output())
            .filter_map(|o| match o {
                ControllerOut::StepDone { step, .. } => Some(step),
                _ => None,
            })
            .collect()
    }

    /// A follower's sources: the agents whose packets it uses.
    fn sources() -> Vec<u32> {
        let c = controller(false, None);
        c.sources.iter().map(|&a| a as u32).collect()
    }

    #[test]
    fn lockstep_in_step_order_with_refusals() {
        let src = sources();
        let stranger = (0..6).find(|a| !src.contains(a)).unwrap();
        let mut c = controller(false, None);
        // A packet stamped k arrives at k + 1 at the earliest.
        c.handle(delivery(1, 1, vec![packet(src[0], 0)]), 0);
        c.handle(delivery(1, 1, vec![]), 0); // duplicate of a pending step
        c.handle(delivery(0, 2, vec![]), 0);
        c.handle(delivery(0, 1, vec![packet(stranger, 0)]), 0);
        let mut nan = packet(src[0], 0);
        nan.x_hat[0] = f64::NAN;
        c.handle(delivery(0, 1, vec![nan]), 0);
        c.handle(delivery(validate::FUTURE_WINDOW, 1, vec![]), 0);
        assert_eq!(done_steps(&mut c), Vec::<u64>::new());
        c.handle(delivery(0, 1, vec![]), 0);
        assert_eq!(done_steps(&mut c), [0, 1]);
        c.handle(delivery(0, 1, vec![]), 0); // done already
        let r = &c.counters().rejected;
        assert_eq!(
            [
                r.of(Reject::Duplicate),
                r.of(Reject::WrongReceiver),
                r.of(Reject::UnknownAgent),
                r.of(Reject::NotFinite),
                r.of(Reject::FromFuture),
                r.of(Reject::Stale)
            ],
            [1, 1, 1, 1, 1, 1]
        );
        assert_eq!(c.counters().arrivals_accepted, 1);
    }

    #[test]
    fn resume_rebuilds_held_packets_from_the_relays_history() {
        let src = sources();
        let mut c = controller(false, Some(&Resume { step: 4 }));
        assert_eq!(c.next_step(), 5);
        c.handle(delivery(3, 1, vec![packet(src[0], 2)]), 0);
        assert_eq!(c.counters().replayed, 1);
        assert_eq!(c.counters().rejected.total(), 0);
        assert_eq!(c.ctl.held_stamp(src[0] as usize), Some(2));
        assert_eq!(done_steps(&mut c), Vec::<u64>::new());
        c.handle(delivery(5, 1, vec![]), 0);
        assert_eq!(done_steps(&mut c), [5]);
    }

    #[test]
    fn realtime_skips_ahead() {
        let mut c = controller(true, None);
        c.handle(delivery(3, 1, vec![]), 0);
        assert_eq!(done_steps(&mut c), [3]);
        assert_eq!(c.counters().skipped_steps, 3);
    }

    #[test]
    fn a_stalled_step_is_republished() {
        let src = sources();
        let mut c = controller(false, None);
        let all: Vec<Packet> = src.iter().map(|&a| packet(a, 0)).collect();
        c.handle(delivery(0, 1, vec![]), 0);
        let _ = done_steps(&mut c);
        c.handle(delivery(1, 1, all), 0);
        let first: Vec<ControllerOut> = std::iter::from_fn(|| c.poll_output()).collect();
        c.handle(ControllerIn::Tick, 0);
        assert_eq!(c.poll_output(), None);
        c.handle(ControllerIn::Tick, 0);
        let again: Vec<ControllerOut> = std::iter::from_fn(|| c.poll_output()).collect();
        assert_eq!(again, first);
        assert!(matches!(&again[0], ControllerOut::Sequence(s) if s.generation_step == 1));
        assert_eq!(c.counters().republished, 1);
    }

    /// A copy (the relay's republish after a stall) of the delivery taken
    /// last is a repeat, not a rejection; a copy refused for another reason,
    /// or a different stale delivery, keeps its reason.
    #[test]
    fn a_copy_of_a_taken_delivery_is_a_repeat_and_nothing_else_is() {
        let src = sources();
        let mut c = controller(false, None);
        c.handle(delivery(0, 1, vec![]), 0);
        let all: Vec<Packet> = src.iter().map(|&a| packet(a, 0)).collect();
        c.handle(delivery(1, 1, all.clone()), 0);
        assert_eq!(done_steps(&mut c), [0, 1]);
        c.handle_copy(delivery(1, 1, all.clone()), 0);
        c.handle_copy(delivery(1, 1, all), 0);
        assert_eq!(c.refusals(), 0);
        let r = c.counters().rejected;
        assert_eq!((r.repeats(), r.total()), (2, 0));
        // Not a copy: a stale delivery from elsewhere stays stale.
        c.handle(delivery(1, 1, vec![]), 0);
        c.handle_copy(delivery(1, 2, vec![]), 0);
        let r = c.counters().rejected;
        assert_eq!(r.of(Reject::Stale), 1);
        assert_eq!(r.of(Reject::WrongReceiver), 1);
        assert_eq!((r.repeats(), r.total(), c.refusals()), (2, 2, 2));
        let mut keys = Vec::new();
        c.for_each_counter(&mut |k, v| keys.push((k, v)));
        assert!(keys.contains(&("repeats", 2)), "{keys:?}");
        assert!(keys.contains(&("rejected", 2)), "{keys:?}");
    }

    /// `d` with the run token `token`.
    fn signed(d: ControllerIn<Packet>, token: u64) -> ControllerIn<Packet> {
        match d {
            ControllerIn::Delivery(mut x) => {
                x.token = token;
                ControllerIn::Delivery(x)
            }
            other => other,
        }
    }

    #[test]
    fn with_a_run_token_only_the_relays_deliveries_are_used() {
        const T: u64 = 77;
        let src = sources();
        // Without a token a well-formed forgery takes the step's slot.
        let mut open = controller(false, None);
        open.handle(delivery(0, 1, vec![]), 0);
        assert_eq!(done_steps(&mut open), [0]);
        let mut c = controller(false, None).with_run_token(Some(T));
        c.handle(delivery(0, 1, vec![]), 0);
        c.handle(signed(delivery(0, 1, vec![]), T + 1), 0);
        assert_eq!(done_steps(&mut c), Vec::<u64>::new());
        let mut nan = packet(src[0], 0);
        nan.x_hat[0] = f64::NAN;
        c.handle(delivery(0, 1, vec![nan]), 0);
        c.handle(signed(delivery(0, 1, vec![]), T), 0);
        assert_eq!(done_steps(&mut c), [0]);
        let r = c.counters().rejected;
        assert_eq!(
            (
                r.of(Reject::WrongSender),
                r.of(Reject::NotFinite),
                r.total()
            ),
            (2, 1, 3)
        );
        // Resumed: the relay's history rebuilds the held packets, a
        // forged history does not.
        let mut c = controller(false, Some(&Resume { step: 4 })).with_run_token(Some(T));
        c.handle(delivery(3, 1, vec![packet(src[0], 2)]), 0);
        assert_eq!(c.ctl.held_stamp(src[0] as usize), None);
        c.handle(signed(delivery(3, 1, vec![packet(src[0], 1)]), T), 0);
        assert_eq!(c.ctl.held_stamp(src[0] as usize), Some(1));
        assert_eq!(
            (
                c.counters().replayed,
                c.counters().rejected.of(Reject::WrongSender)
            ),
            (1, 1)
        );
    }
}
