//! Interoperability with real ROS 2 Jazzy: rclpy 7.1 on rmw_fastrtps_cpp
//! (the PyPI wheels of scripts/ros2-jazzy-env.sh) against the node suite
//! (ros2-client on RustDDS). Each test runs `ftc launch` in its own
//! ROS_DOMAIN_ID and drives one or more rclpy programs
//! (tests/python/interop_*.py) that subscribe, publish, call services or
//! replace a suite node, and print one "ok"/"FAIL" line per check.
//!
//! Order of start-up: `ftc launch` first, the rclpy programs once the
//! launcher's status file shows every suite node READY, except in
//! `rclpy_started_before_the_suite_discovers_every_endpoint`, which starts
//! an rclpy node first (as a user's `ros2 topic echo` or the ros2 daemon
//! would be). A program that must see the run from step 0 is named in
//! `--expect-node` (or `--external`), and publishes READY only once its
//! readers have matched the suite's writers; `expect_node_needs_only_ready`
//! checks that READY is all the launcher asks of such a node.
//!
//! No fixed sleeps: every wait is on a file, a process or a status with a
//! timeout. If rclpy is missing the tests fail (ros_python() says how to
//! build it); they never skip.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use ftc_tests::{binary, domain, repo, ros_env, ros_python, temp_dir, Domain};

// ------------------------------------------------------------------ processes

/// A process this test started: output to files, killed if still running
/// when dropped (so a failing test leaves nothing behind).
struct Proc {
    name: String,
    child: Child,
    out: PathBuf,
    done: Option<ExitStatus>,
}

impl Proc {
    fn spawn(name: &str, mut cmd: Command, dir: &Path) -> Proc {
        let out = dir.join(format!("{name}.log"));
        let f = std::fs::File::create(&out).expect("log file");
        let f2 = f.try_clone().expect("log file");
        cmd.stdin(Stdio::null()).stdout(f).stderr(f2);
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc {
            name: name.to_string(),
            child,
            out,
            done: None,
        }
    }

    fn running(&mut self) -> bool {
        if self.done.is_none() {
            if let Ok(Some(st)) = self.child.try_wait() {
                self.done = Some(st);
            }
        }
        self.done.is_none()
    }

    /// Waits for the process to exit (polling, with a timeout).
    fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        while self.running() {
            if Instant::now() > end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.done
    }

    /// SIGTERM (the probes' "stop, drain and check") to this process only.
    fn terminate(&mut self) {
        if self.running() {
            let _ = Command::new("kill")
                .args(["-TERM", &self.child.id().to_string()])
                .status();
        }
    }

