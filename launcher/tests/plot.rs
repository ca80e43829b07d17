//! `ftc plot`, `ftc report` and `ftc sim --plot`: every figure is written
//! as a PNG of the expected size and an SVG carrying its title; bad run
//! directories are refused with exit code 2 and a one-line error.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

use common::{ftc, repo};

fn tmp(name: &str) -> PathBuf {
    common::tmp("plot", name)
}

fn run(cmd: &mut Command) -> Output {
    common::run_ok(cmd)
}

/// (width, height) from a PNG's IHDR chunk.
fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(b.len() > 1000, "{} is too small", path.display());
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&b[12..16], b"IHDR", "{}", path.display());
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

/// Checks DIR/<file>.png (size) and DIR/<file>.svg (contains `title`);
/// the SVG's text.
fn check_figure(dir: &Path, file: &str, title: &str, size: (u32, u32)) -> String {
    let png = dir.join(format!("{file}.png"));
    assert_eq!(png_size(&png), size, "{}", png.display());
    let svg_path = dir.join(format!("{file}.svg"));
    let svg = std::fs::read_to_string(&svg_path)
        .unwrap_or_else(|e| panic!("{}: {e}", svg_path.display()));
    assert!(svg.contains("<svg"), "{} is not SVG", svg_path.display());
    assert!(
        svg.contains(title),
        "{} does not contain its title {title:?}",
        svg_path.display()
    );
    svg
}

const PAPER_FIGURES: [(&str, &str); 10] = [
    ("fig03_delays", "Fig. 3: network delay per agent, paper"),
    (
        "fig04_faults",
        "Fig. 4: injected faults (solid) and their estimates (dashed), paper",
    ),
    (
        "fig05_states_no_prediction",
        "Fig. 5: states without prediction, paper",
    ),
    (
        "fig06_states_prediction",
        "Fig. 6: states with prediction, paper",
    ),
    (
        "fig07_outputs_no_prediction_no_ftc",
        "Fig. 7: outputs without prediction and without FTC (left) vs the full scheme (right), paper",
    ),
    (
        "fig08_outputs_no_delay_comp",
        "Fig. 8: outputs without delay compensation (left) vs the full scheme (right), paper",
    ),
    (
        "fig09_outputs_no_ftc",
        "Fig. 9: outputs without fault tolerance (left) vs the full scheme (right), paper",
    ),
    (
        "fig10_outputs_compensated",
        "Fig. 10: compensated outputs (the full scheme), paper",
    ),
    (
        "fig11_tracking_errors",
        "Fig. 11: tracking errors ||x_i - x_0|| per follower, paper",
    ),
    (
        "fig12_trigger_instants",
        "Fig. 12: event-trigger firing instants per agent, paper",
    ),
];

