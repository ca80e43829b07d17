//! Load-time linear algebra on the scenario's matrices (nalgebra, dynamic
//! sizes): spectral radii, ranks, pseudo-inverses, observability. None of
//! this runs in the step loop.

use nalgebra::{Complex, DMatrix};

/// Tolerance for ranks and exact identities, relative to the matrix scale.
pub const RANK_TOL: f64 = 1e-9;

/// Eigenvalues of a square real matrix, or None if it has a number that is
/// not finite or neither nalgebra's Schur iteration (within 100 sweeps per
/// row: its `complex_eigenvalues` iterates without a bound) nor the
/// fallback [`hqr`] converges to finite eigenvalues.
pub fn try_eigenvalues(m: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    if m.nrows() == 0 {
        return Some(Vec::new());
    }
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let n = m.nrows();
    let finite = |e: &Vec<Complex<f64>>| e.iter().all(|z| z.re.is_finite() && z.im.is_finite());
    if let Some(s) = nalgebra::linalg::Schur::try_new(m.clone(), f64::EPSILON, 100 * n) {
        let e: Vec<Complex<f64>> = s.complex_eigenvalues().iter().copied().collect();
        // (nalgebra's 2 x 2 blocks can give a NaN imaginary part, its issue
        // 655; a NaN would drop out of the radius's max.)
        if finite(&e) {
            return Some(e);
        }
    }
    // nalgebra's QR iteration has no exceptional shifts and deflates a
    // subdiagonal entry only against its diagonal neighbours, with no
    // absolute floor: it stalls on matrices with repeated eigenvalues and
    // Jordan blocks at 0 (nalgebra issues 611, 764, 1528), which networked
    // loops have (delay lines; a complete graph with every follower pinned
    // repeats each block's eigenvalues N - 1 times). Those loops were
    // called unstable (radius infinite) although they are not.
    let h = nalgebra::linalg::Hessenberg::new(m.clone()).h();
    hqr(&h).filter(finite)
}

