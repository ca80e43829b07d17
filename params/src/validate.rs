//! Checks on incoming messages, shared by the nodes and their state
//! machines (no I/O). A message that fails is refused and counted under
//! `rejected:<reason>`; it never reaches a core.

/// Why a message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    WrongLength,
    NotFinite,
    UnknownAgent,
    FromFuture,
    Stale,
    Duplicate,
    WrongReceiver,
    BadField,
    /// Not from the relay of this run: a delivery without the run's token.
    WrongSender,
}

impl Reject {
    /// Every reason, in the order of [`Rejections`]' counts.
    pub const ALL: [Reject; 9] = [
        Reject::WrongLength,
        Reject::NotFinite,
        Reject::UnknownAgent,
        Reject::FromFuture,
        Reject::Stale,
        Reject::Duplicate,
        Reject::WrongReceiver,
        Reject::BadField,
        Reject::WrongSender,
    ];

    /// The counter of this reason on `/diagnostics`: `rejected:<reason>`.
    pub fn key(&self) -> &'static str {
        match self {
            Reject::WrongLength => "rejected:wrong_length",
            Reject::NotFinite => "rejected:not_finite",
            Reject::UnknownAgent => "rejected:unknown_agent",
            Reject::FromFuture => "rejected:from_future",
            Reject::Stale => "rejected:stale",
            Reject::Duplicate => "rejected:duplicate",
            Reject::WrongReceiver => "rejected:wrong_receiver",
            Reject::BadField => "rejected:bad_field",
            Reject::WrongSender => "rejected:wrong_sender",
        }
    }

    pub fn reason(&self) -> &'static str {
        match self {
            Reject::WrongLength => "wrong_length",
            Reject::NotFinite => "not_finite",
            Reject::UnknownAgent => "unknown_agent",
            Reject::FromFuture => "from_future",
            Reject::Stale => "stale",
            Reject::Duplicate => "duplicate",
            Reject::WrongReceiver => "wrong_receiver",
            Reject::BadField => "bad_field",
            Reject::WrongSender => "wrong_sender",
        }
    }
}

/// Refused messages counted by reason: what a state machine reports as
/// `rejected` (the total) and `rejected:<reason>` on `/diagnostics`; and
/// `repeats`, copies of a message already handled that are not rejections.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejections {
    counts: [u64; Reject::ALL.len()],
    repeats: u64,
}

impl Rejections {
    pub fn count(&mut self, r: Reject) {
        self.counts[r as usize] += 1;
    }

    /// After a copy was handled ([`crate::machine::Machine::handle_copy`]):
    /// what it was refused for since `before` for a reason of
    /// [`REPEAT_REASONS`] is a repeat, not a rejection.
    pub fn repeats_since(&mut self, before: &Rejections) {
        for r in REPEAT_REASONS {
            let i = r as usize;
            let n = self.counts[i].saturating_sub(before.counts[i]);
            self.counts[i] -= n;
            self.repeats += n;
        }
    }

    /// Copies refused as stale or duplicate, not counted as rejected.
    pub fn repeats(&self) -> u64 {
        self.repeats
    }