    fn output(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.running() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Everything one test runs in its own domain and directory.
struct Rig {
    dir: PathBuf,
    domain: Domain,
    env: Vec<(String, String)>,
    t0: Instant,
}

impl Rig {
    fn new(name: &str) -> Rig {
        // Fail (not skip) without the ROS 2 environment.
        let py = ros_python();
        let env = ros_env();
        let rig = Rig {
            dir: temp_dir(&format!("interop-{name}")),
            domain: domain(),
            env,
            t0: Instant::now(),
        };
        let o = Command::new(&py)
            .args([
                "-c",
                "import rclpy, ftc_msgs.msg, numpy, yaml; print(rclpy.__file__)",
            ])
            .envs(rig.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .output()
            .expect("run python");
        assert!(
            o.status.success(),
            "rclpy / ftc_msgs / numpy / yaml do not import with {}: {}\n(run scripts/ros2-jazzy-env.sh)",
            py.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        println!(
            "[{name}] domain {}, dir {}",
            rig.domain.id,
            rig.dir.display()
        );
        rig
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn s(&self, name: &str) -> String {
        self.path(name).display().to_string()
    }

    fn elapsed(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    /// `ftc launch SCENARIO ARGS --status-file status.json` in this domain.
    fn launch(&self, scenario: &str, args: &[&str]) -> Proc {
        let mut c = Command::new(binary("ftc"));
        c.arg("launch")
            .arg(repo().join("params").join(format!("{scenario}.yaml")))
            .args(args)
            .arg("--status-file")
            .arg(self.path("status.json"))
            .env("ROS_DOMAIN_ID", self.domain.id.to_string());
        Proc::spawn("launch", c, &self.dir)
    }

    /// `launch` with `--mode MODE -q --no-record` before `args`.
    fn launch_quiet(&self, scenario: &str, mode: &str, args: &[&str]) -> Proc {
        let mut all = vec!["--mode", mode, "-q", "--no-record"];
        all.extend_from_slice(args);
        self.launch(scenario, &all)
    }

    /// `launch_quiet` of `scenario`, then `wait_suite_ready` (all but `missing`).
    fn start(&self, scenario: &str, mode: &str, args: &[&str], missing: u64) -> Proc {
        let mut launch = self.launch_quiet(scenario, mode, args);
        self.wait_suite_ready(&mut launch, missing);
        launch
    }

    /// Waits for `ftc launch` (`finish_launch`, `launch_s` seconds), then
    /// stops the probe (`finish_probe`, `probe_s`): both (exit ok, output).
    fn finish(
        &self,
        launch: &mut Proc,
        launch_s: u64,
        probe: &mut Proc,
        probe_s: u64,
    ) -> ((bool, String), (bool, String)) {
        let l = self.finish_launch(launch, Duration::from_secs(launch_s));
        (l, self.finish_probe(probe, Duration::from_secs(probe_s)))
    }

    /// Waits for a probe that ends by itself (`wait_probe`, `probe_s`
    /// seconds), then for `ftc launch`, whose result is printed, not
    /// asserted; returns the probe's (exit ok, output).
    fn probe_then_launch(
        &self,
        probe: &mut Proc,
        probe_s: u64,
        launch: &mut Proc,
    ) -> (bool, String) {
        let p = self.wait_probe(probe, Duration::from_secs(probe_s));
        println!(
            "run still going when the probe was done: {}",
            launch.running()
        );
        self.finish_launch(launch, Duration::from_secs(120));
        p
    }

    /// An rclpy program of tests/python in this domain.
    fn python(&self, name: &str, script: &str, args: &[String]) -> Proc {
        let mut c = Command::new(ros_python());
        c.arg("-u")
            .arg(repo().join("tests/python").join(script))
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .env("ROS_DOMAIN_ID", self.domain.id.to_string());
        Proc::spawn(name, c, &self.dir)
    }

    fn status(&self) -> Option<serde_json::Value> {
        let t = std::fs::read_to_string(self.path("status.json")).ok()?;
        serde_json::from_str(&t).ok()
    }

    /// Waits until the launcher has READY from every node but `missing` of
    /// them (the rclpy nodes that are still to come).
    fn wait_suite_ready(&self, launch: &mut Proc, missing: u64) {
        let what = format!("every suite node READY (all but {missing})");
        self.wait_for(&what, Duration::from_secs(90), &mut [launch], |r| {
            r.status().is_some_and(|s| {
                let ready = s["ready"].as_u64().unwrap_or(0);
                let nodes = s["nodes"].as_u64().unwrap_or(u64::MAX);
                nodes != u64::MAX && ready + missing >= nodes
            })
        });
        println!(
            "[{:6.1} s] {what}: {}",
            self.elapsed(),
            self.status().map(|s| s.to_string()).unwrap_or_default()
        );
    }

    /// Waits for `cond`, failing early if one of `watch` exits.
    fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        watch: &mut [&mut Proc],
        cond: impl Fn(&Rig) -> bool,
    ) {
        let end = Instant::now() + timeout;
        loop {
            if cond(self) {
                return;
            }
            for p in watch.iter_mut() {
                if !p.running() {
                    panic!(
                        "{} exited ({:?}) while waiting for {what}:\n{}",
                        p.name,
                        p.done,
                        p.output()
                    );
                }
            }
            if Instant::now() > end {
                let logs: Vec<String> = watch
                    .iter()
                    .map(|p| format!("--- {}:\n{}", p.name, p.output()))
                    .collect();
                panic!(
                    "timed out after {timeout:?} waiting for {what}\n{}",
                    logs.join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn wait_file(&self, file: &Path, watch: &mut [&mut Proc]) {
        let what = format!("{}", file.display());
        self.wait_for(&what, Duration::from_secs(60), watch, |_| file.exists());
    }

    /// Waits for `ftc launch` to exit; returns (success, output).
    fn finish_launch(&self, launch: &mut Proc, timeout: Duration) -> (bool, String) {
        let st = launch.wait(timeout);
        let out = launch.output();
        println!(
            "[{:6.1} s] ftc launch exited: {st:?}{}",
            self.elapsed(),
            if out.trim().is_empty() {
                String::new()
            } else {
                format!("\n{}", out.trim_end())
            }
        );
        (st.is_some_and(|s| s.success()), out)
    }

    /// Stops a probe (SIGTERM: drain and check) and returns (exit ok, output).
    fn finish_probe(&self, p: &mut Proc, timeout: Duration) -> (bool, String) {
        p.terminate();
        self.wait_probe(p, timeout)
    }

    /// Waits for a probe to exit by itself; returns (exit ok, output).
    fn wait_probe(&self, p: &mut Proc, timeout: Duration) -> (bool, String) {
        let st = p.wait(timeout);
        let out = p.output();
        println!(
            "[{:6.1} s] {} exited: {st:?}\n{}",
            self.elapsed(),
            p.name,
            out.trim_end()
        );
        (st.is_some_and(|s| s.success()), out)
    }

    fn json(&self, name: &str) -> serde_json::Value {
        let p = self.path(name);
        let t = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    }
}

/// The forger of `forged_deliveries_without_the_run_token_are_refused_and_never_applied`
/// must keep two steps ahead of a realtime run from rclpy (a forgery that
/// arrives after its step is stale, and at most 10% may be): that test runs
/// alone (write), the other tests of this file beside each other (read), so
/// that its 2 cores are not shared with five other graphs and their probes.
static GRAPHS: ftc_tests::Graphs = ftc_tests::Graphs::new();

/// The graph's nodes, as `ftc launch --dry-run` lists them.
fn graph_nodes(scenario: &str, args: &[&str]) -> Vec<String> {
    let o = ftc_tests::output_ok(
        Command::new(binary("ftc"))
            .arg("launch")
            .arg(repo().join("params").join(format!("{scenario}.yaml")))
            .args(args)
            .arg("--dry-run"),
        "ftc launch --dry-run",
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("dry-run JSON");
    v.as_array()
        .expect("a list of nodes")
        .iter()
        .map(|n| n["fqn"].as_str().expect("fqn").to_string())
        .collect()
}

fn scenario_path(name: &str) -> String {
    repo()
        .join("params")
        .join(format!("{name}.yaml"))
        .display()
        .to_string()
}

/// `extra`, then `--expect-node FQN --out RUN`: a run that waits for the
/// rclpy node `fqn` and writes its outputs to `run`.
fn expecting<'a>(fqn: &'a str, run: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = extra.to_vec();
    v.extend(["--expect-node", fqn, "--out", run.to_str().unwrap()]);
    v
}

/// An rclpy program's options: `NAME VALUE` for each (NAME, VALUE).
fn opts(pairs: &[(&str, &str)]) -> Vec<String> {
    pairs
        .iter()
        .flat_map(|(k, v)| [k.to_string(), v.to_string()])
        .collect()
}

/// The rclpy controller of follower 2 (`interop_controller.py`) in place
/// of the suite's: `ftc launch paper_tuned --mode lockstep --external
/// /follower_2/controller --out RUN LAUNCH_EXTRA` and the script with
/// `PY_EXTRA`; (launch, controller).
fn rclpy_controller_run(
    rig: &Rig,
    run: &Path,
    launch_extra: &[&str],
    py_extra: &[(&str, &str)],
) -> (Proc, Proc) {
    let mut args = vec![
        "--external",
        RCLPY_CONTROLLER,
        "--out",
        run.to_str().unwrap(),
    ];
    args.extend_from_slice(launch_extra);
    let launch = rig.start("paper_tuned", "lockstep", &args, 1);
    let scenario = scenario_path("paper_tuned");
    let (up, result) = (rig.s("controller.up"), rig.s("controller.json"));
    let mut py = vec![("--scenario", scenario.as_str()), ("--agent", "2")];
    py.extend_from_slice(py_extra);
    py.extend([("--up", up.as_str()), ("--result", result.as_str())]);
    let ctl = rig.python("controller", "interop_controller.py", &opts(&py));
    (launch, ctl)
}

/// The node `rclpy_controller_run` replaces.
const RCLPY_CONTROLLER: &str = "/follower_2/controller";

/// Prints the relay's stall warnings of a run (what a stalled step waited
/// for), for a failure's reader.
fn print_stall_warnings(run: &Path) {
    let relay_log = std::fs::read_to_string(run.join("logs/netsim.log")).unwrap_or_default();
    for line in relay_log.lines().filter(|l| l.contains("has not moved")) {
        println!("relay: {line}");
    }
}

/// The FAIL lines of a probe's output (for the assertion message).
fn fails(out: &str) -> String {
    let f: Vec<&str> = out.lines().filter(|l| l.starts_with("FAIL")).collect();
    if f.is_empty() {
        out.lines().rev().take(15).collect::<Vec<_>>().join("\n")
    } else {
        f.join("\n")
    }
}

// ------------------------------------------------------------------ 1. echo

/// An rclpy node subscribed (with the generated ftc_msgs types) to every
/// topic the suite publishes during a lockstep run of paper.yaml receives
/// exactly what trajectory.csv holds, for every step and agent: values
/// bit for bit, header.stamp = step * sample_time, header.frame_id = the
/// agent's name; packets exactly at the firings, with that step's x_hat;
/// deliveries, step-done counts and link statistics consistent with them.
#[test]
fn echo_rclpy_receives_the_lockstep_run_exactly() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("echo");
    let fqn = "/interop_echo";
    let nodes = graph_nodes("paper", &["--mode", "lockstep"]);
    let run = rig.path("run");
    let mut launch = rig.start("paper", "lockstep", &expecting(fqn, &run, &[]), 1);
    let mut probe = rig.python(
        "echo",
        "interop_echo.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--fqn", fqn),
            ("--nodes", &nodes.join(",")),
            ("--up", &rig.s("echo.up")),
            ("--result", &rig.s("echo.json")),
            ("--out", &run.display().to_string()),
        ]),
    );
    let ((launched, lout), (ok, out)) = rig.finish(&mut launch, 180, &mut probe, 120);
    assert!(launched, "ftc launch failed:\n{lout}");
    assert!(ok, "the echo probe found differences:\n{}", fails(&out));
}

// ------------------------------------------------------------------ 2. graph

/// During a realtime run, rclpy's graph API sees every suite node (with its
/// namespace) and every suite topic with its type, and the publisher and
/// subscriber counts of each topic are what `ftc topics` says (the counting
/// rule is in interop_graph.py: the table's roles, plus the probe itself).
#[test]
fn graph_rclpy_sees_the_nodes_topics_and_counts_of_the_topic_table() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("graph");
    let nodes = graph_nodes("paper", &["--mode", "realtime"]);
    let table = Command::new(binary("ftc")).arg("topics").output().unwrap();
    assert!(table.status.success());
    std::fs::write(rig.path("topics.md"), &table.stdout).unwrap();
    // No --out: no recorder, the graph is the table's.
    let mut launch = rig.launch("paper", &["--mode", "realtime", "--steps", "2500", "-q"]);
    rig.wait_suite_ready(&mut launch, 0);
    let mut probe = rig.python(
        "graph",
        "interop_graph.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--table", &rig.s("topics.md")),
            ("--nodes", &nodes.join(",")),
            ("--mode", "realtime"),
            ("--timeout", "12"),
            ("--result", &rig.s("graph.json")),
        ]),
    );
    // Printed, not asserted: what the launcher collects is not this test's
    // subject (under heavy load it loses rows: see the report).
    let (probe_ok, out) = rig.probe_then_launch(&mut probe, 120, &mut launch);
    assert!(
        probe_ok,
        "the graph differs from `ftc topics`:\n{}",
        fails(&out)
    );
}

// ------------------------------------------------------------------ 3. parameters

/// rclpy clients of the rcl_interfaces parameter services of suite nodes
/// during a realtime run: list, get and describe answer with the scenario's
/// parameters; trigger.eps := 0.05 is accepted and shows in the observer's
/// trigger messages; trigger.eps := -1.0 and system.A are refused with a
/// reason; network.loss := 1.0 on the relay drops every packet from then on.
#[test]
fn parameters_rclpy_lists_gets_describes_and_sets_suite_parameters() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("params");
    let mut launch = rig.start("paper", "realtime", &["--steps", "4000"], 0);
    let mut probe = rig.python(
        "params",
        "interop_params.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--observer", "/follower_1/observer"),
            ("--agent", "1"),
            ("--param", "steps=4000"),
            ("--result", &rig.s("params.json")),
        ]),
    );
    // Printed, not asserted (as in the graph test).
    let (probe_ok, out) = rig.probe_then_launch(&mut probe, 150, &mut launch);
    assert!(probe_ok, "parameter services:\n{}", fails(&out));
}

