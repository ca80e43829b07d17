//! `ftc bench-dds --scale`: for each grouping (a process per node, a
//! process per agent, one container) and each number of followers N, a
//! generated ring-with-chords scenario run by `ftc launch --mode realtime`
//! (a child process of this one): deadline misses, late deliveries, the
//! time until every node is READY, CPU time per step, resident memory per
//! process; then the lockstep steps/s of the paper example per grouping,
//! with and without the recorder. A markdown table on stdout, `scale.json`
//! and the figure `scale.png` (and `.svg`) in the output directory.
//!
//! Where the numbers come from (all from the run's `launch.json`): the
//! counters are the nodes' own (/diagnostics); READY is the launcher's
//! clock from its start until the last expected READY arrived; CPU is
//! utime + stime of the launcher and every node process from
//! /proc/PID/stat, sampled by the launcher at step 0 and after the last
//! step (so discovery and shutdown are not counted), divided by the steps;
//! memory is each process's VmHWM (peak resident set) and VmRSS at step 0
//! and at the end from /proc/PID/status. In a container every node is in
//! the launcher's process.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use crate::bench::{cpu_model, median, DdsBenchArgs, Group};

/// One (grouping, N) configuration over its repeats.
struct Row {
    group: Group,
    followers: usize,
    runs: Vec<Result<Value, String>>,
}