    pub fn of(&self, r: Reject) -> u64 {
        self.counts[r as usize]
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// `rejected`, each `rejected:<reason>` and `repeats` that is not 0.
    pub fn for_each(&self, f: &mut dyn FnMut(&'static str, u64)) {
        if self.total() > 0 {
            f("rejected", self.total());
        }
        for r in Reject::ALL {
            if self.of(r) > 0 {
                f(r.key(), self.of(r));
            }
        }
        if self.repeats > 0 {
            f("repeats", self.repeats);
        }
    }
}

/// The refusals of a copy of the message its writer sent before it, which
/// was not refused, that make it a repeat ([`Rejections::repeats_since`]):
/// the writer's republish after a stall, refused as stale or a duplicate
/// because the first was taken, is counted as `repeats` and not as
/// rejected. Any other refusal of a copy keeps its reason, and a copy of a
/// refused message is no copy here: a forged or malformed message sent
/// twice is rejected twice, and a copy of the graph's message sent by
/// another participant comes from another writer.
pub const REPEAT_REASONS: [Reject; 2] = [Reject::Stale, Reject::Duplicate];

/// A state machine's counters: a struct of `u64` fields named as they
/// appear on `/diagnostics`, plus `rejected` ([`Rejections`]), and its
/// `for_each` over every counter that is not 0 (`rejected` last).
#[macro_export]
macro_rules! counters {
    ($(#[$m:meta])* pub struct $name:ident { $($(#[$fm:meta])* $field:ident),* $(,)? }) => {
        $(#[$m])*
        ///
        /// `repr(C)`: the fields in this order, `rejected` last (a machine's
        /// hot counters stay where its layout puts them).
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        #[repr(C)]
        pub struct $name {
            $($(#[$fm])* pub $field: u64,)*
            pub rejected: $crate::validate::Rejections,
        }

        impl $name {
            /// Every counter that is not 0, by its /diagnostics name.
            pub fn for_each(&self, f: &mut dyn FnMut(&'static str, u64)) {
                $(if self.$field > 0 {
                    f(stringify!($field), self.$field);
                })*
                self.rejected.for_each(f);
            }
        }
    };
}

// `Reject as usize` indexes the counts: ALL lists the variants in order.
const _: () = {
    let mut i = 0;
    while i < Reject::ALL.len() {
        assert!(Reject::ALL[i] as usize == i);
        i += 1;
    }
};

/// A vector of exactly `len` finite numbers.
pub fn vector(v: &[f64], len: usize) -> Result<(), Reject> {
    if v.len() != len {
        return Err(Reject::WrongLength);
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(Reject::NotFinite);
    }
    Ok(())
}

/// Steps further ahead than this are "from the future".
pub const FUTURE_WINDOW: u64 = 64;

/// The keep-last depth of every per-step topic (ftc_rosnode's
/// `QosClass::Step`): what a late reader can still get of the past.
pub const STEP_HISTORY_DEPTH: usize = 64;

/// A message for step `step` while the node waits for `next`: refuse the
/// far future, and (if `stale_before` is set) what is already done.
pub fn step(step: u64, next: u64) -> Result<(), Reject> {
    if step >= next.saturating_add(FUTURE_WINDOW) {
        return Err(Reject::FromFuture);
    }
    Ok(())
}

/// `Err(r)` when `bad`: chains checks, e.g. `vector(..).and(refuse(stale, Reject::Stale))`.
pub fn refuse(bad: bool, r: Reject) -> Result<(), Reject> {
    if bad {
        Err(r)
    } else {
        Ok(())
    }
}

/// A held control sequence as an AgentOutput or a TriggerPacket carries it
/// for step `at`: empty (no sequence; the stamp is not read), or `len`
/// finite numbers with a stamp k* in 0..=at.
pub fn control_sequence(seq: &[f64], stamp: i64, at: u64, len: usize) -> Result<(), Reject> {
    if seq.is_empty() {
        return Ok(());
    }
    vector(seq, len)?;
    refuse(stamp < 0 || stamp as u64 > at, Reject::BadField)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_sequences() {
        assert_eq!(control_sequence(&[], -1, 5, 4), Ok(()));
        assert_eq!(control_sequence(&[], 3, 5, 4), Ok(()));
        assert_eq!(control_sequence(&[1.0; 4], 5, 5, 4), Ok(()));
        assert_eq!(control_sequence(&[1.0; 4], 0, 5, 4), Ok(()));
        assert_eq!(control_sequence(&[1.0; 4], 6, 5, 4), Err(Reject::BadField));
        assert_eq!(control_sequence(&[1.0; 4], -1, 5, 4), Err(Reject::BadField));
        assert_eq!(
            control_sequence(&[1.0; 3], 2, 5, 4),
            Err(Reject::WrongLength)
        );
        let nan = [1.0, f64::NAN, 0.0, 0.0];
        assert_eq!(control_sequence(&nan, 2, 5, 4), Err(Reject::NotFinite));
    }

    #[test]
    fn vectors_and_steps() {
        assert_eq!(vector(&[1.0, 2.0], 2), Ok(()));
        assert_eq!(vector(&[1.0], 2), Err(Reject::WrongLength));
        assert_eq!(vector(&[1.0, f64::NAN], 2), Err(Reject::NotFinite));
        assert_eq!(vector(&[f64::INFINITY, 0.0], 2), Err(Reject::NotFinite));
        assert_eq!(step(10, 10), Ok(()));
        assert_eq!(step(10 + FUTURE_WINDOW, 10), Err(Reject::FromFuture));
        assert_eq!(step(u64::MAX, 10), Err(Reject::FromFuture));
    }

    #[test]
    fn only_a_copy_refused_as_stale_or_duplicate_is_a_repeat() {
        let mut r = Rejections::default();
        for x in Reject::ALL {
            // A copy refused for x, then another message refused for x.
            let before = r;
            r.count(x);
            r.repeats_since(&before);
            r.count(x);
            assert_eq!(REPEAT_REASONS.contains(&x), r.of(x) == 1, "{x:?}");
        }
        assert_eq!(r.repeats(), 2);
        for x in Reject::ALL {
            let want = if matches!(x, Reject::Stale | Reject::Duplicate) {
                1
            } else {
                2
            };
            assert_eq!(r.of(x), want, "{x:?}");
        }
        assert_eq!(r.total(), 2 * Reject::ALL.len() as u64 - 2);
        let mut got = Vec::new();
        r.for_each(&mut |k, v| got.push((k, v)));
        assert_eq!(got.last(), Some(&("repeats", 2)));
    }

    #[test]
    fn rejections_by_reason() {
        let mut r = Rejections::default();
        r.count(Reject::Stale);
        r.count(Reject::Stale);
        r.count(Reject::WrongReceiver);
        let mut got = Vec::new();
        r.for_each(&mut |k, v| got.push((k, v)));
        assert_eq!(
            got,
            [
                ("rejected", 3),
                ("rejected:stale", 2),
                ("rejected:wrong_receiver", 1)
            ]
        );
        for x in Reject::ALL {
            assert_eq!(x.key(), format!("rejected:{}", x.reason()));
        }
    }
}
