//! The paper's numbers, checked against what loading computes.

use ftc_params::{linalg, scenario, Scenario};
use nalgebra::DMatrix;

fn paper() -> Scenario {
    ftc_params::testing::shipped("paper.yaml")
}

fn sorted_moduli(m: &DMatrix<f64>) -> Vec<(f64, f64)> {
    let mut v: Vec<(f64, f64)> = linalg::eigenvalues(m)
        .iter()
        .map(|z| (z.re, z.im))
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    v
}

#[test]
fn observer_poles_are_the_papers() {
    let sc = paper();
    let abar = scenario::abar(&sc.a, &sc.c_mat, &sc.e, &sc.m1);
    let cbar = scenario::cbar(&sc.c_mat, &sc.f, 1);
    let mut lbar = DMatrix::zeros(4, 2);
    lbar.rows_mut(0, 2).copy_from(&sc.l_obs);
    lbar.rows_mut(2, 1).copy_from(&sc.h_gain);
    lbar.rows_mut(3, 1).copy_from(&sc.m2);
    let eig = sorted_moduli(&(abar - lbar * cbar));
    for (got, want) in eig.iter().zip([0.1, 0.2, 0.3, 0.4]) {
        // The printed gains have 4 decimals.
        assert!((got.0 - want).abs() < 2e-3 && got.1.abs() < 1e-6, "{eig:?}");
    }
}

#[test]
fn controller_poles_are_the_papers() {
    let sc = paper();
    let eig = sorted_moduli(&(&sc.a - &sc.b * &sc.k_gain));
    assert!(
        (eig[0].0 - 0.4).abs() < 1e-4 && (eig[0].1 + 0.2).abs() < 1e-4,
        "{eig:?}"
    );
    assert!(
        (eig[1].0 - 0.4).abs() < 1e-4 && (eig[1].1 - 0.2).abs() < 1e-4,
        "{eig:?}"
    );
}

#[test]
fn m1_of_the_papers_f() {
    let sc = paper();
    // F = [0; 1]: F^T F = 1, M1 = -F^T = [0, -1].
    assert_eq!(sc.m1, DMatrix::from_row_slice(1, 2, &[0.0, -1.0]));
}

#[test]
fn plain_augmented_pair_has_the_unstable_pole() {
    // docs/model.md: with A_f of eq. (4) instead of eq. (31)'s Abar, one pole is ~1.29.
    let sc = paper();
    let mut af = DMatrix::zeros(4, 4);
    af.view_mut((0, 0), (2, 2)).copy_from(&sc.a);
    af.view_mut((0, 2), (2, 1)).copy_from(&sc.e);
    af[(2, 2)] = 1.0;
    af[(3, 3)] = 1.0;
    let cf = scenario::cbar(&sc.c_mat, &sc.f, 1);
    let mut lbar = DMatrix::zeros(4, 2);
    lbar.rows_mut(0, 2).copy_from(&sc.l_obs);
    lbar.rows_mut(2, 1).copy_from(&sc.h_gain);
    lbar.rows_mut(3, 1).copy_from(&sc.m2);
    let rho = linalg::spectral_radius(&(af - lbar * cf));
    assert!((rho - 1.29).abs() < 0.01, "{rho}");
}

#[test]
fn consensus_radii_and_auto_coupling() {
    let sc = paper();
    assert!(
        (sc.radii.consensus_c1 - 1.044).abs() < 1e-3,
        "{:?}",
        sc.radii
    );
    // The c minimising the radius without the network is 0.582 (radius
    // 0.776); `auto` minimises the networked loop's radius instead, whose
    // worst delay pair (3, 1) is unstable at 0.582 (docs/model.md).
    let bk = &sc.b * &sc.k_gain;
    let eigs: Vec<f64> = sc
        .l_s
        .clone()
        .symmetric_eigenvalues()
        .iter()
        .copied()
        .collect();
    let (c_undelayed, rho_undelayed) = ftc_params::scenario::best_coupling(&sc.a, &bk, &eigs);
    assert!((c_undelayed - 0.582).abs() < 1e-9, "{c_undelayed}");
    assert!((rho_undelayed - 0.776).abs() < 1e-3, "{rho_undelayed}");
    assert!(sc.coupling < 0.4, "{}", sc.coupling);
    assert!(sc.radii.network < 1.0, "{:?}", sc.radii);
    assert_eq!(
        (sc.radii.network_pair.sensor, sc.radii.network_pair.actuator),
        (3, 1)
    );
    assert!(
        (sc.radii.consensus
            - ftc_params::scenario::consensus_radius(&sc.a, &bk, &eigs, sc.coupling))
        .abs()
            < 1e-12
    );
    // The blockwise radius equals the radius of the full Kronecker matrix.
    let n_f = sc.dims.followers;
    let full = linalg::kron(&DMatrix::identity(n_f, n_f), &sc.a)
        - linalg::kron(&sc.l_s, &(&sc.b * &sc.k_gain)) * sc.coupling;
    assert!((linalg::spectral_radius(&full) - sc.radii.consensus).abs() < 1e-9);
    for (g, want) in [([1.0, 0.0, 0.0, 1.0], 1.055), ([1.0, 1.0, 1.0, 1.0], 1.149)] {
        let mut l_s = sc.l_s.clone();
        for i in 0..4 {
            l_s[(i, i)] += g[i] - sc.pinning[i];
        }
        let full = linalg::kron(&DMatrix::identity(4, 4), &sc.a)
            - linalg::kron(&l_s, &(&sc.b * &sc.k_gain));
        assert!((linalg::spectral_radius(&full) - want).abs() < 1e-3);
    }
}