// ------------------------------------------------------------------ 4. drive

/// An rclpy FaultCommand on /follower_3/fault_inject (actuator, component 0,
/// step, onset -1 = next step, end -1, amplitude 0.5) during a realtime run:
/// /follower_3/state shows f_a = 0.5 from the onset on, and the observer's
/// /follower_3/estimate f_a_hat converges to 0.5 (within 0.02).
#[test]
fn drive_rclpy_fault_command_is_injected_and_estimated() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("drive");
    let mut launch = rig.start("paper", "realtime", &["--steps", "1200"], 0);
    let mut probe = rig.python(
        "drive",
        "interop_drive.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--agent", "3"),
            ("--amplitude", "0.5"),
            ("--after-step", "300"),
            ("--result", &rig.s("drive.json")),
        ]),
    );
    // Printed, not asserted (as in the graph test).
    let (probe_ok, out) = rig.probe_then_launch(&mut probe, 120, &mut launch);
    assert!(probe_ok, "fault injection:\n{}", fails(&out));
}

// ------------------------------------------------------------------ 5. time

/// (a) An rclpy node with use_sim_time=True follows the /clock the suite
/// publishes during a lockstep run: its get_clock().now() is k * 0.01 s for
/// steps k it observed, and the last step's time at the end.
#[test]
fn time_rclpy_follows_the_suites_clock() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("clock-follow");
    let fqn = "/interop_sim_time";
    let run = rig.path("run");
    let mut launch = rig.start("paper", "lockstep", &expecting(fqn, &run, &[]), 1);
    let mut probe = rig.python(
        "clock_follow",
        "interop_clock_follow.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--fqn", fqn),
            ("--up", &rig.s("follow.up")),
            ("--result", &rig.s("follow.json")),
        ]),
    );
    let ((launched, lout), (ok, out)) = rig.finish(&mut launch, 180, &mut probe, 60);
    assert!(launched, "ftc launch failed:\n{lout}");
    assert!(ok, "sim time in rclpy:\n{}", fails(&out));
}

