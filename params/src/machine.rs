//! What every node's state machine is (quinn-proto's shape, no I/O), and
//! the bookkeeping the step-driven ones share. `ftc_rosnode::runner`
//! drives a [`Machine`] over DDS; a test drives it with a virtual clock.

use std::collections::{BTreeMap, VecDeque};

/// A node's protocol: a state machine with no I/O. Times are wall-clock
/// nanoseconds since the Unix epoch (a test gives any numbers it likes).
pub trait Machine {
    type Input;
    type Output;
    /// One input at `now_ns`; what it causes is queued for [`Machine::poll_output`].
    fn handle(&mut self, input: Self::Input, now_ns: u64);
    /// As [`Machine::handle`], for an input that is a copy of the message
    /// its writer sent before it on the same topic (the writer's republish
    /// after a stall, seen by the transport: the same DDS writer, the same
    /// content; the first was not refused): a machine that refuses it as
    /// stale or a duplicate counts it as `repeats`, not as rejected. Any
    /// other refusal keeps its reason.
    fn handle_copy(&mut self, input: Self::Input, now_ns: u64) {
        self.handle(input, now_ns)
    }
    /// How many inputs it has refused so far (every reason), so that the
    /// transport knows whether an input was refused (its copies are only
    /// repeats when it was not).
    fn refusals(&self) -> u64 {
        0
    }
    /// What to send next, in order.
    fn poll_output(&mut self) -> Option<Self::Output>;
    /// When to hand over [`Machine::wakeup`] with no input, if ever.
    fn next_wakeup(&self) -> Option<u64> {
        None
    }
    /// The input for "the time asked for has come" (also given at the start).
    fn wakeup() -> Self::Input;
    /// The input given once per diagnostics period (republish on a stall).
    fn tick() -> Self::Input;
    /// The node has run its last step.
    fn finished(&self) -> bool;
    fn last_step(&self) -> Option<u64>;
    /// Every counter that is not 0, by its /diagnostics name.
    fn for_each_counter(&self, f: &mut dyn FnMut(&'static str, u64));
    /// A warning for the diagnostics status, if any.
    fn warning(&self) -> Option<&str> {
        None
    }
}

/// The [`Machine`] methods of a step-driven machine whose [`Steps`] is
/// its field `$run` and whose `counters!` struct is its field `$counters`
/// (`poll_output`, `finished`, `last_step`, `for_each_counter`,
/// `refusals`, `handle_copy`), and the
/// inputs a timer and the diagnostics period give; inside its `impl Machine`.
#[macro_export]
macro_rules! steps_machine {
    (run = $run:ident, counters = $c:ident, wakeup = $w:expr, tick = $t:expr) => {
        fn poll_output(&mut self) -> Option<Self::Output> {
            self.$run.poll()
        }
        fn wakeup() -> Self::Input {
            $w
        }
        fn tick() -> Self::Input {
            $t
        }
        fn finished(&self) -> bool {
            self.$run.finished()
        }
        fn last_step(&self) -> Option<u64> {
            self.$run.last_step
        }
        fn for_each_counter(&self, f: &mut dyn FnMut(&'static str, u64)) {
            self.$c.for_each(f)
        }
        fn refusals(&self) -> u64 {
            self.$c.rejected.total()
        }
        fn handle_copy(&mut self, input: Self::Input, now_ns: u64) {
            let before = self.$c.rejected;
            <Self as $crate::machine::Machine>::handle(self, input, now_ns);
            self.$c.rejected.repeats_since(&before);
        }
    };
}

/// Where a step-driven machine (agent, observer, controller) is in the
/// run: the next step, the last one done, what it sent for it (sent again
/// on a stall), and its queue of outputs `O`.
///
/// `repr(C)`, the fields a step touches first: `ftc sim` steps thousands
/// of machines in turn, and what it reads of each should be a few cache lines.
#[derive(Debug, Clone)]
#[repr(C)]
pub struct Steps<O, S> {
    /// The step it runs next.
    pub next: u64,
    pub last_step: Option<u64>,
    /// Steps of the run.
    pub steps: u64,
    /// Respawned: started after the step of its resume state.
    pub resumed: bool,
    /// What was sent for the last step (boxed: cold, and a machine's hot
    /// state stays small; `ftc sim` runs thousands of them).
    pub last_sent: Option<Box<S>>,
    /// What to send, in order.
    pub out: VecDeque<O>,
    /// `next` at the last tick.
    mark: u64,
}

impl<O, S> Steps<O, S> {
    /// A run of `steps` steps from step 0, or after `resume_step`. The
    /// output queue allocates at its first output (none on `ftc sim`'s
    /// in-memory transport).
    pub fn new(steps: u64, resume_step: Option<u64>) -> Steps<O, S> {
        Steps {
            steps,
            next: resume_step.map_or(0, |s| s + 1),
            resumed: resume_step.is_some(),
            last_step: None,
            last_sent: None,
            out: VecDeque::new(),
            mark: u64::MAX,
        }
    }

    pub fn finished(&self) -> bool {
        self.next >= self.steps
    }

    pub fn poll(&mut self) -> Option<O> {
        self.out.pop_front()
    }

    /// Step `next` is done, having sent `sent`.
    pub fn done(&mut self, sent: S) {
        match self.last_sent.as_deref_mut() {
            Some(last) => *last = sent,
            None => self.last_sent = Some(Box::new(sent)),
        }
        self.last_step = Some(self.next);
        self.next += 1;
    }

    /// As [`Steps::done`], rewriting the record of what the step before
    /// sent in place: `copy` writes what step `next` sent into it (with
    /// `clone_from`, which keeps its vectors' memory); `first` makes it
    /// for the first step.
    pub fn done_into(&mut self, first: impl FnOnce() -> S, copy: impl FnOnce(&mut S)) {
        match self.last_sent.as_deref_mut() {
            Some(last) => copy(last),
            None => self.last_sent = Some(Box::new(first())),
        }
        self.last_step = Some(self.next);
        self.next += 1;
    }

    /// Once per diagnostics period: when no step was made since the last
    /// one, `resend` queues what was sent for the last step again; true
    /// if it did.
    pub fn on_tick(&mut self, resend: impl FnOnce(&S, &mut VecDeque<O>)) -> bool {
        let stalled = self.mark == self.next;
        self.mark = self.next;
        match self.last_sent.as_deref() {
            Some(s) if stalled => {
                resend(s, &mut self.out);
                true
            }
            _ => false,
        }
    }

    /// Realtime: a node that (re)starts mid-run, or an input that never
    /// comes, must not block it: when step `next` is not at hand, go on
    /// with the oldest step that is. Returns how many steps it skipped
    /// (none in lockstep).
    pub fn skip_ahead<V>(&mut self, pending: &BTreeMap<u64, V>, realtime: bool) -> u64 {
        if !realtime || pending.contains_key(&self.next) {
            return 0;
        }
        match pending.keys().next() {
            Some(&k) if k > self.next => {
                let skipped = k - self.next;
                self.next = k;
                skipped
            }
            _ => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stall_resends_the_last_step_once_per_tick_without_progress() {
        let mut s: Steps<u32, u32> = Steps::new(3, None);
        assert!(!s.on_tick(|_, _| unreachable!()), "nothing sent yet");
        s.done(7);
        assert_eq!((s.next, s.last_step), (1, Some(0)));
        assert!(
            !s.on_tick(|_, _| unreachable!()),
            "a step since the last tick"
        );
        assert!(s.on_tick(|&x, out| out.push_back(x)));
        assert!(s.on_tick(|&x, out| out.push_back(x)));
        assert_eq!((s.poll(), s.poll(), s.poll()), (Some(7), Some(7), None));
    }

    /// The record of the last step's rows is rewritten in place: its
    /// vectors keep their memory from step to step (rows clone field by
    /// field, `crate::view`), and a stall resends the latest.
    #[test]
    fn done_into_rewrites_the_last_steps_record_in_place() {
        use crate::view::StateRow;
        let row = |step: u64| StateRow {
            step,
            x: vec![step as f64; 3],
            f_a: vec![1.0],
            f_s: vec![2.0, 3.0],
        };
        let mut s: Steps<StateRow, StateRow> = Steps::new(3, None);
        let first = row(0);
        s.done_into(|| first.clone(), |l| l.clone_from(&first));
        let x = s.last_sent.as_ref().unwrap().x.as_ptr();
        let second = row(1);
        s.done_into(
            || unreachable!("a record exists"),
            |l| l.clone_from(&second),
        );
        let last = s.last_sent.as_deref().unwrap();
        assert_eq!(last, &second);
        assert_eq!(last.x.as_ptr(), x, "the record's vector was reallocated");
        assert_eq!((s.next, s.last_step), (2, Some(1)));
        s.mark = s.next;
        assert!(s.on_tick(|r, out| out.push_back(r.clone())));
        assert_eq!(s.poll(), Some(second));
    }

    #[test]
    fn resume_and_skip_ahead() {
        let mut s: Steps<(), ()> = Steps::new(10, Some(4));
        assert_eq!((s.next, s.resumed, s.finished()), (5, true, false));
        let pending: BTreeMap<u64, ()> = [(8, ()), (9, ())].into();
        assert_eq!(s.skip_ahead(&pending, false), 0, "lockstep waits");
        assert_eq!(s.skip_ahead(&pending, true), 3);
        assert_eq!(s.next, 8);
        assert_eq!(s.skip_ahead(&pending, true), 0, "step 8 is at hand");
        assert_eq!(s.skip_ahead(&BTreeMap::<u64, ()>::new(), true), 0);
        s.next = 10;
        assert!(s.finished());
    }
}