#[test]
fn report_on_paper_writes_runs_figures_and_markdown() {
    let d = tmp("report");
    run(ftc()
        .arg("report")
        .arg(repo().join("params/paper.yaml"))
        .arg("--out")
        .arg(&d)
        .arg("-q"));
    let runs = [
        "main",
        "no_prediction",
        "no_prediction_no_ftc",
        "no_delay_comp",
        "no_ftc",
        "periodic",
    ];
    for r in runs {
        for f in ["trajectory.csv", "packets.csv", "summary.json"] {
            assert!(d.join("runs").join(r).join(f).is_file(), "runs/{r}/{f}");
        }
    }
    let md = std::fs::read_to_string(d.join("report.md")).unwrap();
    for r in runs {
        assert!(md.contains(&format!("\n| {r} | `")), "no table row for {r}");
    }
    // The main run of paper.yaml (c = 0.195, certified over the network):
    // 1173 of 1200 follower-steps, 1 stall.
    assert!(
        md.contains("| main | `-` | 1173 / 1200 (97.8%) |"),
        "main row: {md}"
    );
    assert!(md.contains("| periodic | `--trigger periodic` | 1200 / 1200 (100.0%) |"));
    let figs = d.join("figures");
    for (file, title) in PAPER_FIGURES {
        check_figure(&figs, file, title, (1200, 700));
        assert!(
            md.contains(&format!("](figures/{file}.png)")),
            "report.md does not embed {file}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn plot_draws_a_general_run_with_other_dimensions() {
    let d = tmp("general");
    let run_dir = d.join("run");
    run(ftc()
        .arg("sim")
        .arg(repo().join("params/general.yaml"))
        .arg("--out")
        .arg(&run_dir)
        .arg("-q"));
    let figs = d.join("figs");
    let out = run(ftc().arg("plot").arg(&run_dir).arg("--out").arg(&figs));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(stdout.lines().count(), 6, "{stdout}");
    for (file, title) in [
        ("fig03_delays", "Fig. 3: network delay per agent, general"),
        (
            "fig04_faults",
            "Fig. 4: injected faults (solid) and their estimates (dashed), general",
        ),
        (
            "fig06_states_prediction",
            "Fig. 6: states with prediction, general",
        ),
        (
            "fig10_outputs_compensated",
            "Fig. 10: compensated outputs (the full scheme), general",
        ),
        (
            "fig11_tracking_errors",
            "Fig. 11: tracking errors ||x_i - x_0|| per follower, general",
        ),
        (
            "fig12_trigger_instants",
            "Fig. 12: event-trigger firing instants per agent, general",
        ),
    ] {
        check_figure(&figs, file, title, (1200, 700));
    }
    let svg = |f: &str| std::fs::read_to_string(figs.join(format!("{f}.svg"))).unwrap();
    // n = 3 states, p = 3 outputs, qa = 2, six followers.
    assert!(svg("fig06_states_prediction").contains("state x_2 of every agent"));
    assert!(svg("fig10_outputs_compensated").contains("output y_2 of every agent"));
    assert!(svg("fig04_faults").contains("follower_5, actuator fault f_a,1: sine from k = 150"));
    assert!(svg("fig12_trigger_instants").contains("follower_6"));
    assert!(svg("fig03_delays").contains("packets sent by follower_6"));

    // Without packets.csv (as `ftc launch` writes it): delays from the histograms.
    std::fs::remove_file(run_dir.join("packets.csv")).unwrap();
    let figs2 = d.join("figs2");
    run(ftc()
        .arg("plot")
        .arg(&run_dir)
        .arg("--out")
        .arg(&figs2)
        .arg("--width")
        .arg("800")
        .arg("--height")
        .arg("500")
        .arg("-q"));
    let s = check_figure(
        &figs2,
        "fig03_delays",
        "Fig. 3: network delay per agent, general",
        (800, 500),
    );
    assert!(s.contains("delay histograms"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn sim_plot_flag_names_figures_by_the_run_options() {
    let d = tmp("simplot");
    run(ftc()
        .arg("sim")
        .arg(repo().join("params/paper.yaml"))
        .arg("--no-prediction")
        .arg("--no-ftc")
        .arg("--out")
        .arg(&d)
        .arg("--plot")
        .arg("-q"));
    let figs = d.join("figures");
    check_figure(
        &figs,
        "fig05_states_no_prediction",
        "Fig. 5: states without prediction, paper",
        (1200, 700),
    );
    let svg = check_figure(
        &figs,
        "fig07_outputs_no_prediction_no_ftc",
        "Fig. 7: outputs without prediction and without FTC, paper",
        (1200, 700),
    );
    assert!(svg.contains("prediction off, delay compensation on, FTC off"));
    let _ = std::fs::remove_dir_all(&d);
}

/// Runs `ftc plot DIR` and checks: exit code 2, one line on stderr that
/// starts with "error:" and contains `needle`, no panic.
fn refused(dir: &Path, needle: &str) {
    let out = ftc().arg("plot").arg(dir).arg("-q").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{}: {err}", dir.display());
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(needle), "{err:?} does not mention {needle:?}");
    assert!(
        !dir.join("figures").exists(),
        "figures written for a bad run"
    );
}

#[test]
fn bad_run_directories_are_refused_with_exit_code_2() {
    let d = tmp("bad");
    refused(&d.join("does-not-exist"), "does not exist");

    let good = d.join("good");
    run(ftc()
        .arg("sim")
        .arg(repo().join("params/paper.yaml"))
        .arg("--steps")
        .arg("40")
        .arg("--out")
        .arg(&good)
        .arg("-q"));
    let traj = std::fs::read_to_string(good.join("trajectory.csv")).unwrap();
    let summary = std::fs::read_to_string(good.join("summary.json")).unwrap();
    let packets = std::fs::read_to_string(good.join("packets.csv")).unwrap();
    let case = |name: &str, t: Option<&str>, s: Option<&str>, p: Option<&str>| {
        let c = d.join(name);
        std::fs::create_dir_all(&c).unwrap();
        for (f, text) in [
            ("trajectory.csv", t),
            ("summary.json", s),
            ("packets.csv", p),
        ] {
            if let Some(text) = text {
                std::fs::write(c.join(f), text).unwrap();
            }
        }
        c
    };
    refused(&case("empty", None, None, None), "summary.json");
    refused(
        &case("no-trajectory", None, Some(&summary), None),
        "trajectory.csv",
    );
    refused(
        &case("bad-json", Some(&traj), Some("{\"scenario\": "), None),
        "malformed summary",
    );
    refused(
        &case("json-not-summary", Some(&traj), Some("[1, 2, 3]"), None),
        "malformed summary",
    );
    let truncated: String = traj.lines().take(20).collect::<Vec<_>>().join("\n") + "\n1,2,0.5\n";
    refused(
        &case("truncated", Some(&truncated), Some(&summary), None),
        "line 21: 3 fields",
    );
    let mut lines: Vec<String> = traj.lines().map(String::from).collect();
    let mut fields: Vec<&str> = lines[3].split(',').collect();
    fields[4] = "abc";
    lines[3] = fields.join(",");
    let bad_number = lines.join("\n");
    refused(
        &case("bad-number", Some(&bad_number), Some(&summary), None),
        "line 4: column y_0: bad number `abc`",
    );
    refused(
        &case(
            "header-only",
            Some(&format!("{}\n", lines[0])),
            Some(&summary),
            None,
        ),
        "no rows",
    );
    refused(
        &case("not-csv", Some("hello\nworld\n"), Some(&summary), None),
        "not a trajectory header",
    );
    let bad_packets = packets.replacen("sensor", "radio", 1);
    refused(
        &case(
            "bad-packets",
            Some(&traj),
            Some(&summary),
            Some(&bad_packets),
        ),
        "unknown channel",
    );

    // ftc report on a missing scenario: exit code 2 as well.
    let out = ftc()
        .arg("report")
        .arg(d.join("missing.yaml"))
        .arg("--out")
        .arg(d.join("rep"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    let _ = std::fs::remove_dir_all(&d);
}