/// (b) The suite follows a /clock an rclpy node publishes: `ftc launch
/// --mode realtime --use-sim-time --steps 200 --expect-node /clock_driver`
/// with /clock_driver publishing READY, then k * 0.01 s for k = 0..200 at
/// its own pace (20 ms a tick: half the suite's speed): the run completes
/// with all 200 steps, and no agent runs ahead of the driver's clock.
#[test]
fn time_the_suite_follows_an_rclpy_clock() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("clock-drive");
    let fqn = "/clock_driver";
    let run = rig.path("run");
    let mut launch = rig.start(
        "paper",
        "realtime",
        &expecting(fqn, &run, &["--use-sim-time", "--steps", "200"]),
        1,
    );
    let mut driver = rig.python(
        "clock_driver",
        "interop_clock_driver.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--fqn", fqn),
            ("--steps", "200"),
            ("--period", "0.02"),
            ("--min-readers", "6"),
            ("--up", &rig.s("driver.up")),
            ("--result", &rig.s("driver.json")),
        ]),
    );
    let ((launched, lout), (ok, out)) = rig.finish(&mut launch, 180, &mut driver, 60);
    assert!(launched, "ftc launch --use-sim-time failed:\n{lout}");
    let csv = std::fs::read_to_string(run.join("trajectory.csv")).expect("trajectory.csv");
    let mut rows = std::collections::BTreeSet::new();
    for l in csv.lines().skip(1) {
        let mut f = l.split(',');
        let k: u64 = f.next().unwrap().parse().unwrap();
        let i: u64 = f.next().unwrap().parse().unwrap();
        rows.insert((k, i));
    }
    let want: std::collections::BTreeSet<(u64, u64)> =
        (0..200).flat_map(|k| (0..5).map(move |i| (k, i))).collect();
    println!(
        "trajectory.csv: {} rows, steps {:?}..{:?}",
        rows.len(),
        rows.iter().next(),
        rows.iter().last()
    );
    assert_eq!(
        rows, want,
        "trajectory.csv lacks steps of 0..200 x 5 agents"
    );
    let summary = rig.json("run/summary.json");
    assert_eq!(summary["steps"], 200, "{summary}");
    assert!(ok, "the suite and an rclpy clock:\n{}", fails(&out));
}

