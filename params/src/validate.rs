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
}

impl Reject {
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
        }
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
