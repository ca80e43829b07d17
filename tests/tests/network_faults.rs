//! Network faults (issue 6): a sweep of loss 0-50% (Bernoulli and bursts)
//! with reordering and duplication keeps the closed loop bounded on the
//! paper's example and on the other shipped system; over DDS, with heavy
//! reordering and duplication, no agent ever applies an older control
//! sequence after a newer one.

use std::process::Command;

use ftc_tests::{assert_ok, bag_fields, binary, json, launch_cmd, repo, temp_dir};

#[test]
fn loss_sweep_stays_bounded() {
    for (scenario, bound) in [("paper_tuned", 10.0), ("general", 10.0)] {
        let out = temp_dir(&format!("sweep-{scenario}"));
        let o = Command::new(binary("ftc"))
            .arg("sweep")
            .arg(repo().join("params").join(format!("{scenario}.yaml")))
            .args([
                "--seeds",
                "3",
                "--reorder",
                "0.1",
                "--duplicate",
                "0.05",
                "-q",
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert_ok(&o);
        // The curves: a PNG (its signature) and an SVG with the three panels.
        let png = std::fs::read(out.join("sweep.png")).unwrap();
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 10_000);
        let svg = std::fs::read_to_string(out.join("sweep.svg")).unwrap();
        for t in ["after settling", "over the run", "follower transmissions"] {
            assert!(svg.contains(t), "sweep.svg has no panel '{t}'");
        }
        let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
        let rows: Vec<Vec<String>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(String::from).collect())
            .collect();
        assert_eq!(rows.len(), 2 * 7 * 3);
        for r in &rows {
            let loss: f64 = r[1].parse().unwrap();
            let dropped: f64 = r[3].parse().unwrap();
            let max_err: f64 = r[6].parse().unwrap();
            assert!(
                max_err.is_finite() && max_err < bound,
                "{scenario} {r:?}: max tracking error {max_err}"
            );
            if r[0] == "bernoulli" {
                // Thousands of packets per run: the drop rate follows the loss.
                assert!((dropped - loss).abs() < 0.06, "{scenario} {r:?}");
            }
            if loss == 0.0 {
                assert_eq!(dropped, 0.0);
            }
        }
    }
}

#[test]
fn over_dds_no_control_sequence_is_applied_out_of_order() {
    let ftc_tests::RunDirs { d, out, .. } = ftc_tests::run_dirs("order");
    let o = launch_cmd(
        &d,
        "paper_tuned",
        &[
            "--mode",
            "lockstep",
            "-q",
            "-p",
            "network.reorder:=0.4",
            "-p",
            "network.duplicate:=0.3",
            "-p",
            "network.loss:=0.2",
            "--out",
        ],
    )
    .arg(&out)
    .output()
    .unwrap();
    assert_ok(&o);
    let s: serde_json::Value = json(&out.join("summary.json"));
    let arr = &s["overall"]["actuator_arrivals"];
    assert!(
        arr["stale"].as_u64().unwrap() > 0,
        "reordering must make stale arrivals: {arr}"
    );
    assert!(
        arr["duplicate"].as_u64().unwrap() > 0,
        "duplication must make duplicates: {arr}"
    );
    for i in 1..=4 {
        let rows = bag_fields(
            &out.join("bag"),
            &format!("/follower_{i}/output"),
            "step,control_stamp,control_index",
        );
        assert_eq!(rows.len(), 300);
        let mut last = -1i64;
        for r in rows {
            let (step, stamp, idx) = (r[0], r[1], r[2]);
            assert!(
                stamp >= last,
                "follower {i} step {step}: applied sequence {stamp} after {last}"
            );
            assert!(
                stamp < step || stamp == -1,
                "follower {i} step {step}: sequence from the future ({stamp})"
            );
            if stamp >= 0 {
                assert_eq!(idx, (step - stamp).min(3), "eq. 18 at step {step}");
            }
            last = stamp;
        }
    }
}