// ------------------------------------------------------------------ 6. replace a node

/// `c = X` from `ftc check`'s "coupling c = X ..." line.
fn check_coupling(scenario: &str) -> f64 {
    let o = Command::new(binary("ftc"))
        .arg("check")
        .arg(scenario_path(scenario))
        .output()
        .unwrap();
    assert!(o.status.success(), "ftc check {scenario}");
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    let rest = text
        .split("coupling c = ")
        .nth(1)
        .unwrap_or_else(|| panic!("no 'coupling c = ' in ftc check's output:\n{text}"));
    let num: String = rest
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-' || *c == 'e')
        .collect();
    num.parse()
        .unwrap_or_else(|e| panic!("coupling '{num}': {e}\n{text}"))
}

/// (rows compared, largest |a - b| over the numeric columns) of two trajectory.csv files.
fn max_abs_diff(a: &Path, b: &Path) -> (usize, f64) {
    let read =
        |p: &Path| std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let (ta, tb) = (read(a), read(b));
    let mut rows = 0;
    let mut worst = 0.0f64;
    for (la, lb) in ta.lines().skip(1).zip(tb.lines().skip(1)) {
        rows += 1;
        for (x, y) in la.split(',').zip(lb.split(',')) {
            if let (Ok(x), Ok(y)) = (x.parse::<f64>(), y.parse::<f64>()) {
                worst = worst.max((x - y).abs());
            }
        }
    }
    (rows, worst)
}

/// A controller written in rclpy + numpy takes the place of the suite's
/// /follower_2/controller (`--external`) in a lockstep run of
/// paper_tuned.yaml: the run completes, the agent accepts its sequences,
/// and follower 2 tracks the leader (max error over k >= 250 below 0.1).
#[test]
fn replace_a_node_rclpy_controller_drives_follower_2() {
    // Alone: in 1 of 7 runs of the interop binary by hand (2026-12-17) the
    // lockstep graph did not move for over a diagnostics period, every node
    // sent its last step again (two republishes each) and each copy was
    // counted as rejected (stale or duplicate); the likely cause, the rclpy
    // controller (nice 0) starved beside a realtime graph (nodes at nice -5).
    // (Such copies are counted as `repeats` now, not rejected: test
    // dds_graph::a_stalls_republished_copies_are_repeats_not_rejections;
    // and by the rclpy controller of this test too since 2026-12-18, after
    // a CI run where the graph stalled alone: the relay's copies of its
    // last delivery were counted as rejected by interop_controller.py.
    // Shown by stopping /follower_1/agent for 2.5 s mid-run: the old
    // script fails as that CI run did, the new one counts one repeat.)
    let _g = GRAPHS.alone();
    let rig = Rig::new("controller");
    let fqn = RCLPY_CONTROLLER;
    let c = check_coupling("paper_tuned");
    let export = rig.path("export.json");
    assert!(Command::new(binary("ftc"))
        .arg("export")
        .arg(scenario_path("paper_tuned"))
        .arg("--json")
        .arg(&export)
        .status()
        .unwrap()
        .success());
    let bpe = rig.json("export.json")["BpE"][0][0]
        .as_f64()
        .expect("BpE in ftc export");
    let run = rig.path("run");
    let (c, bpe) = (format!("{c:?}"), format!("{bpe:?}"));
    let (mut launch, mut ctl) = rclpy_controller_run(
        &rig,
        &run,
        &[],
        &[("--coupling-check", &c), ("--bpe-check", &bpe)],
    );
    let ((launched, lout), (ok, out)) = rig.finish(&mut launch, 240, &mut ctl, 60);
    assert!(launched, "ftc launch --external {fqn} failed:\n{lout}");
    let s = rig.json("run/summary.json");
    let l = rig.json("run/launch.json");
    let f2 = &s["per_agent"][2];
    let agent = &l["node_counters"]["/follower_2/agent"];
    println!(
        "follower_2: max tracking error over k >= {} = {}, rms {}; /follower_2/agent arrivals accepted {}, \
         rejected messages (run) {}",
        s["settle_step"], f2["max_tracking_error_settled"], f2["rms_tracking_error_settled"],
        agent["arrivals_accepted"], l["rejected_messages"]
    );
    print_stall_warnings(&run);
    // For information: how far the run is from the suite's own controller.
    let sim = rig.path("sim");
    ftc_tests::sim("paper_tuned", &sim, &[]);
    let sim_s = rig.json("sim/summary.json");
    let (rows, max_diff) = max_abs_diff(&run.join("trajectory.csv"), &sim.join("trajectory.csv"));
    println!("trajectory.csv vs ftc sim: {rows} rows, largest difference of a value {max_diff:e}");
    println!(
        "ftc sim (the suite's controller): follower_2 max tracking error over k >= 250 = {}",
        sim_s["per_agent"][2]["max_tracking_error_settled"]
    );
    assert_eq!(s["settle_step"], 250, "{s}");
    assert_eq!(s["steps"], 300, "{s}");
    let err = f2["max_tracking_error_settled"]
        .as_f64()
        .expect("follower 2's max_tracking_error_settled");
    assert!(
        err < 0.1,
        "follower 2 does not track: max error {err} over k >= 250"
    );
    // launch.json carries the counters as numbers.
    let accepted: u64 = agent["arrivals_accepted"]
        .as_u64()
        .expect("arrivals_accepted of /follower_2/agent");
    assert!(
        accepted > 0,
        "the agent took no sequence of the rclpy controller: {agent}"
    );
    assert_eq!(l["rejected_messages"], 0, "{l}");
    assert!(ok, "the rclpy controller:\n{}", fails(&out));
}

