//! The one loop that drives a node's state machine over DDS (or the
//! container's bus, `bus.rs`): the runtime half of dora-rs's node loop, the
//! `quinn` half of quinn-proto. A node kind provides
//!
//! - a [`Machine`] (`ftc_params::machine`): its protocol with no I/O
//!   (`handle(input, now)`, then `poll_output()` until None,
//!   `next_wakeup()`), implemented in its own crate without ros2-client,
//!   RustDDS or tokio;
//! - a [`Wiring`]: where each output goes (its publishers) and which
//!   run-time parameter is which input;
//! - its inputs as one stream ([`input`] maps a subscription to the
//!   machine's input type; [`futures::stream::select_all`] merges them).
//!
//! [`run`] owns the rest: READY (again every diagnostics period until the
//! first step), `/diagnostics` every `diagnostics_period_ms` with the
//! machine's counters and the transport's, the timer the machine asks for,
//! run-time parameters, `start_delay_ms`, stop, the final diagnostics and
//! the linger before the node leaves (the flush of its writers is
//! [`crate::run::flushed`], around the whole node).
//!
//! Every node but the recorder runs on it: agent, observer, controller
//! and the relay (`/netsim`). A node's body creates its host, publishers
//! ([`Wiring`]) and subscriptions, and calls
//! `runner::run(host, machine, wiring, inputs, stop).await`.

use std::cell::Cell;
use std::rc::Rc;
use std::time::Duration;

use ftc_params::ParamValue;
use futures::stream::{LocalBoxStream, Stream, StreamExt};
use futures::FutureExt;
use tokio::sync::watch;

use crate::bus::{Origin, Sub};
use crate::diag::Counters;
use crate::host::{from_ros, NodeHost};
use crate::run::{linger, stopped};
use crate::time::{instant_of_wall_ns, wall_ns};
use ftc_msgs::RosMsg;

pub use ftc_params::machine::Machine;

/// Where a machine's outputs go (its publishers), for any machine `M`
/// with the outputs it knows: a node's topics need not name the model's
/// dimension.
pub trait Wiring<M: Machine> {
    /// One output; `machine` is there to read (the relay's link counters).
    fn publish(&mut self, host: &mut NodeHost, machine: &M, out: M::Output);
    /// A run-time parameter change (already validated) as an input.
    fn param(&self, _name: &str, _value: &ParamValue) -> Option<M::Input> {
        None
    }
    /// After the last step or the stop, before the final diagnostics.
    fn at_end(&mut self, _host: &mut NodeHost, _machine: &M) {}
}

/// A machine's input as it arrived: `copy` when it is a copy of the
/// message its writer sent before it on the same topic and that message
/// was not refused (a republish after a stall): [`run`] hands it over with
/// [`Machine::handle_copy`], and tells the [`Copies`] it came from whether
/// the machine refused the input.
pub struct Arrival<I> {
    pub input: I,
    pub copy: bool,
    verdict: Option<Rc<Cell<bool>>>,
}

impl<I> Arrival<I> {
    /// An input from no topic (a test's, a timer's): never a copy.
    pub fn new(input: I) -> Arrival<I> {
        Arrival {
            input,
            copy: false,
            verdict: None,
        }
    }
}

/// Each writer's last message on one topic and whether the machine took
/// it without refusing it, to tell a copy of it (the writer's republish)
/// from a new message.
pub struct Copies<M> {
    last: Vec<(Origin, M, Rc<Cell<bool>>)>,
}

impl<M: Clone + PartialEq> Copies<M> {
    pub fn new() -> Copies<M> {
        Copies { last: Vec::new() }
    }

    /// Whether `m` from `w` is a copy of `w`'s message before it, which the
    /// machine did not refuse; and where to say whether it refuses `m` (set
    /// it to true when it did not: `m` is now `w`'s last message).
    pub fn check(&mut self, w: Origin, m: &M) -> (bool, Rc<Cell<bool>>) {
        match self.last.iter_mut().find(|(x, _, _)| *x == w) {
            Some((_, last, taken)) if last == m => (taken.get(), taken.clone()),
            Some((_, last, taken)) => {
                last.clone_from(m);
                taken.set(false);
                (false, taken.clone())
            }
            None => {
                let taken = Rc::new(Cell::new(false));
                self.last.push((w, m.clone(), taken.clone()));
                (false, taken)
            }
        }
    }

    fn arrival<I>(&mut self, w: Origin, m: M, f: impl FnOnce(M) -> I) -> Arrival<I> {
        let (copy, taken) = self.check(w, &m);
        Arrival {
            input: f(m),
            copy,
            verdict: Some(taken),
        }
    }
}

