//! The measured rate of a run: the least-squares slope of
//! log max_i ||x_i(k) - x_0(k)|| over the steps where it lies in
//! [1e-10, 1e6] (issue 9's criterion).

use ftc_params::Scenario;
use ftc_sim::{Recorder, Row};

/// max_i ||x_i(k) - x_0(k)|| per step.
#[derive(Default)]
pub struct Track {
    leader: Vec<f64>,
    pub worst: Vec<f64>,
}

impl Recorder for Track {
    fn row(&mut self, r: &Row<'_>) {
        if r.agent == 0 {
            self.leader = r.x.to_vec();
            self.worst.push(0.0);
        } else {
            let d: f64 =
                r.x.iter()
                    .zip(&self.leader)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    .sqrt();
            let w = self.worst.last_mut().expect("leader first");
            *w = w.max(d);
        }
    }
}

/// The points (k, log e(k)) with e(k) in [1e-10, 1e6].
pub fn window(e: &[f64]) -> Vec<(f64, f64)> {
    e.iter()
        .enumerate()
        .filter(|(_, &v)| (1e-10..=1e6).contains(&v))
        .map(|(k, &v)| (k as f64, v.ln()))
        .collect()
}

/// Least-squares slope of log e(k) against k.
pub fn slope(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
    let (mx, my) = (sx / n, sy / n);
    let (sxy, sxx) = pts.iter().fold((0.0, 0.0), |a, p| {
        (a.0 + (p.0 - mx) * (p.1 - my), a.1 + (p.0 - mx) * (p.0 - mx))
    });
    sxy / sxx
}

/// max_i ||x_i(k) - x_0(k)|| of an `ftc sim` run of `sc`.
pub fn run_track(sc: &Scenario) -> Vec<f64> {
    let mut t = Track::default();
    let _ = ftc_sim::run(sc, &mut t);
    t.worst
}
