//! Crashes (issue 6): during one realtime run with --respawn, each kind of
//! node is killed with SIGKILL once (agent, observer, controller, relay,
//! recorder). The run completes; while its controller is down an agent
//! holds the last control sequence it had (u = U[min(k - k*, tau_bar)]);
//! the tracking error is back under 0.1 within 150 steps of the last
//! restart; the bag stays readable.

use std::time::{Duration, Instant};

use ftc_tests::{assert_ok, bag_fields, json, kill9, spawn_launch};

fn status(p: &std::path::Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

#[test]
fn every_kind_of_node_killed_once_and_the_run_completes() {
    let ftc_tests::RunDirs {
        d, out, status: st, ..
    } = ftc_tests::run_dirs("crash");
    let steps = 1500u64;
    let launch = spawn_launch(
        &d,
        "paper_tuned",
        &ftc_tests::realtime_respawn(&steps.to_string()),
        &out,
        &st,
    );
    let victims = [
        "/follower_1/agent",
        "/follower_2/observer",
        "/follower_3/controller",
        "/netsim",
        "/recorder",
    ];
    let mut kills: Vec<(String, u64)> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(120);
    for (n, v) in victims.iter().enumerate() {
        // Kill at steps 200, 400, ... once the previous victim is back.
        let at = 200 * (n as u64 + 1);
        let pid = loop {
            assert!(
                Instant::now() < deadline,
                "the run did not get to step {at}"
            );
            if let Some(s) = status(&st) {
                let back = s["restarts"].as_u64().unwrap_or(0) == n as u64;
                if back && s["step"].as_u64().is_some_and(|k| k >= at) {
                    if let Some(pid) = s["pids"][*v].as_u64() {
                        break pid;
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        kill9(pid);
        kills.push((v.to_string(), at));
    }
    let o = launch.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "launch failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let l: serde_json::Value = json(&out.join("launch.json"));
    for v in victims {
        assert_eq!(l["restarts"][v], 1, "{v}: {l}");
    }
    // Every step of every agent is in the trajectory.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len() as u64, 5 * steps);
    // Back on track within 150 steps of the last restart (the recorder's,
    // which does not touch the loop; the relay's is at step ~800).
    let settle = 800 + 150;
    let mut worst = 0.0f64;
    for k in settle..steps as usize {
        let leader = &rows[k * 5];
        for i in 1..5 {
            let r = &rows[k * 5 + i];
            worst = worst.max(((r[2] - leader[2]).powi(2) + (r[3] - leader[3]).powi(2)).sqrt());
        }
    }
    assert!(
        worst < 0.1,
        "max tracking error from step {settle}: {worst}"
    );
    // While /follower_3/controller was down, agent 3 held its sequence:
    // a constant stamp k*, index min(k - k*, tau_bar).
    let outs = bag_fields(
        &out.join("bag"),
        "/follower_3/output",
        "step,control_stamp,control_index",
    );
    let mut longest_hold = 0;
    let mut run = 0;
    let mut prev = -2i64;
    for r in &outs {
        let (step, stamp, idx) = (r[0], r[1], r[2]);
        if stamp >= 0 {
            assert_eq!(idx, (step - stamp).min(3), "eq. 18 at step {step}");
        }
        run = if stamp == prev { run + 1 } else { 0 };
        longest_hold = longest_hold.max(run);
        prev = stamp;
    }
    assert!(longest_hold >= 10, "no hold of the control sequence seen while the controller was down (longest {longest_hold} steps)");
    // The bag opens with both readers despite the recorder's kill -9.
    let c = ftc_tests::bag_check(&out.join("bag"));
    assert_ok(&c);
    eprintln!("kills: {kills:?}; max tracking error after step {settle}: {worst:.4}; longest hold {longest_hold} steps");
}