impl<M: Clone + PartialEq> Default for Copies<M> {
    fn default() -> Self {
        Self::new()
    }
}

/// Hands `a` to `machine` and tells its [`Copies`] whether it was refused.
fn hand_over<M: Machine>(machine: &mut M, a: Arrival<M::Input>, now_ns: u64) {
    let before = machine.refusals();
    if a.copy {
        machine.handle_copy(a.input, now_ns);
    } else {
        machine.handle(a.input, now_ns);
    }
    if let Some(v) = a.verdict {
        v.set(machine.refusals() == before);
    }
}

/// A subscription's messages as a machine's inputs (an undecodable
/// message as the error, counted by [`run`]).
pub fn input<'a, M: RosMsg, I: 'a>(
    sub: &'a Sub<M>,
    mut f: impl FnMut(M) -> I + 'a,
) -> LocalBoxStream<'a, Result<Arrival<I>, String>> {
    let mut copies = Copies::new();
    sub.stream_from()
        .map(move |r| r.map(|(m, w)| copies.arrival(w, m, &mut f)))
        .boxed_local()
}

/// As [`input`], with an undecodable message as the input `bad` (for a
/// machine that counts those itself, or ignores them).
pub fn input_or<'a, M: RosMsg, I: Clone + 'a>(
    sub: &'a Sub<M>,
    bad: I,
    mut f: impl FnMut(M) -> I + 'a,
) -> LocalBoxStream<'a, Result<Arrival<I>, String>> {
    let mut copies = Copies::new();
    sub.stream_from()
        .map(move |r| {
            Ok(match r {
                Ok((m, w)) => copies.arrival(w, m, &mut f),
                Err(_) => Arrival::new(bad.clone()),
            })
        })
        .boxed_local()
}

/// Realtime on the wall clock: when step 0 starts (ns since the epoch).
/// `-p start_time_ns:=T` gives it (a node started by hand, or respawned by
/// the launcher); otherwise the node, already subscribed (`start` is its
/// subscription to `/ftc/start_time`), announces READY every diagnostics
/// period (after `start_delay_ms`) and waits for the first sample there:
/// the relay publishes it once every node of the graph is READY. None:
/// stopped first. No step can run before it returns.
pub async fn start_time(
    host: &mut NodeHost,
    start: &Sub<ftc_msgs::rosgraph_msgs::Clock>,
    stop: &mut watch::Receiver<bool>,
) -> Option<u64> {
    if let Some(t) = host.setup.start_time_ns {
        return Some(t);
    }
    if host.setup.start_delay_ms > 0 {
        let delay = Duration::from_millis(host.setup.start_delay_ms);
        tokio::select! {
            _ = tokio::time::sleep(delay) => {},
            _ = stopped(stop) => return None,
        }
        // Waited: `run` must not wait again.
        host.setup.start_delay_ms = 0;
    }
    let mut diag = tokio::time::interval(host.setup.diagnostics_period());
    let times = start.stream();
    futures::pin_mut!(times);
    host.log(
        log::Level::Info,
        &format!(
            "waiting for the start time on {}",
            crate::topics::START_TIME
        ),
    );
    loop {
        tokio::select! {
            Some(r) = times.next() => match r {
                Ok((c, ())) if c.clock.as_nanos() > 0 => {
                    let t = c.clock.as_nanos();
                    host.log(log::Level::Info, &format!("step 0 at {t} ns (wall clock)"));
                    return Some(t);
                }
                _ => host.counters.reject("undecodable"),
            },
            _ = diag.tick() => {
                host.ready();
                host.publish_diagnostics();
            },
            _ = stopped(stop) => return None,
        }
    }
}