/// A lockstep graph with the rclpy controller in it stalls (a suite node,
/// `/follower_1/agent`, frozen for 2.5 s mid-run): the relay sends its last
/// deliveries again each diagnostics period, and the rclpy controller, like
/// the suite's nodes, takes the copy of a delivery it already took as a
/// repeat, not as a refusal: nothing rejected, every step run once. (A CI
/// run of 2026-12-18 stalled on its own and the rclpy controller counted
/// the relay's copies as rejected.)
#[test]
fn replace_a_node_rclpy_controller_takes_a_stalls_republish_as_a_repeat() {
    let _g = GRAPHS.alone();
    let rig = Rig::new("controller-stall");
    let fqn = RCLPY_CONTROLLER;
    // 3000 steps: the run is still going when the freeze comes.
    let run = rig.path("run");
    let (mut launch, mut ctl) =
        rclpy_controller_run(&rig, &run, &["--steps", "3000"], &[("--steps", "3000")]);
    let st = ftc_tests::status_when_closed(&rig.path("status.json"), 100);
    let pid = st["pids"]["/follower_1/agent"]
        .as_u64()
        .unwrap_or_else(|| panic!("no pid of /follower_1/agent in the status: {st}"));
    ftc_tests::stall(pid as u32, Duration::from_millis(2500));
    let ((launched, lout), (ok, out)) = rig.finish(&mut launch, 240, &mut ctl, 60);
    assert!(launched, "ftc launch --external {fqn} failed:\n{lout}");
    print_stall_warnings(&run);
    let l = rig.json("run/launch.json");
    let relay = &l["node_counters"]["/netsim"];
    let ctl_counters = &l["node_counters"][fqn];
    println!("relay {relay}\nrclpy controller {ctl_counters}");
    assert!(
        relay["republished"].as_u64().unwrap_or(0) >= 1,
        "the graph did not stall (no republish): {relay}"
    );
    assert!(
        ctl_counters["repeats"].as_u64().unwrap_or(0) >= 1,
        "the rclpy controller counted no repeat: {ctl_counters}"
    );
    assert_eq!(ctl_counters["rejected"], 0, "{ctl_counters}");
    assert_eq!(l["rejected_messages"], 0, "{l}");
    assert!(ok, "the rclpy controller:\n{}", fails(&out));
}

// ------------------------------------------------------------------ 7. diagnostics and logs

/// rclpy receives /diagnostics (a DiagnosticArray with a status named after
/// each suite node, key-values messages_out and last_step) and /rosout
/// (rcl_interfaces/msg/Log, e.g. each agent's "up" message at INFO, named
/// as rcl names a node's logger) during a run (lockstep, 3000 steps, the
/// probe an --expect-node: it sees the run from step 0 whatever the load).
#[test]
fn diagnostics_and_rosout_reach_rclpy() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("diag");
    let fqn = "/interop_diag";
    let nodes = graph_nodes("paper", &["--mode", "lockstep"]);
    let mut launch = rig.start(
        "paper",
        "lockstep",
        &["--steps", "3000", "--expect-node", fqn],
        1,
    );
    let mut probe = rig.python(
        "diag",
        "interop_diag.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--nodes", &nodes.join(",")),
            ("--steps", "3000"),
            ("--fqn", fqn),
            ("--result", &rig.s("diag.json")),
        ]),
    );
    // Printed, not asserted (as in the graph test).
    let (_, (ok, out)) = rig.finish(&mut launch, 240, &mut probe, 60);
    assert!(ok, "diagnostics and logs:\n{}", fails(&out));
}

// ------------------------------------------------------------------ start-up protocol

/// `--expect-node FQN`: "it must publish READY on /ftc/ready". An rclpy
/// node that does exactly that (and nothing on /diagnostics) is waited for,
/// the run goes through every step, and the launch must then complete.
#[test]
fn expect_node_needs_only_ready() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("ready-only");
    let fqn = "/interop_ready";
    let run = rig.path("run");
    let mut launch = rig.start(
        "paper",
        "lockstep",
        &expecting(fqn, &run, &["--step-timeout", "10"]),
        1,
    );
    let mut probe = rig.python(
        "ready_only",
        "interop_ready_only.py",
        &opts(&[
            ("--fqn", fqn),
            ("--steps", "300"),
            ("--result", &rig.s("ready.json")),
        ]),
    );
    let ((launched, lout), (ok, out)) = rig.finish(&mut launch, 120, &mut probe, 60);
    assert!(ok, "the READY-only node:\n{}", fails(&out));
    assert!(
        launched && run.join("trajectory.csv").exists(),
        "every step ran, yet `ftc launch --expect-node {fqn}` failed: it waits for \
         /diagnostics from {fqn} (last_step = 299), which --expect-node does not ask for:\n{lout}"
    );
}

