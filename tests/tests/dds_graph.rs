//! The node suite over DDS (issue 3): lockstep equals the reference
//! simulation byte for byte, in processes and in one container; realtime
//! runs without deadline misses close to lockstep. Each test in its own
//! ROS_DOMAIN_ID and temp dir.

use std::process::Command;

use ftc_tests::{
    assert_launched, binary, check_bag, domain, launch, read, repo, sim, spawn_launch, stall,
    status_when_closed, temp_dir,
};

/// A lockstep `ftc launch` of `scenario` writes what `ftc sim` writes.
fn lockstep_equals_sim(scenario: &str, dir: &str) {
    ftc_tests::lockstep_equals_sim_in(dir, scenario, &[]);
}

#[test]
fn lockstep_paper_equals_sim_byte_for_byte() {
    lockstep_equals_sim("paper", "ls-paper");
}

#[test]
fn lockstep_general_equals_sim_byte_for_byte() {
    lockstep_equals_sim("general", "ls-general");
}

#[test]
fn container_equals_processes_and_sim() {
    let t = temp_dir("container");
    sim("paper_tuned", &t.join("sim"), &[]);
    let o = launch(
        "paper_tuned",
        &t.join("container"),
        &["--mode", "lockstep", "--container", "--plot"],
    );
    assert_launched(&o);
    ftc_tests::assert_same_run(&t.join("sim"), &t.join("container"));
    // --plot drew the run's figures.
    for fig in [
        "fig06_states_prediction",
        "fig11_tracking_errors",
        "fig12_trigger_instants",
    ] {
        let png = std::fs::read(t.join("container/figures").join(format!("{fig}.png")))
            .unwrap_or_else(|e| panic!("{fig}.png: {e}"));
        assert!(
            png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 10_000,
            "{fig}.png"
        );
        let svg = read(&t.join("container/figures").join(format!("{fig}.svg")));
        assert!(svg.contains("<svg") && svg.contains("</svg>"), "{fig}.svg");
    }
    // The recorder in the container gets the suite's messages through the
    // in-process bus; its bag holds every step.
    let v = check_bag(&t.join("container/bag"));
    for topic in [
        "/leader/state",
        "/follower_3/estimate",
        "/follower_2/packets_in",
    ] {
        assert_eq!(v["metadata_counts"][topic], 300, "{topic}");
    }
}

#[test]
fn ablations_and_overrides_reach_every_node() {
    ftc_tests::lockstep_equals_sim_in(
        "ablate",
        "paper",
        &[
            "--no-prediction",
            "--trigger",
            "predictive",
            "-p",
            "trigger.eps:=0.05",
            "--steps",
            "120",
        ],
    );
}

#[test]
fn node_binaries_refuse_bad_arguments_with_exit_2() {
    let paper = repo().join("params/paper.yaml");
    let p = paper.to_str().unwrap();
    for (bin, args, want) in [
        (
            "agent_node",
            vec!["--ros-args", "-p", "agent:=1"],
            "--params-file",
        ),
        (
            "observer_node",
            vec!["--ros-args", "--params-file", p, "-p", "agent:=9"],
            "names no agent",
        ),
        (
            "controller_node",
            vec!["--ros-args", "--params-file", p, "-p", "agent:=0"],
            "no controller",
        ),
        (
            "netsim_node",
            vec!["--ros-args", "--params-file", p, "--bogus"],
            "unknown ROS argument",
        ),
        (
            "agent_node",
            vec![
                "--ros-args",
                "--params-file",
                p,
                "-r",
                "__ns:=/follower_2",
                "-p",
                "trigger.eps:=-1.0",
            ],
            "trigger.eps",
        ),
        (
            "observer_node",
            vec!["--ros-args", "--params-file", p, "-r", "__ns:=/nobody"],
            "which agent",
        ),
        (
            "agent_node",
            vec![
                "--ros-args",
                "--params-file",
                "/no/such.yaml",
                "-p",
                "agent:=1",
            ],
            "cannot be read",
        ),
        (
            "netsim_node",
            vec!["--ros-args", "--params-file", p, "-p", "mode:=warp"],
            "'mode'",
        ),
        (
            "agent_node",
            vec!["stray", "--ros-args", "--params-file", p],
            "unexpected argument",
        ),
    ] {
        let o = ftc_tests::node_output(bin, &args, "231");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bin} {args:?}: {err}");
        assert!(err.contains(want), "{bin} {args:?}: {err}");
        assert!(!err.contains("panicked"));
    }
    // A bad scenario file too.
    let bad = repo().join("params/invalid/f_rank_deficient.yaml");
    let err = ftc_tests::exit_stderr(
        Command::new(binary("observer_node")).args([
            "--ros-args",
            "--params-file",
            bad.to_str().unwrap(),
            "-p",
            "agent:=1",
        ]),
        2,
    );
    assert!(err.contains("system.F"));
}

