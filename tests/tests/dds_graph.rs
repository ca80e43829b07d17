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
    sim("paper_tuned", &t.join("sim"), &["--steps", "1000"]);
    let d = domain();
    let status = t.join("status.json");
    let child = spawn_launch(
        &d,
        "paper_tuned",
        &["--mode", "lockstep", "--no-record", "-q", "--steps", "1000"],
        &t.join("dds"),
        &status,
    );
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