/// An rclpy node that exists before the suite's nodes start (a user's
/// `ros2 topic echo`, rqt, a bag recorder) discovers every suite endpoint
/// once the suite is up, as it does when it starts after them.
#[test]
fn rclpy_started_before_the_suite_discovers_every_endpoint() {
    let _g = GRAPHS.beside_others();
    started_before("early", false);
}

/// The same with `--container`: every node on one DDS participant, their
/// messages to each other on the in-process bus, and DDS still carrying
/// every topic a reader outside subscribes to (READY from each node).
#[test]
fn rclpy_started_before_a_container_gets_every_nodes_messages() {
    let _g = GRAPHS.beside_others();
    started_before("early-container", true);
}

fn started_before(name: &str, container: bool) {
    let rig = Rig::new(name);
    let fqn = "/interop_early";
    let nodes = graph_nodes("paper", &["--mode", "lockstep"]);
    let go = rig.path("suite.up");
    let mut probe = rig.python(
        "early",
        "interop_early.py",
        &opts(&[
            ("--fqn", fqn),
            ("--nodes", &nodes.join(",")),
            ("--go", &go.display().to_string()),
            ("--grace", "15"),
            ("--up", &rig.s("early.up")),
            ("--result", &rig.s("early.json")),
        ]),
    );
    rig.wait_file(&rig.path("early.up"), &mut [&mut probe]);
    let mut args = vec!["--expect-node", fqn];
    if container {
        args.push("--container");
    }
    let mut launch = rig.start("paper", "lockstep", &args, 1);
    std::fs::write(&go, "go\n").unwrap();
    // The probe publishes READY after its grace period; the run then goes.
    let (_, (ok, out)) = rig.finish(&mut launch, 180, &mut probe, 60);
    assert!(ok, "an rclpy node started first:\n{}", fails(&out));
}

/// Issue 6, bad messages: a rogue rclpy publisher sends, on every input
/// topic of every node (outputs, packets, control sequences, both kinds of
/// deliveries, fault commands, step reports, /clock, /ftc/step_closed),
/// messages with wrong lengths, NaN and inf, steps from the far future and
/// the past, unknown agents and receivers, copies of genuine messages, and
/// std_msgs/String on suite topic names. Every node counts each refusal by
/// reason on /diagnostics, keeps running, and the lockstep result is the
/// clean run's (`ftc sim`) byte for byte.
#[test]
fn rogue_rclpy_publisher_is_refused_and_counted_and_changes_nothing() {
    let _g = GRAPHS.beside_others();
    let rig = Rig::new("rogue");
    let fqn = "/interop_rogue";
    // Long enough that a Python rogue (a batch takes a few hundred ms)
    // sends its batches while the lockstep graph runs: at ~200 steps/s a
    // 1000-step run once ended before the rogue's 20th batch.
    let steps = 3000u64;
    let sim_dir = rig.path("sim");
    ftc_tests::sim("paper", &sim_dir, &["--steps", &steps.to_string()]);
    let sc =
        ftc_params::Scenario::load(&repo().join("params/paper.yaml"), &Default::default()).unwrap();
    let d = sc.dims;
    let dims = format!(
        "{},{},{},{},{},{}",
        d.n, d.m, d.p, d.qa, sc.network.tau_bar, d.followers
    );
    let run = rig.path("run");
    let mut launch = rig.start(
        "paper",
        "lockstep",
        &expecting(fqn, &run, &["--steps", &steps.to_string()]),
        1,
    );
    let mut rogue = rig.python(
        "rogue",
        "interop_rogue.py",
        &opts(&[
            (
                "--scenario",
                &repo().join("params/paper.yaml").display().to_string(),
            ),
            ("--dims", &dims),
            ("--fqn", fqn),
            ("--from-step", "120"),
            ("--to-step", "2800"),
            ("--every", "10"),
            ("--result", &rig.s("rogue.json")),
        ]),
    );
    let ((launched, lout), (_, rout)) = rig.finish(&mut launch, 240, &mut rogue, 30);
    assert!(
        launched,
        "the run failed under the rogue publisher:\n{lout}\n--- rogue:\n{rout}"
    );
    let r = rig.json("rogue.json");
    let batches = r["batches"].as_u64().unwrap();
    assert!(
        batches >= 20,
        "the rogue sent only {batches} batches:\n{rout}"
    );
    println!("rogue sent: {}", r["sent"]);
    // Never applied: the run is the clean run.
    for f in ["trajectory.csv", "summary.json"] {
        assert!(
            std::fs::read(sim_dir.join(f)).unwrap() == std::fs::read(run.join(f)).unwrap(),
            "{f} differs from the clean run (ftc sim) under the rogue publisher"
        );
    }
    // Refused and counted, per node and reason. Every message sent before
    // the run (the nodes up, waiting for step 0) must be counted; of those
    // sent during it, at least one more of each kind (the last may reach a
    // node as it stops: the rogue runs behind the graph).
    let l = rig.json("run/launch.json");
    let counters = &l["node_counters"];
    let got = |node: &str, reason: &str| -> u64 {
        if node == "/ftc_launch" {
            l[reason].as_u64().unwrap_or(0)
        } else {
            // launch.json carries the counters as numbers.
            counters[node][format!("rejected:{reason}")]
                .as_u64()
                .unwrap_or(0)
        }
    };
    let before = &r["expect_before"];
    let during = &r["expect_during"];
    let mut checked = 0;
    for (node, reasons) in during.as_object().unwrap() {
        for (reason, _) in reasons.as_object().unwrap() {
            let pre = before[node.as_str()][reason.as_str()].as_u64().unwrap_or(0);
            let n = got(node, reason);
            assert!(
                n > pre,
                "{node}: {n} messages refused as {reason}; the rogue sent {pre} before \
                 the run and more during it (counters: {})",
                if node == "/ftc_launch" {
                    &l["collector_rejected"]
                } else {
                    &counters[node.as_str()]
                }
            );
            checked += 1;
        }
    }
    for (node, reasons) in before.as_object().unwrap() {
        assert!(
            during[node.as_str()].is_object(),
            "{node} got nothing during the run"
        );
        for (reason, _) in reasons.as_object().unwrap() {
            assert!(
                during[node.as_str()][reason.as_str()].is_u64(),
                "{node} {reason}"
            );
        }
    }
    assert!(checked >= 30, "only {checked} (node, reason) pairs checked");
    println!("refusals: {checked} (node, reason) pairs, each counted");
    assert!(l["restarts"].as_object().is_none_or(|m| m.is_empty()));
}