fn num(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// The measurement of one successful run, from its launch.json.
fn metrics(l: &Value) -> Value {
    let late: u64 = l["node_counters"]
        .as_object()
        .map(|m| {
            m.values()
                .filter_map(|c| c["late_deliveries"].as_u64())
                .sum()
        })
        .unwrap_or(0);
    let r = &l["resources"];
    let procs: Vec<&Value> = r["processes"]
        .as_array()
        .map(|v| v.iter().collect())
        .unwrap_or_default();
    let hwm: Vec<f64> = procs.iter().filter_map(|p| num(&p["hwm_kb"])).collect();
    let mean_hwm = if hwm.is_empty() {
        None
    } else {
        Some(hwm.iter().sum::<f64>() / hwm.len() as f64)
    };
    let growth = procs
        .iter()
        .filter_map(|p| Some(num(&p["rss_kb_end"])? - num(&p["rss_kb_step0"])?))
        .fold(None, |m: Option<f64>, g| Some(m.map_or(g, |m| m.max(g))));
    json!({
        "nodes": l["nodes"],
        // The launcher's own process counts: it is the collector (and, in a
        // container, every node).
        "processes": l["processes"].as_u64().map(|p| p + 1),
        "deadline_misses": l["deadline_misses"],
        "late_deliveries": late,
        "ready_seconds": l["ready_seconds"],
        "run_seconds": l["run_seconds"],
        "cpu_ms_per_step": r["cpu_ms_per_step"],
        "max_rss_mb": r["max_hwm_kb"].as_f64().map(|k| k / 1024.0),
        "mean_rss_mb": mean_hwm.map(|k| k / 1024.0),
        "max_rss_growth_kb": growth,
    })
}

const FIELDS: [&str; 9] = [
    "deadline_misses",
    "late_deliveries",
    "ready_seconds",
    "run_seconds",
    "cpu_ms_per_step",
    "max_rss_mb",
    "mean_rss_mb",
    "max_rss_growth_kb",
    "processes",
];

impl Row {
    /// The row's JSON: every run, and the median of each field over the
    /// runs when every run succeeded (otherwise the first error).
    fn json(&self) -> Value {
        let ok: Vec<Value> = self
            .runs
            .iter()
            .filter_map(|r| r.as_ref().ok().map(metrics))
            .collect();
        let errors: Vec<&String> = self.runs.iter().filter_map(|r| r.as_ref().err()).collect();
        let mut row = json!({
            "group": self.group.name(),
            "followers": self.followers,
            "runs": self.runs.len(),
            "failed_runs": errors.len(),
            "ok": errors.is_empty(),
            "error": errors.first(),
            "each_run": ok,
        });
        if let Some(first) = ok.first() {
            row["nodes"] = first["nodes"].clone();
        }
        if errors.is_empty() && !ok.is_empty() {
            for f in FIELDS {
                let v: Vec<f64> = ok.iter().filter_map(|m| num(&m[f])).collect();
                row[f] = if v.len() == ok.len() {
                    json!(median(v))
                } else {
                    Value::Null
                };
            }
        }
        row
    }
}

/// Now as `YYYY-MM-DD HH:MM UTC`.
fn utc_now() -> String {
    let s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    // YYYY-MM-DDTHH:MM:SS
    let t = crate::keystore::iso8601(s);
    format!("{} {} UTC", &t[..10], &t[11..16])
}

extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

/// Runs `cmd` to its end or until `limit`: then SIGINT (the launcher stops
/// its nodes), after 15 s SIGKILL. Ok(success) or the reason it did not end.
fn run_with_limit(cmd: &mut Command, limit: Duration) -> Result<bool, String> {
    let mut child = cmd.spawn().map_err(|e| e.to_string())?;
    let t = Instant::now();
    loop {
        if let Some(st) = child.try_wait().map_err(|e| e.to_string())? {
            return Ok(st.success());
        }
        if t.elapsed() > limit {
            // SAFETY: a signal to our own child.
            unsafe { kill(child.id() as i32, 2) };
            let t2 = Instant::now();
            while t2.elapsed() < Duration::from_secs(15) {
                if child.try_wait().map_err(|e| e.to_string())?.is_some() {
                    return Err(format!(
                        "did not finish within {:.0} s",
                        limit.as_secs_f64()
                    ));
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!(
                "did not finish within {:.0} s (killed)",
                limit.as_secs_f64()
            ));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The launcher's error from its stderr: from the first `error:` line on.
fn launch_error(stderr: &str) -> String {
    let from = stderr.find("error:").unwrap_or(0);
    let msg: String = stderr[from..].trim().chars().take(1500).collect();
    if msg.is_empty() {
        "ftc launch failed (no message)".into()
    } else {
        msg
    }
}

/// `ftc scenario BASE -t ring-chords -N n --pinning every:4`, with the
/// coupling written as a number and no network certificate (both minutes
/// at large N).
fn scenario(a: &DdsBenchArgs, exe: &Path, n: usize, dir: &Path) -> Result<PathBuf, String> {
    let file = dir.join(format!("ring_chords_{n}.yaml"));
    let out = Command::new(exe)
        .arg("scenario")
        .arg(&a.base)
        .args(["-t", "ring-chords", "-N", &n.to_string(), "--pinning"])
        .arg(format!("every:{}", a.pin_every))
        .args(["--fix-coupling", "-p", "network_certificate:=false", "-o"])
        .arg(&file)
        .output()
        .map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(format!(
            "ftc scenario -N {n} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok(file)
}

/// One realtime run of `scenario` with `group`: its launch.json, or why not.
fn realtime_run(
    a: &DdsBenchArgs,
    exe: &Path,
    scenario: &Path,
    group: Group,
    dir: &Path,
    domain: u16,
) -> Result<Value, String> {
    let steps = a.steps();
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let stderr_file = dir.join("launch.stderr");
    let mut cmd = Command::new(exe);
    cmd.arg("launch")
        .arg(scenario)
        .args(["--mode", "realtime", "-q", "--period-ms"])
        .arg(a.period_ms.to_string())
        .args(["--steps", &steps.to_string(), "--discovery-timeout"])
        .arg(a.discovery_timeout.to_string())
        .args(group.launch_args())
        .arg("--out")
        .arg(dir);
    if !a.record {
        cmd.arg("--no-record");
    }
    if let Some(s) = a.stagger_ms {
        cmd.args(["--stagger-ms", &s.to_string()]);
    }
    if group == Group::Container && a.container_threads > 0 {
        cmd.args(["--threads", &a.container_threads.to_string()]);
    }
    let err = std::fs::File::create(&stderr_file).map_err(|e| e.to_string())?;
    cmd.env("ROS_DOMAIN_ID", domain.to_string())
        .stdout(Stdio::null())
        .stderr(err);
    // Discovery, the run itself three times over, the wait for the last
    // rows and the shutdown.
    let limit = Duration::from_secs_f64(
        a.discovery_timeout + 3.0 * steps as f64 * a.period_ms / 1e3 + 60.0,
    );
    let ok = run_with_limit(&mut cmd, limit);
    let stderr = std::fs::read_to_string(&stderr_file).unwrap_or_default();
    match ok {
        Ok(true) => {}
        Ok(false) => return Err(launch_error(&stderr)),
        Err(e) => {
            let tail = if stderr.contains("error:") {
                format!(": {}", launch_error(&stderr))
            } else {
                String::new()
            };
            return Err(format!("ftc launch {e}{tail}"));
        }
    }
    let text = std::fs::read_to_string(dir.join("launch.json"))
        .map_err(|e| format!("{}/launch.json: {e}", dir.display()))?;
    serde_json::from_str(&text).map_err(|e| e.to_string())
}

fn cell(v: &Value, digits: usize) -> String {
    match v.as_f64() {
        Some(x) => format!("{x:.digits$}"),
        None => "-".into(),
    }
}

/// The markdown tables of the realtime rows and the lockstep rates.
fn tables(j: &Value) -> String {
    let mut s = format!(
        "realtime, {} ms period, {} steps, recorder {}, median of {} run(s) per row{}:\n\n",
        j["period_ms"],
        j["steps"],
        if j["record"].as_bool() == Some(true) {
            "on"
        } else {
            "off"
        },
        j["repeat"],
        match j["container_threads"].as_u64() {
            Some(n) if n > 0 => format!("; the container with --threads {n}"),
            _ => String::new(),
        }
    );
    s.push_str("| grouping | N | nodes | processes | all READY (s) | deadline misses | late deliveries | CPU per step (ms) | max RSS per process (MB) | mean RSS per process (MB) | max RSS growth step 0 to end (kB) | result |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in j["realtime"].as_array().into_iter().flatten() {
        let result = if r["ok"].as_bool() == Some(true) {
            "ok".to_string()
        } else {
            let e = r["error"].as_str().unwrap_or("");
            let first: String = e
                .lines()
                .next()
                .unwrap_or("")
                .chars()
                .take(160)
                .collect::<String>()
                .replace('|', "/");
            format!(
                "FAILED ({} of {} runs): {first}",
                r["failed_runs"], r["runs"]
            )
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r["group"].as_str().unwrap_or(""),
            r["followers"],
            cell(&r["nodes"], 0),
            cell(&r["processes"], 0),
            cell(&r["ready_seconds"], 1),
            cell(&r["deadline_misses"], 0),
            cell(&r["late_deliveries"], 0),
            cell(&r["cpu_ms_per_step"], 2),
            cell(&r["max_rss_mb"], 1),
            cell(&r["mean_rss_mb"], 1),
            cell(&r["max_rss_growth_kb"], 0),
            result
        ));
    }
    let lock = j["lockstep"].as_array().cloned().unwrap_or_default();
    if !lock.is_empty() {
        s.push_str(&format!(
            "\nlockstep, {} ({} steps), median of {} run(s):\n\n",
            j["lockstep_scenario"].as_str().unwrap_or(""),
            j["steps"],
            j["repeat"]
        ));
        s.push_str("| grouping | recorder | steps/s | result |\n|---|---|---|---|\n");
        for r in &lock {
            let result = match r["error"].as_str() {
                None => "ok".to_string(),
                Some(e) => format!(
                    "FAILED: {}",
                    e.lines().next().unwrap_or("").replace('|', "/")
                ),
            };
            s.push_str(&format!(
                "| {} | {} | {} | {result} |\n",
                r["group"].as_str().unwrap_or(""),
                if r["recorder"].as_bool() == Some(true) {
                    "on"
                } else {
                    "off"
                },
                cell(&r["steps_per_second"], 0),
            ));
        }
    }
    s.push_str(&format!(
        "\nmachine: {} cores, {}; {}\n",
        j["machine"]["cores"],
        j["machine"]["cpu"].as_str().unwrap_or(""),
        j["date"].as_str().unwrap_or("")
    ));
    s
}

/// Deadline misses, late deliveries, READY time, CPU per step and peak
/// memory per process against N, one curve per grouping (a failed
/// configuration has no point).
pub fn figure(j: &Value) -> crate::plot::Figure {
    use crate::plot::{Figure, Panel, Series, Style};
    use plotters::style::RGBColor;
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
    ];
    let rows = j["realtime"].as_array().cloned().unwrap_or_default();
    let metric = |field: &str| {
        let mut series = Vec::new();
        for (g, color) in Group::ALL.iter().zip(colors) {
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r["group"].as_str() == Some(g.name()))
                .filter_map(|r| {
                    let n = r["followers"].as_f64()?;
                    Some((n.log2(), r[field].as_f64()?))
                })
                .collect();
            if rows.iter().all(|r| r["group"].as_str() != Some(g.name())) {
                continue;
            }
            series.push(Series {
                label: Some(
                    format!("--group {}", g.name()).replace("--group container", "--container"),
                ),
                color,
                style: Style::Line {
                    width: 2,
                    dashed: false,
                },
                points: pts.clone(),
            });
            series.push(Series {
                label: None,
                color,
                style: Style::Points {
                    size: 4,
                    cross: false,
                },
                points: pts,
            });
        }
        series
    };
    let panel = |title: &str, y: &str, field: &str| Panel {
        title: title.into(),
        x_label: "log2 of the number of followers N".into(),
        y_label: y.into(),
        series: metric(field),
        integer_ticks: (
            true,
            field == "deadline_misses" || field == "late_deliveries",
        ),
        ..Panel::default()
    };
    Figure {
        file: "scale".into(),
        title: format!(
            "ftc launch --mode realtime --period-ms {} --steps {}: ring with chords, N followers",
            j["period_ms"], j["steps"]
        ),
        subtitle: format!(
            "{} cores, {}; {}; a configuration that failed has no point (see the table)",
            j["machine"]["cores"],
            j["machine"]["cpu"].as_str().unwrap_or(""),
            j["date"].as_str().unwrap_or("")
        ),
        caption: "Deadline misses, late deliveries, time until every node is READY, CPU per step and peak RSS per process against N, per grouping.".into(),
        panels: vec![
            panel("deadline misses (sum over nodes)", "misses", "deadline_misses"),
            panel("late deliveries (sum over agents)", "late deliveries", "late_deliveries"),
            panel("time until every node is READY", "seconds", "ready_seconds"),
            panel("CPU per step (all processes, user + system)", "ms", "cpu_ms_per_step"),
            panel("peak RSS per process (max over processes)", "MB", "max_rss_mb"),
            panel("peak RSS per process (mean over processes)", "MB", "mean_rss_mb"),
        ],
        grid: (3, 2),
        shared_legend: true,
    }
}

/// Lockstep steps/s of the lockstep scenario per grouping, without and
/// with the recorder (median of the repeats; the error of a failed run).
fn lockstep_rates(a: &DdsBenchArgs, domain: u16) -> Vec<serde_json::Value> {
    let mut lockstep = Vec::new();
    for &g in &a.groups {
        for record in [false, true] {
            let mut rates = Vec::new();
            let mut error = None;
            for _ in 0..a.repeat() {
                match crate::bench::launch_rate(a, g, record, domain) {
                    Ok((r, _)) => rates.push(r),
                    Err(e) => {
                        error = Some(e);
                        break;
                    }
                }
            }
            eprintln!(
                "lockstep {} recorder {}: {:?}",
                g.name(),
                if record { "on" } else { "off" },
                rates.iter().map(|r| r.round()).collect::<Vec<_>>()
            );
            lockstep.push(json!({
                "group": g.name(),
                "recorder": record,
                "steps_per_second": (error.is_none() && !rates.is_empty()).then(|| median(rates.clone())),
                "each_run": rates,
                "error": error,
            }));
        }
    }
    lockstep
}

pub fn run(a: &DdsBenchArgs) -> ExitCode {
    let domain = ftc_rosnode::domain_id().unwrap_or(0);
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    if a.sizes.is_empty() || a.sizes.contains(&0) {
        eprintln!("error: --sizes needs numbers of followers >= 1");
        return ExitCode::from(2);
    }
    if !(a.period_ms > 0.0 && a.period_ms.is_finite()) {
        eprintln!("error: --period-ms must be > 0");
        return ExitCode::from(2);
    }
    let scen_dir = a.out.join("scenarios");
    if let Err(e) = std::fs::create_dir_all(&scen_dir) {
        eprintln!("error: cannot create {}: {e}", scen_dir.display());
        return ExitCode::from(1);
    }
    let mut rows = Vec::new();
    for &n in &a.sizes {
        let file = match scenario(a, &exe, n, &scen_dir) {
            Ok(f) => f,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(1);
            }
        };
        for &g in &a.groups {
            let mut row = Row {
                group: g,
                followers: n,
                runs: Vec::new(),
            };
            for r in 0..a.repeat() {
                let dir = a.out.join("runs").join(format!("{}_{n}_{r}", g.name()));
                let t = Instant::now();
                let res = realtime_run(a, &exe, &file, g, &dir, domain);
                eprintln!(
                    "{} N={n} run {}: {} ({:.0} s)",
                    g.name(),
                    r + 1,
                    match &res {
                        Ok(l) => format!(
                            "READY after {:.1} s, {} deadline misses",
                            l["ready_seconds"].as_f64().unwrap_or(f64::NAN),
                            l["deadline_misses"]
                        ),
                        Err(e) => format!("FAILED: {}", e.lines().next().unwrap_or("")),
                    },
                    t.elapsed().as_secs_f64()
                );
                row.runs.push(res);
            }
            rows.push(row);
        }
    }
    let lockstep = if a.no_lockstep {
        Vec::new()
    } else {
        lockstep_rates(a, domain)
    };
    let j = json!({
        "command": std::env::args().skip(1).collect::<Vec<_>>().join(" "),
        "date": utc_now(),
        "machine": {
            "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
            "cpu": cpu_model(),
        },
        "base": a.base,
        "pinning": format!("every:{}", a.pin_every),
        "period_ms": a.period_ms,
        "steps": a.steps(),
        "repeat": a.repeat(),
        "record": a.record,
        "discovery_timeout": a.discovery_timeout,
        "container_threads": a.container_threads,
        "realtime": rows.iter().map(Row::json).collect::<Vec<_>>(),
        "lockstep_scenario": a.scenario,
        "lockstep": lockstep,
    });
    print!("{}", tables(&j));
    let path = a.out.join("scale.json");
    if let Err(e) = std::fs::write(
        &path,
        serde_json::to_string_pretty(&j).expect("json") + "\n",
    ) {
        eprintln!("error: cannot write {}: {e}", path.display());
        return ExitCode::from(1);
    }
    if let Err(e) = crate::plot::render(&figure(&j), &a.out, (1200, 1100)) {
        eprintln!("error: {e}");
        return e.exit_code();
    }
    println!(
        "wrote {}, {}/scale.png, scale.svg, runs/",
        path.display(),
        a.out.display()
    );
    ExitCode::SUCCESS
}
