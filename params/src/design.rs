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
    let dim = n + qa + qs;
    let lbar = observer_gain(
        &ab,
        &cb,
        &DMatrix::identity(dim, dim),
        &DMatrix::identity(p, p),
    )
    .ok_or_else(|| {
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
