//! Realtime mode over DDS (issue 3): the paper's example at a 10 ms period
//! completes without deadline misses, its summary within stated
//! tolerances of lockstep's. Alone in its test binary, so no other DDS test
//! competes with it for the two cores while it runs against the wall clock.

use std::process::Command;

use ftc_tests::{binary, domain, repo, temp_dir};

fn sim(scenario: &str, out: &std::path::Path, extra: &[&str]) {
    let st = Command::new(binary("ftc"))
        .arg("sim")
        .arg(repo().join("params").join(format!("{scenario}.yaml")))
        .args(extra)
        .args(["-q", "--out"])
        .arg(out)
        .status()
        .unwrap();
    assert!(st.success());
}

fn launch(scenario: &str, out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    let d = domain();
    Command::new(binary("ftc"))
        .arg("launch")
        .arg(repo().join("params").join(format!("{scenario}.yaml")))
        .args(extra)
        .args(["-q", "--out"])
        .arg(out)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .unwrap()
}

fn read(p: &std::path::Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn ok(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "launch failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn realtime_10ms_has_no_deadline_misses_and_tracks_lockstep() {
    let t = temp_dir("rt");
    sim("paper", &t.join("sim"), &[]);
    let o = launch(
        "paper",
        &t.join("rt"),
        &["--mode", "realtime", "--period-ms", "10"],
    );
    ok(&o);
    let l: serde_json::Value = serde_json::from_str(&read(&t.join("rt/launch.json"))).unwrap();
    assert_eq!(l["deadline_misses"], 0, "{l}");
    assert_eq!(l["rejected_messages"], 0, "{l}");
    let a: serde_json::Value = serde_json::from_str(&read(&t.join("rt/summary.json"))).unwrap();
    let b: serde_json::Value = serde_json::from_str(&read(&t.join("sim/summary.json"))).unwrap();
    let f = |v: &serde_json::Value, k: &str| v["overall"][k].as_f64().unwrap();
    // Tolerances stated in the README: rate within 5 points, errors within 5%.
    assert!((f(&a, "transmission_rate") - f(&b, "transmission_rate")).abs() < 0.05);
    for k in ["rms_tracking_error", "max_tracking_error_settled"] {
        let (x, y) = (f(&a, k), f(&b, k));
        assert!(
            (x - y).abs() <= 0.05 * y.abs().max(0.01),
            "{k}: realtime {x} vs lockstep {y}"
        );
    }
    assert_eq!(a["steps"], 300);
}
