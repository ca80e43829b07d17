//! `network_certificate: false`: no networked-loop certificate (for graphs
//! too large to take its matrix apart), auto minimises the undelayed
//! consensus radius, and the network check is the only one skipped.

use ftc_params::{parse_overrides, Scenario};

fn load(over: &[&str]) -> Result<Scenario, String> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
    let map = parse_overrides(over.iter().copied()).unwrap();
    Scenario::load(&path, &map).map_err(|e| e.to_string())
}

#[test]
fn without_the_certificate_auto_is_the_undelayed_optimum() {
    let sc = load(&["network_certificate:=false"]).unwrap();
    assert!(sc.radii.network.is_nan() && sc.radii.network_loop.is_nan());
    // The paper's undelayed optimum (paper_numbers.rs: 0.582, 0.776).
    assert!((sc.coupling - 0.582).abs() < 1e-9, "{}", sc.coupling);
    assert!((sc.radii.consensus - 0.776).abs() < 1e-3);
    assert!(
        sc.coupling_note().contains("not certified"),
        "{}",
        sc.coupling_note()
    );
    // With it (the default), auto is the networked optimum.
    let with = load(&[]).unwrap();
    assert!((with.coupling - 0.195).abs() < 1e-9);
    assert!(with.radii.network < 1.0);
}

#[test]
fn only_the_network_check_is_skipped() {
    // c = 0.6 diverges over the network: refused with the certificate,
    // loaded without it.
    let e = load(&["gains.coupling:=0.6"]).unwrap_err();
    assert!(e.contains("networked-loop spectral radius"), "{e}");
    assert!(load(&["gains.coupling:=0.6", "network_certificate:=false"]).is_ok());
    // The undelayed consensus check still refuses c = 1.
    let e = load(&["gains.coupling:=1.0", "network_certificate:=false"]).unwrap_err();
    assert!(e.contains("consensus spectral radius"), "{e}");
    let e = load(&["network_certificate:=maybe"]).unwrap_err();
    assert!(e.contains("network_certificate"), "{e}");
}

/// `certified_coupling` (what `ftc launch` gives the nodes it starts): that
/// c, no certificate again, the file's coupling mode; the other checks stay,
/// and it must be a number > 0.
#[test]
fn a_certified_coupling_is_taken_without_certifying_again() {
    let with = load(&[]).unwrap();
    let c = format!("certified_coupling:={:?}", with.coupling);
    let sc = load(&[&c]).unwrap();
    assert_eq!(sc.coupling.to_bits(), with.coupling.to_bits());
    assert_eq!(sc.coupling_mode, with.coupling_mode);
    assert!(sc.radii.network.is_nan() && sc.radii.network_loop.is_nan());
    assert_eq!(sc.radii.observer.to_bits(), with.radii.observer.to_bits());
    assert_eq!(sc.radii.consensus.to_bits(), with.radii.consensus.to_bits());
    // Still checked: c = 1 breaks the undelayed consensus.
    let e = load(&["certified_coupling:=1.0"]).unwrap_err();
    assert!(e.contains("consensus spectral radius"), "{e}");
    for bad in ["certified_coupling:=0.0", "certified_coupling:=-0.2"] {
        let e = load(&[bad]).unwrap_err();
        assert!(e.contains("certified_coupling") && e.contains("> 0"), "{e}");
    }
    let e = load(&["certified_coupling:=auto"]).unwrap_err();
    assert!(e.contains("certified_coupling"), "{e}");
}

/// When no c works, the refusal says so: with `coupling: auto` it must not
/// tell the user to "use 'auto'" (it did), with a fixed c it still does.
/// The paper's system with A scaled by 1.5 (eigenvalues 1.2 and -0.15):
/// the observer and A - B K stay stable, but the spread of the paper
/// graph's L_s eigenvalues leaves no c in (0, 1] with a consensus radius
/// below 1 (the best is about 1.18).
#[test]
fn auto_that_finds_no_c_does_not_point_to_auto() {
    let a = "system.A:=[0.3, 0.45, 0.9, 0.75]";
    for cert in ["network_certificate:=true", "network_certificate:=false"] {
        let e = load(&[a, cert]).unwrap_err();
        assert!(e.contains("consensus spectral radius"), "{e}");
        assert!(!e.contains("use 'auto'"), "{e}");
        assert!(e.contains("found none below 1"), "{e}");
        assert!(e.contains("ftc design --network"), "{e}");
    }
    let e = load(&[a, "gains.coupling:=0.5"]).unwrap_err();
    assert!(e.contains("consensus spectral radius"), "{e}");
    assert!(e.contains("use 'auto'"), "{e}");
    // Loaded anyway when asked to.
    assert!(load(&[a, "allow_unstable:=true"]).is_ok());
}
