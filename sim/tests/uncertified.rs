//! A run without the networked-loop certificate (`network_certificate:
//! false`): summary.json says null for the radii it has not computed and
//! reads back.

use ftc_params::{parse_overrides, Scenario};

#[test]
fn summary_holds_null_for_the_radii_not_computed() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
    let map = parse_overrides(["network_certificate:=false", "steps:=50"]).unwrap();
    let sc = Scenario::load(&path, &map).unwrap();
    let s = ftc_sim::run(&sc, &mut ftc_sim::NoRecorder);
    let v = serde_json::to_value(&s).unwrap();
    assert!(v["spectral_radii"]["network"].is_null(), "{v}");
    assert!(v["spectral_radii"]["network_random"].is_null(), "{v}");
    assert!(v["spectral_radii"]["observer"].as_f64().unwrap() > 0.0);
    let back: ftc_sim::Summary = serde_json::from_value(v).unwrap();
    assert!(back.spectral_radii.network.is_nan());
    assert!(back.spectral_radii.network_random.is_nan());
}
