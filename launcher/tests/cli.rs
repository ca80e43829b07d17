//! The `ftc` command line: outputs, exit codes, overrides.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

use common::{assert_ok, ftc, json, repo};

fn tmp(name: &str) -> PathBuf {
    common::tmp("cli", name)
}

#[test]
fn sim_writes_outputs_and_same_seed_gives_same_bytes() {
    let (a, b) = (tmp("a"), tmp("b"));
    for d in [&a, &b] {
        let out = ftc()
            .arg("sim")
            .arg(repo().join("params/paper.yaml"))
            .arg("--out")
            .arg(d)
            .arg("-q")
            .output()
            .unwrap();
        assert_ok(&out);
    }
    for f in ["trajectory.csv", "summary.json", "packets.csv"] {
        let x = std::fs::read(a.join(f)).unwrap();
        assert!(!x.is_empty());
        assert_eq!(
            x,
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between identical runs"
        );
    }
    let summary: serde_json::Value = json(&a.join("summary.json"));
    assert_eq!(summary["steps"], 300);
    // `auto`: the c minimising the networked loop's radius (docs/model.md).
    assert!((summary["coupling"].as_f64().unwrap() - 0.195).abs() < 1e-9);
    let radii = &summary["spectral_radii"];
    assert!(
        (radii["network"].as_f64().unwrap() - 0.7926).abs() < 1e-4,
        "{radii}"
    );
    assert_eq!(radii["network_pair"], serde_json::json!([3, 1]));
    let random = radii["network_random"].as_f64().unwrap();
    assert!(
        random > radii["observer"].as_f64().unwrap() && random < 1.0,
        "{radii}"
    );
    let csv = std::fs::read_to_string(a.join("trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 300 * 5);
}

#[test]
fn steps_flag_and_overrides_apply() {
    let d = tmp("steps");
    let out = ftc()
        .args(["sim"])
        .arg(repo().join("params/paper.yaml"))
        .args([
            "--steps",
            "40",
            "--trigger",
            "periodic",
            "-p",
            "network.tau_bar:=1",
            "-q",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert_ok(&out);
    let s: serde_json::Value = json(&d.join("summary.json"));
    assert_eq!(s["steps"], 40);
    assert_eq!(s["tau_bar"], 1);
    assert_eq!(s["per_agent"][1]["trigger_law"], "periodic");
}

#[test]
fn every_invalid_file_exits_2_with_one_line_naming_the_parameter() {
    let dir = repo().join("params/invalid");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let want = ftc_tests::expected_param(&path);
        let out = ftc()
            .arg("sim")
            .arg(&path)
            .arg("--out")
            .arg(tmp("invalid"))
            .output()
            .unwrap();
        ftc_tests::assert_refused(&out, &want, &path.display().to_string());
        n += 1;
    }
    assert!(n >= 30);
}

#[test]
fn bad_arguments_exit_2() {
    let paper = repo().join("params/paper.yaml");
    // `sim paper.yaml --out /tmp/x` and one bad option.
    let on_paper = |bad: &[&'static str]| {
        let mut v = vec!["sim", paper.to_str().unwrap(), "--out", "/tmp/x"];
        v.extend_from_slice(bad);
        v
    };
    for args in [
        vec!["sim", "--out", "/tmp/x"],
        on_paper(&["-p", "nonsense"]),
        on_paper(&["-p", "trigger.eps:=abc"]),
        on_paper(&["--trigger", "sometimes"]),
        on_paper(&["--frobnicate"]),
        vec!["sim", "/nonexistent.yaml", "--out", "/tmp/x"],
    ] {
        let out = ftc().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// `--threads` is the container's: without `--container`, or not a
/// number, the launch is refused before anything starts.
#[test]
fn threads_only_with_the_container() {
    let paper = repo().join("params/paper.yaml");
    let p = paper.to_str().unwrap();
    for (args, want) in [
        (vec!["launch", p, "--threads", "2"], "--container"),
        (
            vec!["launch", p, "--group", "agent", "--threads", "2"],
            "--container",
        ),
        (
            vec!["launch", p, "--container", "--threads", "two"],
            "--threads",
        ),
    ] {
        let out = ftc().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

#[test]
fn check_reports_radii_and_c() {
    let out = ftc()
        .arg("check")
        .arg(repo().join("params/paper.yaml"))
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(
        s.contains("consensus 0.7922")
            && s.contains("network 0.7926 at (tau_s, tau_a) = (3, 1)")
            && s.contains("c = 0.195"),
        "{s}"
    );
}

/// The independent pure-Python recomputation (tests/python/check_trajectory.py)
/// of a trajectory.csv, given the scenario as `ftc export --json` writes it.
fn check_trajectory(scenario_json: &Path, trajectory: &Path) -> std::process::Output {
    Command::new("python3")
        .arg(repo().join("tests/python/check_trajectory.py"))
        .arg("--scenario")
        .arg(scenario_json)
        .arg("--trajectory")
        .arg(trajectory)
        .output()
        .expect("python3 runs")
}

/// Runs the independent pure-Python recomputation (tests/python/check_trajectory.py)
/// on a run of `scenario` with `extra` arguments.
fn independent_check(scenario: &str, extra: &[&str]) {
    let dir = tmp(&format!(
        "check-{scenario}-{}",
        extra.join("_").replace(['/', ':', '='], "-")
    ));
    let path = repo().join("params").join(format!("{scenario}.yaml"));
    let sim = ftc()
        .arg("sim")
        .arg(&path)
        .args(extra)
        .arg("-q")
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert_ok(&sim);
    let json = dir.join("scenario.json");
    let exp = ftc()
        .arg("export")
        .arg(&path)
        .args(extra.iter().filter(|a| !a.starts_with("-q")))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert_ok(&exp);
    let out = check_trajectory(&json, &dir.join("trajectory.csv"));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{scenario} {extra:?}: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for check in ["plant", "output", "faults", "observer", "trigger"] {
        assert!(text.contains(&format!("{check}:")), "{text}");
    }
}

#[test]
fn independent_recomputation_agrees() {
    independent_check("paper", &[]);
    independent_check(
        "paper",
        &["--trigger", "predictive", "-p", "control.feedforward:=true"],
    );
    independent_check("paper_tuned", &[]);
    independent_check("paper_tuned", &["--trigger", "periodic"]);
    independent_check("paper_as_printed", &[]);
    independent_check("general", &[]);
    independent_check(
        "general",
        &["--trigger", "paper", "-p", "trigger.max_silence:=9"],
    );
}

#[test]
fn independent_recomputation_catches_a_corrupted_value() {
    let dir = tmp("corrupt");
    let path = repo().join("params/paper.yaml");
    assert!(ftc()
        .arg("sim")
        .arg(&path)
        .arg("-q")
        .arg("--out")
        .arg(&dir)
        .status()
        .unwrap()
        .success());
    assert!(ftc()
        .arg("export")
        .arg(&path)
        .arg("--json")
        .arg(dir.join("s.json"))
        .status()
        .unwrap()
        .success());
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    // Change x_hat_0 of agent 2 at step 100 by 1e-6.
    let mut lines: Vec<String> = csv.lines().map(String::from).collect();
    let row = 1 + 100 * 5 + 2;
    let mut cells: Vec<String> = lines[row].split(',').map(String::from).collect();
    let v: f64 = cells[8].parse().unwrap();
    cells[8] = format!("{:?}", v + 1e-6);
    lines[row] = cells.join(",");
    std::fs::write(dir.join("bad.csv"), lines.join("\n") + "\n").unwrap();
    let out = check_trajectory(&dir.join("s.json"), &dir.join("bad.csv"));
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("step 100"));
}

/// The overrides that hold the paper's example at its worst delay pair:
/// 3 steps on every sensor link, 1 on every actuator link.
const WORST_PAIR: [&str; 8] = [
    "-p",
    "network.sensor.delay:=fixed",
    "-p",
    "network.sensor.delay_fixed:=3",
    "-p",
    "network.actuator.delay:=fixed",
    "-p",
    "network.actuator.delay_fixed:=1",
];

#[test]
fn a_loop_certified_unstable_over_the_network_is_refused() {
    // c = 0.582 minimises the radius without the network (0.776), but the
    // networked loop diverges at (tau_s, tau_a) = (3, 1).
    let out = ftc()
        .arg("sim")
        .arg(repo().join("params/paper.yaml"))
        .args(["-p", "gains.coupling:=0.582", "--out"])
        .arg(tmp("refused"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(
        err.contains("gains.coupling")
            && err.contains("networked-loop spectral radius 1.0510")
            && err.contains("(tau_s, tau_a) = (3, 1)")
            && err.contains("the largest stable c is 0.49"),
        "{err}"
    );
    // 0.49 is stable, as the message says.
    let ok = ftc()
        .arg("check")
        .arg(repo().join("params/paper.yaml"))
        .args(["-p", "gains.coupling:=0.49"])
        .output()
        .unwrap();
    assert_ok(&ok);
}

#[test]
fn an_allowed_unstable_loop_ends_early_with_exit_3_once_it_diverges() {
    let d = tmp("diverged");
    let err = ftc_tests::exit_stderr(
        ftc()
            .arg("sim")
            .arg(repo().join("params/paper_as_printed.yaml"))
            .args(["--trigger", "periodic"])
            .args(WORST_PAIR)
            .arg("--out")
            .arg(&d),
        3,
    );
    let s: serde_json::Value = json(&d.join("summary.json"));
    assert_eq!(s["diverged"], true);
    let k = s["diverged_at_step"].as_u64().unwrap();
    assert!(k > 50 && k < 300, "{k}");
    assert_eq!(s["steps"].as_u64(), Some(k + 1));
    // The outputs hold the steps that ran, the one that diverged included.
    let csv = std::fs::read_to_string(d.join("trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, 1 + (k + 1) * 5);
    // A warning first (tracking error past 1e3 times its initial maximum),
    // once, naming the agent, the step and the certified radius; then the end.
    let warn: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("may be diverging"))
        .collect();
    assert_eq!(warn.len(), 1, "{err}");
    assert!(
        warn[0].contains("follower_") && warn[0].contains("radius 1.2308"),
        "{err}"
    );
    assert!(
        err.contains(&format!("error: step {k}: the state x of follower_")),
        "{err}"
    );
    // Under the paper's own law the agents stall: it runs to the end.
    let out = ftc()
        .arg("sim")
        .arg(repo().join("params/paper_as_printed.yaml"))
        .arg("--out")
        .arg(tmp("printed"))
        .output()
        .unwrap();
    assert!(out.status.success());
}

#[test]
fn stable_loops_never_warn_of_divergence() {
    for (f, extra) in [
        ("paper", vec![]),
        ("paper_tuned", vec![]),
        ("general", vec![]),
        ("paper", vec!["--trigger", "periodic"]),
        ("paper_tuned", WORST_PAIR.to_vec()),
    ] {
        let out = ftc()
            .arg("sim")
            .arg(repo().join(format!("params/{f}.yaml")))
            .args(&extra)
            .arg("--out")
            .arg(tmp(&format!("stable-{f}")))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{f} {extra:?}: {err}");
        assert!(!err.contains("diverg"), "{f} {extra:?}: {err}");
    }
}

#[test]
fn ftc_host_refuses_bad_node_lists_with_exit_2() {
    let paper = repo().join("params/paper.yaml");
    let paper = paper.to_str().unwrap();
    let one = [
        "--node",
        "agent_node",
        "--ros-args",
        "--params-file",
        paper,
        "-p",
        "agent:=1",
    ];
    let twice = [one, one].concat();
    let cases: &[(&[&str], &str)] = &[
        (&["--node", "nope_node"], "not a node binary"),
        (&["agent_node", "--ros-args"], "expected --node"),
        (&["--node", "agent_node", "--ros-args"], "--params-file"),
        (&twice, "/follower_1/agent given twice"),
    ];
    for (args, want) in cases {
        let o = ftc().arg("host").args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