/// Drives `machine` until its last step or `stop`, then publishes the
/// final diagnostics and lingers (so the last samples reach their readers).
pub async fn run<M: Machine, W: Wiring<M>>(
    mut host: NodeHost,
    mut machine: M,
    mut wiring: W,
    inputs: impl Stream<Item = Result<Arrival<M::Input>, String>>,
    mut stop: watch::Receiver<bool>,
) -> Result<(), String> {
    futures::pin_mut!(inputs);
    if host.setup.start_delay_ms > 0 {
        let delay = Duration::from_millis(host.setup.start_delay_ms);
        tokio::select! {
            _ = tokio::time::sleep(delay) => {},
            _ = stopped(&mut stop) => return Ok(()),
        }
    }
    // Each node at its own phase of the period (from its name): the nodes
    // of a graph enter this loop together at step 0, and in step their
    // diagnostics (hundreds of messages in a container) came all at once.
    let period = host.setup.diagnostics_period();
    let mut diag = tokio::time::interval_at(
        tokio::time::Instant::now() + phase(host.fqn(), period),
        period,
    );
    host.ready();
    machine.handle(M::wakeup(), wall_ns());
    drain(&mut host, &mut machine, &mut wiring);
    {
        // One timer and one stop watch for the whole loop, not one each
        // per input: the timer is re-armed only when the wake-up changes.
        let sleep = tokio::time::sleep(Duration::from_secs(3600));
        futures::pin_mut!(sleep);
        let mut armed: Option<tokio::time::Instant> = None;
        let stop_now = stopped(&mut stop);
        futures::pin_mut!(stop_now);
        while !machine.finished() {
            let wake = machine.next_wakeup().map(instant_of_wall_ns);
            if wake != armed {
                if let Some(t) = wake {
                    sleep.as_mut().reset(t);
                }
                armed = wake;
            }
            tokio::select! {
                Some(r) = inputs.next() => {
                    take(&mut host, &mut machine, r);
                    drain(&mut host, &mut machine, &mut wiring);
                    // The inputs already queued behind it, without the
                    // other branches' polls in between (a container's
                    // relay gets a step's messages from every follower at
                    // once); the same order, each drained as before.
                    let n = INPUT_BATCH - 1;
                    take_batch(inputs.as_mut(), n, &mut host, &mut machine, &mut wiring);
                },
                Some((name, value)) = host.next_param() => {
                    let value = from_ros(&value);
                    if let Some(i) = wiring.param(&name, &value) {
                        machine.handle(i, wall_ns());
                    }
                    host.log(log::Level::Info, &format!("parameter {name} set to {value:?}"));
                },
                _ = diag.tick() => {
                    // READY again until the first step (a reader that matched
                    // late, or a lost sample, cannot stall the start).
                    if machine.last_step().is_none() {
                        host.ready();
                    }
                    publish_diagnostics(&mut host, &machine);
                    machine.handle(M::tick(), wall_ns());
                },
                _ = &mut sleep, if armed.is_some() => {
                    armed = None;
                    // What came in before the wake-up is handled before
                    // it: select! picks among ready branches at random, so
                    // an agent polled late (its worker busy with other
                    // nodes) often took its deadline first and counted the
                    // delivery waiting in its queue as late.
                    let n = INPUT_BATCH;
                    take_batch(inputs.as_mut(), n, &mut host, &mut machine, &mut wiring);
                    if !machine.finished() {
                        machine.handle(M::wakeup(), wall_ns());
                    }
                },
                _ = &mut stop_now => break,
            }
            drain(&mut host, &mut machine, &mut wiring);
        }
    }
    wiring.at_end(&mut host, &machine);
    publish_diagnostics(&mut host, &machine);
    linger(&mut stop).await;
    Ok(())
}

/// Where in `period` the node `fqn` publishes its diagnostics: a hash of
/// its name (FNV-1a), the same at every run.
fn phase(fqn: &str, period: Duration) -> Duration {
    let h = fqn.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    });
    let ns = period.as_nanos() as u64;
    Duration::from_nanos(if ns == 0 { 0 } else { h % ns })
}

/// At most this many inputs handed over in a row before the loop's other
/// branches (parameters, diagnostics, the timer, stop) are polled again.
const INPUT_BATCH: usize = 64;

/// Hands the inputs already queued in `inputs` to `each`, oldest first,
/// without waiting: at most `n`, until one is not ready or `each` says
/// stop (false). Returns how many were handed over.
fn take_queued<S: Stream + ?Sized>(
    mut inputs: std::pin::Pin<&mut S>,
    n: usize,
    mut each: impl FnMut(S::Item) -> bool,
) -> usize {
    for taken in 0..n {
        match inputs.next().now_or_never() {
            Some(Some(r)) => {
                if !each(r) {
                    return taken + 1;
                }
            }
            _ => return taken,
        }
    }
    n
}

/// Up to `n` inputs already queued to an unfinished `machine`, each
/// drained, until it finishes.
fn take_batch<M: Machine, W: Wiring<M>, S>(
    inputs: std::pin::Pin<&mut S>,
    n: usize,
    host: &mut NodeHost,
    machine: &mut M,
    wiring: &mut W,
) where
    S: Stream<Item = Result<Arrival<M::Input>, String>> + ?Sized,
{
    if machine.finished() {
        return;
    }
    take_queued(inputs, n, |r| {
        take(host, machine, r);
        drain(host, machine, wiring);
        !machine.finished()
    });
}

