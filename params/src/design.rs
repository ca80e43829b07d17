//! Gain design for new scenarios: LQR by value iteration of the discrete
//! Riccati equation, and the observer gain Lbar of eq. (31) as its dual.
//! Used by `ftc design`; never at run time.

use nalgebra::DMatrix;

/// K = (R + B^T P B)^-1 B^T P A, P the stabilising solution of the DARE.
/// Returns None if the iteration does not converge (e.g. (A, B) not stabilisable).
pub fn lqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Option<DMatrix<f64>> {
    let mut p = q.clone();
    for _ in 0..100_000 {
        let s = r + b.transpose() * &p * b;
        let k = s.try_inverse()? * b.transpose() * &p * a;
        let next = q + a.transpose() * &p * a - a.transpose() * &p * b * &k;
        let diff = (&next - &p).amax();
        p = next;
        if !p.iter().all(|x| x.is_finite()) {
            return None;
        }
        if diff <= 1e-13 * p.amax().max(1.0) {
            let s = r + b.transpose() * &p * b;
            return Some(s.try_inverse()? * b.transpose() * &p * a);
        }
    }
    None
}

/// A gain L with A - L C stable: the dual LQR problem.
pub fn observer_gain(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Option<DMatrix<f64>> {
    lqr(&a.transpose(), &c.transpose(), q, r).map(|k| k.transpose())
}

/// The observer gain Lbar of eq. (31)'s (Abar, Cbar) with Q = I, R = I
/// (the suite's default design).
pub fn default_observer_gain(abar: &DMatrix<f64>, cbar: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let (dim, p) = (abar.nrows(), cbar.nrows());
    observer_gain(
        abar,
        cbar,
        &DMatrix::identity(dim, dim),
        &DMatrix::identity(p, p),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::spectral_radius;

    #[test]
    fn lqr_stabilises() {
        let a = DMatrix::from_row_slice(2, 2, &[1.1, 0.3, 0.0, 0.9]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let k = lqr(&a, &b, &DMatrix::identity(2, 2), &DMatrix::identity(1, 1)).unwrap();
        assert!(spectral_radius(&(&a - &b * &k)) < 1.0);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let l = observer_gain(&a, &c, &DMatrix::identity(2, 2), &DMatrix::identity(1, 1)).unwrap();
        assert!(spectral_radius(&(&a - &l * &c)) < 1.0);
    }
}

/// Gains designed for the system (system.*) of a parameter map.
#[derive(Debug, Clone)]
pub struct Design {
    pub k_gain: DMatrix<f64>,
    /// Rows L (n), H (qa), M2 (qs).
    pub lbar: DMatrix<f64>,
    pub controller_radius: f64,
    pub observer_radius: f64,
}

/// Reads system.* from `map` and designs K (LQR, Q = I, R = I) and Lbar
/// (dual LQR on eq. (31)'s (Abar, Cbar), Q = I, R = I).
pub fn design_from_map(map: &crate::ParamMap) -> Result<Design, crate::ParamError> {
    use crate::reader::Reader;
    use crate::scenario::{abar, cbar, mat};
    use crate::ParamError;
    let r = Reader::new(map);
    let n = r.usize_min("system.n", None, 1)?;
    let m = r.usize_min("system.m", None, 1)?;
    let p = r.usize_min("system.p", None, 1)?;
    let qa = r.usize_min("system.qa", None, 1)?;
    let qs = r.usize_min("system.qs", None, 1)?;
    let a = mat(&r, "system.A", n, n, "n x n")?;
    let b = mat(&r, "system.B", n, m, "n x m")?;
    let c = mat(&r, "system.C", p, n, "p x n")?;
    let e = mat(&r, "system.E", n, qa, "n x qa")?;
    let f = mat(&r, "system.F", p, qs, "p x qs")?;
    if crate::linalg::rank(&f) < qs {
        return Err(ParamError::new(
            "system.F",
            "must have full column rank".into(),
        ));
    }
    let m1 = -((f.transpose() * &f).try_inverse().expect("full rank") * f.transpose());
    let k_gain =
        lqr(&a, &b, &DMatrix::identity(n, n), &DMatrix::identity(m, m)).ok_or_else(|| {
            ParamError::new("system.B", "(A, B) is not stabilisable: no LQR gain".into())
        })?;
    let ab = abar(&a, &c, &e, &m1);
    let cb = cbar(&c, &f, qa);
    let lbar = default_observer_gain(&ab, &cb).ok_or_else(|| {
        ParamError::new(
            "system.C",
            "(Abar, Cbar) of eq. (31) is not detectable: no observer gain".into(),
        )
    })?;
    Ok(Design {
        controller_radius: crate::linalg::spectral_radius(&(&a - &b * &k_gain)),
        observer_radius: crate::linalg::spectral_radius(&(&ab - &lbar * &cb)),
        k_gain,
        lbar,
    })
}

/// K and c designed for the networked loop (`ftc design --network`).
#[derive(Debug, Clone)]
pub struct NetworkDesign {
    pub k_gain: DMatrix<f64>,
    /// The LQR weight Q = q I (R = I) that gave K, or None.
    pub q: Option<f64>,
    /// K came from the pattern search (else: LQR, or the scenario's own).
    pub searched: bool,
    pub coupling: f64,
    /// The loop's worst radius over the delay pairs (observer excluded).
    pub loop_radius: f64,
    pub pair: crate::netloop::DelayPair,
}

/// Trials of the pattern search in `design_for_network`.
pub const PATTERN_EVALS: usize = 120;

/// LQR weights tried: Q = q I, R = I, q = 10^-3 .. 10^3 by half decades.
pub const NETWORK_Q: [f64; 13] = [
    1e-3, 3.16e-3, 1e-2, 3.16e-2, 0.1, 0.316, 1.0, 3.16, 10.0, 31.6, 100.0, 316.0, 1000.0,
];

/// Searches K and c for the smallest worst radius of the networked loop
/// over `pairs`: every candidate K (LQR with Q = q I over `NETWORK_Q`, and
/// the scenario's own K) scored on a coarse grid of c (step 0.02); then a
/// pattern search on the entries of the best K (c on a grid of 0.05; steps
/// from a fifth of its largest entry, halved when no move helps; at most
/// `PATTERN_EVALS` trials); the scenario's K, the two
/// best LQR gains and the searched K get the full `best_coupling`, and the
/// smallest radius wins (never worse than the scenario's own K).
pub fn design_for_network(
    sc: &crate::Scenario,
    pairs: &[crate::netloop::DelayPair],
) -> NetworkDesign {
    use crate::netloop::NetLoop;
    let (n, m) = (sc.dims.n, sc.dims.m);
    let loop_of = |k: &DMatrix<f64>| NetLoop::of_gain(sc, k);
    // The worst radius at the best c of a coarse grid (step 1 / steps).
    let coarse_at = |k: &DMatrix<f64>, steps: u32| {
        let nl = loop_of(k);
        let mut best = nl.worst(1.0, pairs);
        for j in 1..steps {
            if let Some(w) = nl.worst_below(j as f64 / steps as f64, pairs, best.0, best.1) {
                best = w;
            }
        }
        best.0
    };
    let coarse = |k: &DMatrix<f64>| coarse_at(k, 50);
    let mut cands: Vec<(Option<f64>, DMatrix<f64>)> = vec![(None, sc.k_gain.clone())];
    for q in NETWORK_Q {
        let qm = DMatrix::identity(n, n) * q;
        if let Some(k) = lqr(&sc.a, &sc.b, &qm, &DMatrix::identity(m, m)) {
            cands.push((Some(q), k));
        }
    }
    let mut scored: Vec<(f64, usize)> = cands
        .iter()
        .enumerate()
        .map(|(i, (_, k))| (coarse(k), i))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut finalists: Vec<(Option<f64>, DMatrix<f64>)> = vec![cands[0].clone()];
    for &(_, i) in scored.iter().take(2) {
        if i != 0 {
            finalists.push(cands[i].clone());
        }
    }
    // Pattern search from the best candidate (c on a grid of 0.05, at
    // most PATTERN_EVALS trials).
    let (_, first) = scored[0];
    let mut k = cands[first].1.clone();
    let mut score = coarse_at(&k, 20);
    let mut step = 0.2 * k.amax().max(1e-3);
    let mut evals = 0;
    while evals < PATTERN_EVALS {
        let mut moved = false;
        for idx in 0..k.len() {
            for sign in [1.0, -1.0] {
                let mut trial = k.clone();
                trial[idx] += sign * step;
                evals += 1;
                let r = coarse_at(&trial, 20);
                if r < score {
                    (score, k, moved) = (r, trial, true);
                }
            }
        }
        if !moved {
            step *= 0.5;
            if step < 1e-4 * k.amax().max(1e-3) {
                break;
            }
        }
    }
    finalists.push((None, k));
    let mut best: Option<NetworkDesign> = None;
    for (i, (q, k)) in finalists.into_iter().enumerate() {
        let (coupling, loop_radius, pair) = loop_of(&k).best_coupling(pairs);
        if best.as_ref().is_none_or(|b| loop_radius < b.loop_radius) {
            best = Some(NetworkDesign {
                k_gain: k,
                q,
                searched: i > 0 && q.is_none(),
                coupling,
                loop_radius,
                pair,
            });
        }
    }
    best.expect("the scenario's own K is a finalist")
}