/// Eigenvalues of an upper Hessenberg matrix by the shifted QR iteration of
/// EISPACK's `hqr` (Martin, Peters and Wilkinson 1970, as in Numerical
/// Recipes): Francis double shifts, a subdiagonal entry deflated against its
/// diagonal neighbours or, where they are 0, the matrix's norm, and
/// exceptional shifts every 10 iterations. None after 60 iterations on one
/// eigenvalue.
// Indexed as the published algorithm is, so that it can be checked line by
// line against it.
#[allow(clippy::needless_range_loop)]
pub fn hqr(h: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    let n = h.nrows();
    // 1-based, as the algorithm is written: a[i][j] = h[(i - 1, j - 1)].
    let mut a = vec![vec![0.0f64; n + 1]; n + 1];
    for i in 1..=n {
        for j in 1..=n {
            a[i][j] = if i > j + 1 { 0.0 } else { h[(i - 1, j - 1)] };
        }
    }
    let mut wr = vec![0.0f64; n + 1];
    let mut wi = vec![0.0f64; n + 1];
    let mut anorm = 0.0;
    for i in 1..=n {
        for j in i.saturating_sub(1).max(1)..=n {
            anorm += a[i][j].abs();
        }
    }
    let sign = |a: f64, b: f64| if b >= 0.0 { a.abs() } else { -a.abs() };
    let mut nn = n;
    let mut t = 0.0;
    while nn >= 1 {
        let mut its = 0;
        loop {
            let mut l = nn;
            while l >= 2 {
                let mut s = a[l - 1][l - 1].abs() + a[l][l].abs();
                if s == 0.0 {
                    s = anorm;
                }
                if a[l][l - 1].abs() + s == s {
                    a[l][l - 1] = 0.0;
                    break;
                }
                l -= 1;
            }
            let mut x = a[nn][nn];
            if l == nn {
                // One root found.
                wr[nn] = x + t;
                wi[nn] = 0.0;
                nn -= 1;
            } else {
                let mut y = a[nn - 1][nn - 1];
                let mut w = a[nn][nn - 1] * a[nn - 1][nn];
                if l == nn - 1 {
                    // Two roots found.
                    let p = 0.5 * (y - x);
                    let q = p * p + w;
                    let z = q.abs().sqrt();
                    x += t;
                    if q >= 0.0 {
                        let z = p + sign(z, p);
                        wr[nn - 1] = x + z;
                        wr[nn] = x + z;
                        if z != 0.0 {
                            wr[nn] = x - w / z;
                        }
                        wi[nn - 1] = 0.0;
                        wi[nn] = 0.0;
                    } else {
                        wr[nn - 1] = x + p;
                        wr[nn] = x + p;
                        wi[nn - 1] = -z;
                        wi[nn] = z;
                    }
                    nn -= 2;
                } else {
                    if its == 60 {
                        return None;
                    }
                    if its % 10 == 0 && its > 0 {
                        // Exceptional shift.
                        t += x;
                        for (i, row) in a.iter_mut().enumerate().take(nn + 1).skip(1) {
                            row[i] -= x;
                        }
                        let s = a[nn][nn - 1].abs() + a[nn - 1][nn - 2].abs();
                        x = 0.75 * s;
                        y = x;
                        w = -0.4375 * s * s;
                    }
                    its += 1;
                    // Look for two consecutive small subdiagonal entries.
                    let mut m = nn - 2;
                    let (mut p, mut q, mut r);
                    loop {
                        let z = a[m][m];
                        let r0 = x - z;
                        let s0 = y - z;
                        p = (r0 * s0 - w) / a[m + 1][m] + a[m][m + 1];
                        q = a[m + 1][m + 1] - z - r0 - s0;
                        r = a[m + 2][m + 1];
                        let s = p.abs() + q.abs() + r.abs();
                        p /= s;
                        q /= s;
                        r /= s;
                        if m == l {
                            break;
                        }
                        let u = a[m][m - 1].abs() * (q.abs() + r.abs());
                        let v = p.abs() * (a[m - 1][m - 1].abs() + z.abs() + a[m + 1][m + 1].abs());
                        if u + v == v {
                            break;
                        }
                        m -= 1;
                    }
                    for i in (m + 2)..=nn {
                        a[i][i - 2] = 0.0;
                        if i != m + 2 {
                            a[i][i - 3] = 0.0;
                        }
                    }
                    // Double QR step on rows l..nn and columns m..nn.
                    for k in m..nn {
                        if k != m {
                            p = a[k][k - 1];
                            q = a[k + 1][k - 1];
                            r = 0.0;
                            if k != nn - 1 {
                                r = a[k + 2][k - 1];
                            }
                            x = p.abs() + q.abs() + r.abs();
                            if x != 0.0 {
                                p /= x;
                                q /= x;
                                r /= x;
                            }
                        }
                        let s = sign((p * p + q * q + r * r).sqrt(), p);
                        if s != 0.0 {
                            if k == m {
                                if l != m {
                                    a[k][k - 1] = -a[k][k - 1];
                                }
                            } else {
                                a[k][k - 1] = -s * x;
                            }
                            p += s;
                            x = p / s;
                            y = q / s;
                            let z = r / s;
                            q /= p;
                            r /= p;
                            for j in k..=nn {
                                let mut pp = a[k][j] + q * a[k + 1][j];
                                if k != nn - 1 {
                                    pp += r * a[k + 2][j];
                                    a[k + 2][j] -= pp * z;
                                }
                                a[k + 1][j] -= pp * y;
                                a[k][j] -= pp * x;
                            }
                            let mmin = nn.min(k + 3);
                            for row in a.iter_mut().take(mmin + 1).skip(l) {
                                let mut pp = x * row[k] + y * row[k + 1];
                                if k != nn - 1 {
                                    pp += z * row[k + 2];
                                    row[k + 2] -= pp * r;
                                }
                                row[k + 1] -= pp * q;
                                row[k] -= pp;
                            }
                        }
                    }
                }
            }
            if nn < 2 || l >= nn - 1 {
                break;
            }
        }
    }
    Some((1..=n).map(|i| Complex::new(wr[i], wi[i])).collect())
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

    /// Pseudo-random matrices: entries uniform in [-1, 1).
    fn random_matrix(n: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = crate::rng::Rng::new(seed);
        DMatrix::from_fn(n, n, |_, _| 2.0 * rng.uniform() - 1.0)
    }

    /// The fallback agrees with nalgebra where nalgebra converges: on 200
    /// random matrices of sizes 1..40, each eigenvalue (sorted by modulus,
    /// then argument) to 1e-8, and the spectral radius.
    #[test]
    fn hqr_agrees_with_nalgebras_schur_on_random_matrices() {
        for seed in 0..200u64 {
            let n = 1 + (seed as usize * 7) % 40;
            let m = random_matrix(n, seed);
            let key = |z: &Complex<f64>| (z.norm(), z.im);
            let sorted = |mut v: Vec<Complex<f64>>| {
                v.sort_by(|a, b| key(a).partial_cmp(&key(b)).unwrap());
                v
            };
            let want = sorted(
                nalgebra::linalg::Schur::try_new(m.clone(), f64::EPSILON, 100 * n)
                    .expect("nalgebra converges on a random matrix")
                    .complex_eigenvalues()
                    .iter()
                    .copied()
                    .collect(),
            );
            let h = nalgebra::linalg::Hessenberg::new(m.clone()).h();
            let got = sorted(hqr(&h).expect("hqr converges"));
            let scale = m.amax().max(1.0) * n as f64;
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).norm() < 1e-8 * scale,
                    "seed {seed}, n {n}: {g} vs {w}"
                );
            }
        }
    }

    /// Matrices on which nalgebra's Schur iteration stalls (cyclic
    /// permutations, as in its issue 611) and a Jordan block at 0 (a delay
    /// line) beside a stable block: the eigenvalues are still found.
    #[test]
    fn spectral_radius_where_nalgebra_stalls() {
        // The cyclic permutations of 6 and 8 elements (eigenvalues: the
        // roots of unity), and the companion matrix of x^6 - 1.5.
        for (n, c) in [(6usize, 1.0f64), (8, 1.0), (6, 1.5)] {
            let mut comp = DMatrix::zeros(n, n);
            for i in 1..n {
                comp[(i, i - 1)] = 1.0;
            }
            comp[(0, n - 1)] = c;
            let want = c.powf(1.0 / n as f64);
            if c == 1.0 {
                assert!(
                    nalgebra::linalg::Schur::try_new(comp.clone(), f64::EPSILON, 100 * n).is_none(),
                    "nalgebra converges on the cyclic permutation of {n} now: pick another case"
                );
            }
            let rho = spectral_radius(&comp);
            assert!((rho - want).abs() < 1e-9, "n {n}, c {c}: {rho}");
            let e = try_eigenvalues(&comp).unwrap();
            assert_eq!(e.len(), n);
            for z in e {
                assert!((z.norm() - want).abs() < 1e-9, "n {n}, c {c}: {z}");
                // z^n = c
                assert!(
                    (z.powu(n as u32) - Complex::new(c, 0.0)).norm() < 1e-8,
                    "{z}"
                );
            }
        }
        // A nilpotent shift (delay line) beside a stable 2 x 2 block.
        let mut m = DMatrix::zeros(8, 8);
        for i in 1..6 {
            m[(i, i - 1)] = 1.0;
        }
        m[(6, 6)] = 0.5;
        m[(6, 7)] = 0.4;
        m[(7, 6)] = -0.4;
        m[(7, 7)] = 0.5;
        m[(0, 7)] = 0.3;
        let rho = spectral_radius(&m);
        assert!((rho - (0.25f64 + 0.16).sqrt()).abs() < 1e-6, "{rho}");
    }

    /// nalgebra's issue 655: a symmetric 2 x 2 with close eigenvalues (4
    /// and 1, as Eigen finds), for which its Schur form gave a NaN
    /// imaginary part: the eigenvalues are finite and right.
    #[test]
    fn eigenvalues_of_nalgebras_issue_655() {
        let p = DMatrix::from_row_slice(2, 2, &[2.5000002, -1.4999999, -1.4999999, 2.4999998]);
        let mut e = try_eigenvalues(&p).unwrap();
        e.sort_by(|a, b| a.re.total_cmp(&b.re));
        assert!((e[0] - Complex::new(1.0000001, 0.0)).norm() < 1e-6, "{e:?}");
        assert!((e[1] - Complex::new(3.9999999, 0.0)).norm() < 1e-6, "{e:?}");
        assert!((spectral_radius(&p) - 3.9999999).abs() < 1e-6);
    }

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