/// One input (or an undecodable message, counted) to `machine`.
fn take<M: Machine>(host: &mut NodeHost, machine: &mut M, r: Result<Arrival<M::Input>, String>) {
    match r {
        Ok(a) => hand_over(machine, a, wall_ns()),
        Err(e) => {
            host.counters.reject("undecodable");
            log::debug!("[{}] undecodable message: {e}", host.fqn());
        }
    }
}

fn drain<M: Machine, W: Wiring<M>>(host: &mut NodeHost, machine: &mut M, wiring: &mut W) {
    while let Some(o) = machine.poll_output() {
        wiring.publish(host, machine, o);
    }
}

/// The machine's counters and the transport's (`messages_out`,
/// `publish_errors`, `rejected:undecodable`) as one status on /diagnostics.
pub fn publish_diagnostics<M: Machine>(host: &mut NodeHost, machine: &M) {
    let mut c: Counters = host.counters.clone();
    machine.for_each_counter(&mut |k, v| c.add(k, v));
    c.last_step = machine.last_step();
    c.warning = machine.warning().map(str::to_string);
    host.publish_counters(&c);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nodes of a graph spread their diagnostics over the period,
    /// each at a phase of its own that does not change between runs.
    #[test]
    fn nodes_publish_their_diagnostics_at_phases_spread_over_the_period() {
        let period = Duration::from_millis(1000);
        let phases: Vec<Duration> = (1..=256)
            .flat_map(|i| {
                ["agent", "observer", "controller"]
                    .map(|n| phase(&format!("/follower_{i}/{n}"), period))
            })
            .collect();
        assert!(phases.iter().all(|p| *p < period));
        assert_eq!(phase("/follower_7/agent", period), phases[18]);
        // Every tenth of the period has some, none has a fifth of them.
        let mut tenths = [0usize; 10];
        for p in &phases {
            tenths[(p.as_millis() / 100) as usize] += 1;
        }
        assert!(
            tenths.iter().all(|&n| n > 0 && n < phases.len() / 5),
            "{tenths:?}"
        );
        assert_eq!(phase("/netsim", Duration::ZERO), Duration::ZERO);
    }

    /// What is queued is taken at once, in order, up to the bound and
    /// never past the first input that is not there yet (no wait); the
    /// taker can stop it.
    #[test]
    fn queued_inputs_are_taken_in_order_without_waiting() {
        let (tx, rx) = futures::channel::mpsc::unbounded::<u32>();
        for k in 0..5 {
            tx.unbounded_send(k).unwrap();
        }
        futures::pin_mut!(rx);
        let mut got = Vec::new();
        assert_eq!(
            take_queued(rx.as_mut(), 3, |k| {
                got.push(k);
                true
            }),
            3
        );
        assert_eq!(
            take_queued(rx.as_mut(), 10, |k| {
                got.push(k);
                true
            }),
            2
        );
        assert_eq!(got, [0, 1, 2, 3, 4]);
        // Nothing queued: returns at once (the sender is still open).
        assert_eq!(take_queued(rx.as_mut(), 10, |_| true), 0);
        tx.unbounded_send(5).unwrap();
        tx.unbounded_send(6).unwrap();
        assert_eq!(take_queued(rx.as_mut(), 10, |k| k != 5), 1);
        assert_eq!(take_queued(rx.as_mut(), 10, |k| k == 6), 1);
    }

    #[test]
    fn a_copy_is_the_same_writers_last_message_again_once_it_was_taken() {
        let (a, b, bus) = (Origin::Dds(1), Origin::Dds(2), Origin::Bus(1));
        let mut c = Copies::<u32>::new();
        // New writers and messages: none is a copy.
        let (copy, taken) = c.check(a, &7);
        assert!(!copy);
        taken.set(true);
        // The same message from another writer (a rogue replaying it, or
        // the bus's publisher 1 and DDS writer 1): not a copy.
        assert!(!c.check(b, &7).0);
        assert!(!c.check(bus, &7).0);
        // From the same writer again, after it was taken: a copy, again
        // and again (a republish every diagnostics period).
        let (copy, taken) = c.check(a, &7);
        assert!(copy);
        taken.set(true);
        assert!(c.check(a, &7).0);
        // A new message is not, nor is an older one after it.
        let (copy, taken) = c.check(a, &8);
        assert!(!copy);
        taken.set(true);
        assert!(!c.check(a, &7).0);
        // A message the machine refused: its copy is no copy (a forged or
        // malformed message sent twice is refused twice).
        let (_, taken) = c.check(b, &9);
        taken.set(false);
        assert!(!c.check(b, &9).0);
    }
}
