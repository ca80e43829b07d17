//! `ftc launch --respawn`: a node killed with SIGKILL during a lockstep run
//! comes back and the run completes. Agents, observers and controllers
//! resume exactly (the launcher hands them the state they had published),
//! so the run still equals the reference simulation byte for byte; the
//! relay resumes with fresh random streams and loses what was in flight.

use std::process::Child;
use std::time::{Duration, Instant};

use ftc_tests::{domain, json, kill9, sim, spawn_launch, temp_dir};

struct Run {
    child: Child,
    status: std::path::PathBuf,
    out: std::path::PathBuf,
    _domain: ftc_tests::Domain,
}

fn start(scenario: &str, dir: &std::path::Path, steps: u64) -> Run {
    let d = domain();
    let status = dir.join("status.json");
    let out = dir.join("dds");
    let child = spawn_launch(
        &d,
        scenario,
        &[
            "--mode",
            "lockstep",
            "--respawn",
            "-q",
            "--steps",
            &steps.to_string(),
        ],
        &out,
        &status,
    );
    Run {
        child,
        status,
        out,
        _domain: d,
    }
}

/// Waits (with a timeout) until the run has closed step `k`, then returns the pid of `fqn`.
fn pid_after(run: &Run, k: u64, fqn: &str) -> u32 {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "run did not reach step {k}");
        if let Ok(text) = std::fs::read_to_string(&run.status) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
                if v["closed"].as_u64().is_some_and(|c| c >= k) {
                    return v["pids"][fqn]
                        .as_u64()
                        .unwrap_or_else(|| panic!("no pid for {fqn}: {v}"))
                        as u32;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn finish(run: Run) -> (std::path::PathBuf, serde_json::Value) {
    let o = run.child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "launch failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let l: serde_json::Value = json(&run.out.join("launch.json"));
    (run.out, l)
}

fn kill_and_compare(scenario: &str, fqn: &str, at: u64) {
    let t = temp_dir(&format!("respawn-{}", fqn.replace('/', "_")));
    let steps = 400;
    sim(scenario, &t.join("sim"), &["--steps", &steps.to_string()]);
    let run = start(scenario, &t, steps);
    let pid = pid_after(&run, at, fqn);
    kill9(pid);
    let (out, l) = finish(run);
    assert_eq!(l["restarts"][fqn], 1, "{l}");
    let a = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let b = std::fs::read_to_string(t.join("sim/trajectory.csv")).unwrap();
    assert!(
        a == b,
        "{fqn} killed at step {at}: trajectory differs from ftc sim"
    );
}

#[test]
fn killed_observer_resumes_exactly() {
    kill_and_compare("paper", "/follower_2/observer", 120);
}

#[test]
fn killed_agent_resumes_exactly() {
    kill_and_compare("paper", "/follower_3/agent", 150);
}

#[test]
fn killed_controller_resumes_exactly() {
    kill_and_compare("paper_tuned", "/follower_1/controller", 130);
}

#[test]
fn killed_leader_observer_resumes_exactly() {
    kill_and_compare("paper_tuned", "/leader/observer", 110);
}

#[test]
fn killed_relay_comes_back_and_the_run_completes() {
    let t = temp_dir("respawn-relay");
    let run = start("paper_tuned", &t, 400);
    let pid = pid_after(&run, 140, "/netsim");
    kill9(pid);
    let (out, l) = finish(run);
    assert_eq!(l["restarts"]["/netsim"], 1, "{l}");
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 400 * 5);
    let s: serde_json::Value = json(&out.join("summary.json"));
    // Still tracking after the restart.
    assert!(
        s["overall"]["max_tracking_error_settled"].as_f64().unwrap() < 0.5,
        "{s}"
    );
}
