//! Load-time linear algebra on the scenario's matrices (nalgebra, dynamic
//! sizes): spectral radii, ranks, pseudo-inverses, observability. None of
//! this runs in the step loop.

use nalgebra::{Complex, DMatrix};

/// Tolerance for ranks and exact identities, relative to the matrix scale.
pub const RANK_TOL: f64 = 1e-9;

/// Eigenvalues of a square real matrix, or None if it has a number that is
/// not finite or the Schur iteration does not converge within 100 sweeps
/// per row (nalgebra's `complex_eigenvalues` iterates without a bound).
pub fn try_eigenvalues(m: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    if m.nrows() == 0 {
        return Some(Vec::new());
    }
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let schur = nalgebra::linalg::Schur::try_new(m.clone(), f64::EPSILON, 100 * m.nrows())?;
    Some(schur.complex_eigenvalues().iter().copied().collect())
}

/// Eigenvalues of a square real matrix (NaN where they cannot be computed).
pub fn eigenvalues(m: &DMatrix<f64>) -> Vec<Complex<f64>> {
    try_eigenvalues(m).unwrap_or_else(|| vec![Complex::new(f64::NAN, f64::NAN); m.nrows()])
}

/// max |lambda| over the eigenvalues; infinite when they cannot be
/// computed (so an undecidable loop never passes for a stable one).
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    match try_eigenvalues(m) {
        Some(e) => e.iter().map(|z| z.norm()).fold(0.0, f64::max),
        None => f64::INFINITY,
    }
}

/// Numerical rank by SVD.
pub fn rank(m: &DMatrix<f64>) -> usize {
    if m.is_empty() {
        return 0;
    }
    let scale = m.amax().max(1.0);
    m.clone().svd(false, false).rank(RANK_TOL * scale)
}

/// Moore-Penrose pseudo-inverse.
pub fn pinv(m: &DMatrix<f64>) -> DMatrix<f64> {
    let scale = m.amax().max(1.0);
    m.clone()
        .svd(true, true)
        .pseudo_inverse(RANK_TOL * scale)
        .expect("SVD computed with both U and V^T")
}

/// Rank of the observability matrix [C; C A; ...; C A^(n-1)].
pub fn observability_rank(a: &DMatrix<f64>, c: &DMatrix<f64>) -> usize {
    let n = a.nrows();
    let p = c.nrows();
    let mut o = DMatrix::zeros(n * p, n);
    let mut block = c.clone();
    for i in 0..n {
        o.view_mut((i * p, 0), (p, n)).copy_from(&block);
        block = &block * a;
    }
    rank(&o)
}

/// Largest |m - m^T| entry.
pub fn asymmetry(m: &DMatrix<f64>) -> f64 {
    (m - m.transpose()).amax()
}

/// Kronecker product.
pub fn kron(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    a.kronecker(b)
}

/// Followers (0-based indices) that cannot be reached from the leader
/// through the pinning gains and the follower graph.
pub fn unreachable_followers(adjacency: &DMatrix<f64>, pinning: &[f64]) -> Vec<usize> {
    let n = pinning.len();
    let mut seen = vec![false; n];
    let mut stack: Vec<usize> = (0..n).filter(|&i| pinning[i] > 0.0).collect();
    for &i in &stack {
        seen[i] = true;
    }
    while let Some(i) = stack.pop() {
        for j in 0..n {
            if !seen[j] && (adjacency[(i, j)] > 0.0 || adjacency[(j, i)] > 0.0) {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    (0..n).filter(|&i| !seen[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radius_and_rank() {
        let a = DMatrix::from_row_slice(2, 2, &[0.2, 0.3, 0.6, 0.5]);
        assert!((spectral_radius(&a) - 0.8).abs() < 1e-12);
        assert_eq!(
            rank(&DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 4.0])),
            1
        );
        let b = DMatrix::from_row_slice(2, 1, &[0.1, 0.9]);
        let bp = pinv(&b);
        assert!(((&bp * &b)[(0, 0)] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reachability() {
        let adj = DMatrix::from_row_slice(3, 3, &[0., 1., 0., 1., 0., 0., 0., 0., 0.]);
        assert_eq!(unreachable_followers(&adj, &[1.0, 0.0, 0.0]), vec![2]);
    }
}