// ------------------------------------------------------------------ 11. forger

/// Issue 13, without DDS Security: during a realtime run an rclpy node
/// outside the suite learns the step from /follower_1/state and publishes,
/// with the topics' QoS, well-formed deliveries as the relay's for two
/// steps ahead: on /follower_1/control_in one sequence of the right length
/// with u = 5.0 everywhere, on /follower_1/packets_in one packet from a
/// source of follower 1. It does not have the run token `ftc launch` gave
/// the relay, the agents and the controllers: follower 1's agent counts
/// every forged control delivery as `rejected:wrong_sender`, its
/// controller the forged packet deliveries, and no step of follower 1
/// applies u = 5.0 (trajectory.csv).
#[test]
fn forged_deliveries_without_the_run_token_are_refused_and_never_applied() {
    let _alone = GRAPHS.alone();
    let rig = Rig::new("forger");
    let run = rig.path("run");
    let args = [
        "--period-ms",
        "10",
        "--steps",
        "1000",
        "--out",
        run.to_str().unwrap(),
    ];
    let mut launch = rig.start("paper", "realtime", &args, 0);
    let mut forger = rig.python(
        "forger",
        "interop_forger.py",
        &opts(&[
            ("--scenario", &scenario_path("paper")),
            ("--agent", "1"),
            ("--u", "5.0"),
            ("--ahead", "2"),
            ("--from-step", "100"),
            ("--to-step", "600"),
            ("--result", &rig.s("forger.json")),
        ]),
    );
    let (forged, fout) = rig.wait_probe(&mut forger, Duration::from_secs(120));
    let (launched, lout) = rig.finish_launch(&mut launch, Duration::from_secs(120));
    assert!(forged, "the forger failed:\n{}", fails(&fout));
    assert!(launched, "the run failed:\n{lout}");
    let f = rig.json("forger.json");
    let sent = |t: &str| f["sent"][t].as_u64().unwrap();
    let (control, packets) = (sent("control_in"), sent("packets_in"));
    assert!(
        control >= 200 && packets >= 200,
        "the forger sent only {control} / {packets}: {f}"
    );
    let l = rig.json("run/launch.json");
    let counter = |node: &str, key: &str| l["node_counters"][node][key].as_u64().unwrap_or(0);
    let agent = "/follower_1/agent";
    let ctl = "/follower_1/controller";
    // Every forged control delivery reached the agent (reliable, 400
    // steps before its end) and was refused as not the relay's.
    assert_eq!(
        counter(agent, "rejected:wrong_sender"),
        control,
        "agent counters: {}",
        l["node_counters"][agent]
    );
    // The controller refuses one that arrives after its step as stale
    // (checked before the sender); the forger keeps two steps ahead.
    let (wrong, stale) = (
        counter(ctl, "rejected:wrong_sender"),
        counter(ctl, "rejected:stale"),
    );
    assert!(
        wrong + stale == packets && wrong * 10 >= packets * 9,
        "controller: {wrong} wrong_sender + {stale} stale of {packets} forged: {}",
        l["node_counters"][ctl]
    );
    assert!(
        counter(agent, "arrivals_accepted") > 0,
        "the relay's deliveries were applied"
    );
    for n in [
        "/leader/agent",
        "/follower_2/agent",
        "/follower_2/controller",
    ] {
        assert_eq!(counter(n, "rejected:wrong_sender"), 0, "{n}");
    }
    // No step of follower 1 applied the forger's u (column u_0).
    let csv = std::fs::read_to_string(run.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (agent_col, u_col) = (col("agent"), col("u_0"));
    let mut rows = 0;
    for line in lines {
        let v: Vec<&str> = line.split(',').collect();
        if v[agent_col] == "1" {
            rows += 1;
            let u: f64 = v[u_col].parse().unwrap();
            assert!(u != 5.0, "follower 1 applied the forged u: {line}");
        }
    }
    assert_eq!(rows, 1000, "follower 1's rows");
}
