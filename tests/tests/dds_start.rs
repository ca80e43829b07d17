//! Realtime step 0 (issue 11): fixed only once every node of the graph is
//! READY (the relay publishes it on /ftc/start_time, the agents wait for
//! it), so a graph that does not come up fails before step 0 with the
//! missing nodes named and nothing stepped; `-p start_time_ns:=T` fixes it
//! by hand; launch.json's run_seconds measures steps 0..end.

use std::time::{SystemTime, UNIX_EPOCH};

use ftc_tests::{assert_launched, json, launch, read, temp_dir};

/// `ftc launch` of the paper's example, realtime at 10 ms, with `extra`.
fn realtime(out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["--mode", "realtime", "--period-ms", "10"];
    args.extend_from_slice(extra);
    launch("paper", out, &args)
}

/// `run` in a fresh `temp_dir(name)`: the run's output directory.
fn run_dir(name: &str) -> std::path::PathBuf {
    temp_dir(name).join("run")
}

/// A node that never appears (`--external`, nobody runs it): the launch
/// fails at the discovery timeout, naming it, before any step.
#[test]
fn a_graph_that_does_not_come_up_fails_before_step_0() {
    let out = run_dir("start-missing");
    let o = realtime(
        &out,
        &[
            "--external",
            "/follower_2/controller",
            "--discovery-timeout",
            "8",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the launch should fail: {err}");
    assert!(
        err.contains("nodes not up after 8 s: [\"/follower_2/controller\"]"),
        "{err}"
    );
    assert!(
        err.contains("stopped before step 0 (no node has run a step)"),
        "{err}"
    );
    assert!(!out.join("trajectory.csv").exists());
    // Every agent was up and waited; none was given a start time.
    for a in [
        "leader",
        "follower_1",
        "follower_2",
        "follower_3",
        "follower_4",
    ] {
        let log = read(&out.join("logs").join(format!("{a}.agent.log")));
        assert!(log.contains("waiting for the start time"), "{a}: {log}");
        assert!(!log.contains("step 0 at"), "{a}: {log}");
    }
    let relay = read(&out.join("logs/netsim.log"));
    assert!(!relay.contains("every node is up"), "{relay}");
}

/// A realtime run: every agent starts at the time the relay fixed (the
/// one in launch.json), and run_seconds is about steps x period.
#[test]
fn realtime_step_0_is_the_relays_and_run_seconds_measure_the_steps() {
    let out = run_dir("start-rt");
    let o = realtime(&out, &["--steps", "300", "--group", "agent"]);
    assert_launched(&o);
    let l = json(&out.join("launch.json"));
    let t0 = l["start_time_ns"].as_u64().expect("start_time_ns");
    // The agents' processes (--group agent) log each node's start.
    for a in ["leader", "follower_1", "follower_4"] {
        let log = read(&out.join("logs").join(format!("{a}.log")));
        assert!(
            log.contains(&format!("[/{a}/agent] step 0 at {t0} ns")),
            "{a}: {log}"
        );
    }
    let relay = read(&out.join("logs/netsim.log"));
    assert!(relay.contains(&format!("step 0 at {t0} ns")), "{relay}");
    let secs = l["run_seconds"].as_f64().unwrap();
    let nominal = 300.0 * 0.010;
    assert!(
        secs >= 0.8 * nominal && secs <= 3.0 * nominal,
        "run_seconds {secs} for 300 steps of 10 ms: {l}"
    );
    let rate = l["steps_per_second"].as_f64().unwrap();
    assert!((rate - 300.0 / secs).abs() < 1e-6 * rate, "{l}");
}

/// `-p start_time_ns:=T` (as for a node started by hand): every node
/// starts at T, the relay does not fix another.
#[test]
fn a_start_time_given_by_hand_is_kept() {
    let out = run_dir("start-given");
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let t0 = now + 12_000_000_000;
    let o = realtime(
        &out,
        &["--steps", "100", "-p", &format!("start_time_ns:={t0}")],
    );
    assert_launched(&o);
    let l = json(&out.join("launch.json"));
    assert_eq!(l["start_time_ns"].as_u64(), Some(t0), "{l}");
    let relay = read(&out.join("logs/netsim.log"));
    assert!(!relay.contains("every node is up"), "{relay}");
    let secs = l["run_seconds"].as_f64().unwrap();
    assert!((0.8..=3.0).contains(&secs), "run_seconds {secs}: {l}");
}

/// A node run by someone else (`--external`, here the agent binary started
/// by hand with the arguments of `--dry-run`, after the launch): no step
/// runs before it is up; it takes step 0 from `/ftc/start_time` as the
/// launcher's own nodes do, and the run completes.
#[test]
fn an_external_node_started_late_gets_the_same_step_0() {
    let t = temp_dir("start-external");
    let out = t.join("run");
    let d = ftc_tests::domain();
    let fqn = "/follower_1/agent";
    let common = ["--mode", "realtime", "--period-ms", "10", "--steps", "200"];
    let dry = ftc_tests::launch_cmd(&d, "paper", &common)
        .arg("--dry-run")
        .output()
        .unwrap();
    assert!(dry.status.success());
    let graph: serde_json::Value = serde_json::from_slice(&dry.stdout).unwrap();
    let node = graph
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["fqn"] == fqn)
        .unwrap();
    let args = ftc_tests::node_args(node);
    let status = t.join("status.json");
    let mut all = common.to_vec();
    all.extend(["--external", fqn, "-q"]);
    let run = ftc_tests::spawn_launch(&d, "paper", &all, &out, &status);
    // Every other node is up before the agent starts.
    ftc_tests::wait_until_up(&status, |s| {
        s["nodes"].as_u64().is_some_and(|n| s["ready"] == n - 1)
    });
    std::thread::sleep(std::time::Duration::from_secs(2));
    let log = t.join("agent.log");
    let agent = std::process::Command::new(ftc_tests::binary("agent_node"))
        .args(&args)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(std::fs::File::create(t.join("agent.err")).unwrap())
        .spawn()
        .unwrap();
    let o = run.wait_with_output().unwrap();
    assert_launched(&o);
    let mut agent = agent;
    let _ = agent.wait();
    let l = json(&out.join("launch.json"));
    let t0 = l["start_time_ns"].as_u64().unwrap();
    let text = read(&t.join("agent.err")) + &read(&log);
    assert!(text.contains(&format!("step 0 at {t0} ns")), "{text}");
    let csv = read(&out.join("trajectory.csv"));
    assert_eq!(csv.lines().count(), 1 + 5 * 200);
}