/// `ftc sim` of `steps` steps of paper_tuned into `t/sim`, and a lockstep
/// launch of the same without a recorder into `t/dds`, started in a domain
/// of its own: the domain, the launch and its status file.
fn simulate_and_launch(
    t: &std::path::Path,
    steps: &str,
) -> (ftc_tests::Domain, std::process::Child, std::path::PathBuf) {
    sim("paper_tuned", &t.join("sim"), &["--steps", steps]);
    let d = domain();
    let status = t.join("status.json");
    let child = spawn_launch(
        &d,
        "paper_tuned",
        &["--mode", "lockstep", "--no-record", "-q", "--steps", steps],
        &t.join("dds"),
        &status,
    );
    (d, child, status)
}

/// Lockstep flow control: the launcher's collector is frozen (SIGSTOP) for
/// 2 s in the middle of a run, long enough for ~400 steps, while every
/// writer keeps only the last 64 samples. The relay waits for the collector
/// (at most 32 steps ahead of its last complete step), so no row is lost and
/// the result still equals `ftc sim`. It also checks that a process stopped
/// and continued (Ctrl-Z, fg) keeps a live DDS participant: upstream RustDDS
/// ended its event loops on the EINTR this gives (third_party/README.md).
#[test]
fn a_stalled_collector_loses_no_row() {
    use std::time::Duration;
    let t = temp_dir("stalled-collector");
    let (_d, child, status) = simulate_and_launch(&t, "1000");
    status_when_closed(&status, 100);
    stall(child.id(), Duration::from_secs(2));
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "launch failed after the collector stalled: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    ftc_tests::assert_same_run(&t.join("sim"), &t.join("dds"));
}

/// A node process frozen (SIGSTOP) for 3 s in a lockstep run stalls the
/// graph for about three diagnostics periods: every node sends its last
/// step again each period (`republished`), and a receiver that had taken
/// the first counts the copies as `repeats`, not as rejected: the run has
/// no rejected message and still equals `ftc sim`.
#[test]
fn a_stalls_republished_copies_are_repeats_not_rejections() {
    use std::time::Duration;
    let t = temp_dir("stall-repeats");
    let (_d, child, status) = simulate_and_launch(&t, "3000");
    let fqn = "/follower_2/observer";
    let pid = status_when_closed(&status, 100)["pids"][fqn]
        .as_u64()
        .unwrap_or_else(|| panic!("no pid of {fqn} in the status"));
    stall(pid as u32, Duration::from_secs(3));
    let o = child.wait_with_output().unwrap();
    assert_launched(&o);
    ftc_tests::assert_same_run(&t.join("sim"), &t.join("dds"));
    let l = ftc_tests::json(&t.join("dds").join("launch.json"));
    let nodes = l["node_counters"].as_object().unwrap();
    let sum = |k: &str| -> u64 { nodes.values().map(|c| c[k].as_u64().unwrap_or(0)).sum() };
    assert!(sum("republished") > 0, "no node republished: {nodes:?}");
    assert!(sum("repeats") > 0, "no copy counted as a repeat: {nodes:?}");
    assert_eq!(l["rejected_messages"], 0, "{nodes:?}");
}

/// Realtime, a graph slower than its period: 64 followers (195 nodes) in
/// one container thread at 0.2 ms a step, so 1000 steps scheduled over
/// 0.2 s take longer (every message still arrives: the bus does not drop,
/// and the leader, alone ahead, stays within the collector's window).
/// launch.json's CPU time is counted until the run is done, the end of
/// `run_seconds`: before, it stopped at the last step's scheduled time,
/// and such a graph showed at most the cores times the period per step.
#[test]
fn a_realtime_graph_behind_its_period_has_its_cpu_counted_until_the_end() {
    let t = temp_dir("rt-behind");
    let s = ftc_tests::ring_chords_scenario(&t, 64);
    let d = domain();
    let out = t.join("run");
    let o = ftc_tests::launch_cmd(&d, s.to_str().unwrap(), &["--container"])
        .args([
            "--mode",
            "realtime",
            "--period-ms",
            "0.2",
            "--steps",
            "1000",
        ])
        .args(["--no-record", "-q", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_launched(&o);
    let l = ftc_tests::json(&out.join("launch.json"));
    let r = &l["resources"];
    let run_ns = (l["run_seconds"].as_f64().unwrap() * 1e9) as u64;
    let t0 = l["start_time_ns"].as_u64().unwrap();
    let scheduled_end = t0 + 1000 * 200_000;
    let (from, to) = (r["from_ns"].as_u64().unwrap(), r["to_ns"].as_u64().unwrap());
    // Behind its period: the run ended well after its last scheduled step.
    assert!(
        t0 + run_ns > scheduled_end + 200_000_000,
        "the graph kept up with 0.2 ms steps (run_seconds {}): {r}",
        l["run_seconds"]
    );
    // Sampled from step 0 (the start margin before it at most) to the end.
    assert!(
        from <= t0 + 50_000_000 && t0.saturating_sub(from) <= 1_000_000_000,
        "{r}, t0 {t0}"
    );
    assert!(
        to + 50_000_000 >= t0 + run_ns,
        "CPU counted until {} ms after step 0, the run ended {} ms after it: {r}",
        (to as i64 - t0 as i64) / 1_000_000,
        run_ns / 1_000_000
    );
}
