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
        // Exact: if the sum is out of bounds, `bounds` checks each value.
        let within = sum_within(&[r.x, r.x_hat, r.f_a_hat, r.f_s_hat]);
        self.observe_at(r.step, r.agent, track, within, || *r)
    }

    /// [`Watch::observe`] of agent `agent`'s row at `step`, with the bounds
    /// already checked by the caller on a superset of the row's values
    /// (e.g. the padded vectors the row is sliced from, whose length the
    /// compiler knows): `within` true means every value of the row is
    /// within bounds; otherwise `row()` is built and checked, and decides.
    #[inline(always)]
    pub fn observe_at<'a>(
        &mut self,
        step: u64,
        agent: usize,
        track: f64,
        within: bool,
        row: impl FnOnce() -> Row<'a>,
    ) -> Option<Event> {
        if self.diverged.is_some() {
            return None;
        }
        if !within {
            if let Some(e) = self.bounds(&row()) {
                return Some(e);
            }
        }
        if !self.warned && agent > 0 && track > self.threshold {
            self.warned = true;
            return Some(Event::Warn {
                step,
                agent,
                err: track,
                threshold: self.threshold,
            });
        }
        None
    }

    /// The end of the run if a value of `r` is out of bounds.
    #[cold]
    fn bounds(&mut self, r: &Row<'_>) -> Option<Event> {
        if row_within(r) {
            return None;
        }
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
        Some(Event::Diverged {
            step: r.step,
            agent: r.agent,
            what,
        })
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

/// A sufficient condition for [`all_within`] of every slice: the sum of
/// the absolute values is within bounds (every term is at most the sum;
/// a NaN makes the sum NaN, an infinity or a value above the bound makes
/// it larger). False does not mean out of bounds: the caller then checks
/// exactly.
#[inline(always)]
pub fn sum_within(vs: &[&[f64]]) -> bool {
    let mut t = 0.0;
    for v in vs {
        for x in *v {
            t += x.abs();
        }
    }
    t <= DIVERGED_ABOVE
}

/// The values the watch bounds: x, x_hat, f_a_hat and f_s_hat.
fn row_within(r: &Row<'_>) -> bool {
    all_within(r.x) & all_within(r.x_hat) & all_within(r.f_a_hat) & all_within(r.f_s_hat)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row<'a>(x: &'a [f64], est: &'a [f64]) -> Row<'a> {
        Row {
            step: 7,
            agent: 2,
            x,
            y: &[0.0],
            u: &[0.0],
            x_hat: est,
            f_a: &[0.0],
            f_a_hat: &[0.0],
            f_s: &[0.0],
            f_s_hat: &[0.0],
            triggered: false,
            sigma: 0.0,
            err_norm: 0.0,
        }
    }

    fn watch() -> Watch {
        Watch::new(&ftc_params::testing::shipped("paper.yaml"))
    }

    /// The pre-checked path gives what the row path gives: for rows within
    /// bounds and out of them, and when only the padding (outside the row)
    /// is out of bounds, the row decides.
    #[test]
    fn the_prechecked_path_is_the_row_path() {
        let big = DIVERGED_ABOVE * 2.0;
        for (x, est) in [
            (vec![1.0, -2.0], vec![0.5, 0.0]),
            (vec![big, 0.0], vec![0.5, 0.0]),
            (vec![1.0, f64::NAN], vec![0.5, 0.0]),
            (vec![1.0, 0.0], vec![f64::NEG_INFINITY, 0.0]),
            (vec![DIVERGED_ABOVE, -DIVERGED_ABOVE], vec![0.0, 0.0]),
        ] {
            let r = row(&x, &est);
            let by_row = watch().observe(&r, 1.0);
            // The padded vectors: the row's values and zeros.
            let padded = [x.clone(), vec![0.0; 3], est.clone()].concat();
            let mut w = watch();
            assert_eq!(w.observe_at(7, 2, 1.0, all_within(&padded), || r), by_row);
            // Garbage in the padding only: the row decides.
            let mut w = watch();
            assert_eq!(w.observe_at(7, 2, 1.0, false, || r), by_row, "{x:?}");
        }
        let x = [big];
        let r = row(&x, &[0.0]);
        assert!(matches!(
            watch().observe(&r, 0.0),
            Some(Event::Diverged {
                step: 7,
                agent: 2,
                what: "the state x"
            })
        ));
        // Within bounds, a tracking error past the threshold warns once.
        let mut w = watch();
        let r = row(&[1.0], &[0.0]);
        assert!(matches!(
            w.observe_at(7, 2, 1e9, true, || r),
            Some(Event::Warn { .. })
        ));
        assert_eq!(w.observe_at(8, 2, 1e9, true, || r), None);
    }

    /// The sum pre-check never calls a row within bounds that is not, and
    /// the watch decides as the exact check does: random rows of ordinary,
    /// large (near and past the bound), infinite and NaN values.
    #[test]
    fn the_sum_precheck_is_exact_where_it_decides() {
        let mut rng = ftc_params::rng::Rng::new(2026);
        let mut pick = || {
            let u = rng.uniform();
            let v = match (rng.next_u64() % 16) as u8 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                3..=5 => DIVERGED_ABOVE * (0.2 + 1.6 * u),
                6 => f64::MAX * u,
                _ => (u - 0.5) * 1e3,
            };
            if rng.next_u64().is_multiple_of(2) {
                v
            } else {
                -v
            }
        };
        let (mut fallbacks, mut out) = (0, 0);
        let base = watch();
        for _ in 0..20_000 {
            let mut v: Vec<Vec<f64>> = (0..4).map(|_| vec![0.0; 3]).collect();
            for x in v.iter_mut().flatten() {
                if pick().to_bits().is_multiple_of(3) {
                    *x = pick();
                }
            }
            let r = Row {
                x: &v[0],
                x_hat: &v[1],
                f_a_hat: &v[2],
                f_s_hat: &v[3],
                ..row(&[], &[])
            };
            let exact = row_within(&r);
            let quick = sum_within(&[r.x, r.x_hat, r.f_a_hat, r.f_s_hat]);
            assert!(!quick || exact, "{v:?}");
            fallbacks += usize::from(!quick && exact);
            out += usize::from(!exact);
            let mut w = base.clone();
            assert_eq!(
                base.clone().observe(&r, 1.0),
                w.observe_at(7, 2, 1.0, exact, || r),
                "{v:?}"
            );
        }
        // Both kinds of case happen: within bounds but past the sum, and out.
        assert!(fallbacks > 100 && out > 100, "{fallbacks} {out}");
    }
}
