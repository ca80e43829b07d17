//! Divergence at run time, the same rule for `ftc sim` and for every node
//! graph (the launcher applies it to the rows it collects, in the same
//! order): a warning, once, when a follower's tracking error passes
//! `WARN_FACTOR` times the initial maximum (at least 1); the end of the run
//! when any state or estimate is not finite or above `DIVERGED_ABOVE`. The
//! outputs hold the steps that ran (the step that diverged included) and
//! `summary.json` says `"diverged": true` with the step. Pure: the caller
//! prints and stops.

use ftc_params::Scenario;

use crate::Row;

/// Warn when a tracking error passes this many times its initial maximum.
pub const WARN_FACTOR: f64 = 1e3;
/// A state or estimate above this (in absolute value) ends the run.
pub const DIVERGED_ABOVE: f64 = 1e12;

/// What the watch saw.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Follower `agent`'s tracking error `err` at `step` passed `threshold`.
    Warn {
        step: u64,
        agent: usize,
        err: f64,
        threshold: f64,
    },
    /// `what` of `agent` at `step` is not finite or above DIVERGED_ABOVE.
    Diverged {
        step: u64,
        agent: usize,
        what: &'static str,
    },
}

impl Event {
    /// The line printed on stderr (`radius`: the certified network radius).
    pub fn message(&self, radius: f64) -> String {
        match self {
            Event::Warn {
                step,
                agent,
                err,
                threshold,
            } => format!(
                "warning: step {step}: {} has tracking error {err:.4e}, past {threshold:.4e} ({WARN_FACTOR:e} times the initial maximum): the loop may be diverging (certified network radius {radius:.4})",
                ftc_params::agent_name(*agent)
            ),
            Event::Diverged { step, agent, what } => format!(
                "error: step {step}: {what} of {} is not finite or above {DIVERGED_ABOVE:e}: the loop diverged (certified network radius {radius:.4}); the run ends here",
                ftc_params::agent_name(*agent)
            ),
        }
    }
}

/// The watch over one run.
#[derive(Debug, Clone)]
pub struct Watch {
    threshold: f64,
    warned: bool,
    /// The step that diverged.
    pub diverged: Option<u64>,
}

impl Watch {
    pub fn new(sc: &Scenario) -> Watch {
        let x0 = &sc.x0[0];
        let initial = sc.x0[1..]
            .iter()
            .map(|x| (x - x0).norm())
            .fold(0.0, f64::max);
        Watch {
            threshold: WARN_FACTOR * initial.max(1.0),
            warned: false,
            diverged: None,
        }
    }

    /// One row and its tracking error ||x_i - x_0|| (0 for the leader).
    pub fn observe(&mut self, r: &Row<'_>, track: f64) -> Option<Event> {
        let within = row_within(r);
        self.observe_checked(r, track, within)
    }

    /// [`Watch::observe`] with the bounds already checked by the caller on
    /// a superset of the row's values (e.g. the padded vectors the row is
    /// sliced from, whose length the compiler knows): `within` true means
    /// every value of the row is within bounds; false is checked again on
    /// the row itself, which decides.
    #[inline]
    pub fn observe_checked(&mut self, r: &Row<'_>, track: f64, within: bool) -> Option<Event> {
        if self.diverged.is_some() {
            return None;
        }
        if !within && !row_within(r) {
            let what = [
                ("the state x", r.x),
                ("the estimate x_hat", r.x_hat),
                ("the estimate f_a_hat", r.f_a_hat),
                ("the estimate f_s_hat", r.f_s_hat),
            ]
            .into_iter()
            .find(|(_, v)| !all_within(v))
            .map_or("a value", |(w, _)| w);
            self.diverged = Some(r.step);
            return Some(Event::Diverged {
                step: r.step,
                agent: r.agent,
                what,
            });
        }
        if !self.warned && r.agent > 0 && track > self.threshold {
            self.warned = true;
            return Some(Event::Warn {
                step: r.step,
                agent: r.agent,
                err: track,
                threshold: self.threshold,
            });
        }
        None
    }
}

/// Every value within bounds: |x| <= DIVERGED_ABOVE, false for NaN and
/// infinities. Without a branch per value (this runs on every row of every
/// run).
#[inline]
pub fn all_within(v: &[f64]) -> bool {
    v.iter()
        .fold(true, |ok, x| ok & (x.abs() <= DIVERGED_ABOVE))
}

/// The values the watch bounds: x, x_hat, f_a_hat and f_s_hat.
fn row_within(r: &Row<'_>) -> bool {
    all_within(r.x) & all_within(r.x_hat) & all_within(r.f_a_hat) & all_within(r.f_s_hat)
}
