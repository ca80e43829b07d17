//! Shared helpers of the ftc-mas integration tests (`tests/tests/*.rs`).

use std::path::{Path, PathBuf};

use ftc_params::{parse_overrides, ParamFile, Scenario};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A shipped scenario, with `-p`-style overrides.
pub fn scenario(name: &str, overrides: &[&str]) -> Scenario {
    let path = repo().join("params").join(format!("{name}.yaml"));
    let file = ParamFile::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let o = parse_overrides(overrides.iter().copied()).unwrap_or_else(|e| panic!("{e}"));
    Scenario::from_file(&file, &o).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A shipped scenario file (`paper.yaml`) with `-p`-style overrides and
/// no faults: the loop alone, as the stability tests want it; the
/// scenario's error if the overrides make it invalid.
pub fn fault_free<S: AsRef<str>>(file: &str, overrides: &[S]) -> Result<Scenario, String> {
    let map = parse_overrides(overrides.iter().map(|s| s.as_ref())).unwrap();
    let path = repo().join("params").join(file);
    let mut sc = Scenario::load(&path, &map).map_err(|e| e.to_string())?;
    sc.faults.clear();
    Ok(sc)
}

/// Runs a scenario in memory: (summary, trajectory.csv text).
pub fn run(sc: &Scenario) -> (ftc_sim::Summary, String) {
    let mut rec = ftc_sim::output::CsvRecorder::new(&sc.dims);
    let s = ftc_sim::run(sc, &mut rec);
    (s, rec.trajectory)
}

/// A ROS_DOMAIN_ID of its own for one DDS test, held (by a lock file) for
/// the test's lifetime, so DDS tests run in parallel and side by side.
pub struct Domain {
    pub id: u16,
    _lock: std::fs::File,
}

/// Takes a free domain id in 1..=101: the ids whose DDS ports all lie
/// below Linux's ephemeral port range (32768..), as ROS 2 advises. Higher
/// ids collide now and then with some process's ephemeral socket; a
/// participant that loses its discovery port to one is never discovered.
/// 0 is left to whatever else runs on the machine.
pub fn domain() -> Domain {
    // The locks live in one directory for the whole machine, whatever
    // TMPDIR a run has (two runs with different TMPDIRs took the same id).
    let start = (std::process::id() as u64 * 7919
        + std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos() as u64)
            .unwrap_or(0))
        % 101;
    for i in 0..101u64 {
        let id = 1 + ((start + i) % 101) as u16;
        let path = lock_dir().join(format!("ftc-mas-domain-{id}.lock"));
        let Ok(f) = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
        else {
            continue;
        };
        if f.try_lock().is_ok() {
            return Domain { id, _lock: f };
        }
    }
    panic!("no free ROS domain id in 1..=101");
}

/// Where the domain locks are: `FTC_TEST_LOCK_DIR`, else /tmp where it
/// exists (one place for every run on the machine), else the temporary
/// directory.
fn lock_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("FTC_TEST_LOCK_DIR") {
        return PathBuf::from(d);
    }
    let tmp = PathBuf::from("/tmp");
    if tmp.is_dir() {
        tmp
    } else {
        std::env::temp_dir()
    }
}

/// A fresh temporary directory for one test, `ftc-test-PID-N-NAME`. A test
/// run keeps its directories (a failed test's files stay to look at) and
/// the next run's first call removes them: see [`remove_stale_dirs`].
pub fn temp_dir(name: &str) -> PathBuf {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    static SWEEP: std::sync::Once = std::sync::Once::new();
    SWEEP.call_once(|| remove_stale_dirs("ftc-test-"));
    let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    let d = std::env::temp_dir().join(format!("ftc-test-{}-{n}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Removes the directories `PREFIX<pid>-...` in the temporary directory
/// whose process has exited: the directories of earlier test runs. Those of
/// a test binary still running (here or in another checkout) stay.
pub fn remove_stale_dirs(prefix: &str) {
    // Whether a process runs is read from /proc: elsewhere, keep all.
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix))
            .and_then(|rest| rest.split('-').next())
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let alive = pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists();
        if !alive && e.file_type().is_ok_and(|t| t.is_dir()) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// The release-or-debug directory the binaries of this build are in.
pub fn bin_dir() -> PathBuf {
    // tests/target/<profile>/deps/<test> -> target/<profile>
    let exe = std::env::current_exe().expect("test executable");
    let deps = exe.parent().expect("deps dir");
    deps.parent().expect("profile dir").to_path_buf()
}

/// Path of a workspace binary, with a clear failure if it was not built.
pub fn binary(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace first (cargo build --release --workspace)",
        p.display()
    );
    p
}

/// The Python of the ROS 2 Jazzy environment `scripts/ros2-jazzy-env.sh`
/// builds (FTC_ROS2_VENV, default build/ros2-venv). Tests that need rclpy
/// fail, not skip, when it is missing: run the script first.
pub fn ros_python() -> PathBuf {
    let venv = std::env::var("FTC_ROS2_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|_| repo().join("build/ros2-venv"));
    let py = venv.join("bin/python3");
    assert!(
        py.exists(),
        "{} is missing: run scripts/ros2-jazzy-env.sh first (scripts/test.sh does)",
        py.display()
    );
    py
}

/// The environment variables `scripts/ros2-jazzy-env.sh --print-env` gives.
pub fn ros_env() -> Vec<(String, String)> {
    let out = std::process::Command::new("bash")
        .arg(repo().join("scripts/ros2-jazzy-env.sh"))
        .arg("-q")
        .output()
        .expect("run scripts/ros2-jazzy-env.sh");
    assert!(
        out.status.success(),
        "ros2-jazzy-env.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.strip_prefix("export "))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.to_string(), unescape_q(v)))
        .collect()
}

/// Undoes bash's `printf %q` quoting (backslash escapes, or $'...').
fn unescape_q(v: &str) -> String {
    let v = v
        .strip_prefix("$'")
        .and_then(|x| x.strip_suffix('\''))
        .unwrap_or(v);
    let v = v
        .strip_prefix('\'')
        .and_then(|x| x.strip_suffix('\''))
        .unwrap_or(v);
    let mut out = String::new();
    let mut esc = false;
    for c in v.chars() {
        if esc {
            out.push(c);
            esc = false;
        } else if c == '\\' {
            esc = true;
        } else {
            out.push(c);
        }
    }
    out
}

/// `ftc sim SCENARIO EXTRA -q --out OUT`, where SCENARIO is a path or the
/// name of a file in `params/`; panics with its error output if it fails.
pub fn sim(scenario: &str, out: &Path, extra: &[&str]) {
    let o = sim_output(scenario, out, extra);
    assert!(
        o.status.success(),
        "ftc sim {scenario} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `ftc sim SCENARIO EXTRA -q --out OUT` (as `sim`), whatever its exit code.
pub fn sim_output(scenario: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    ftc_quiet("sim", scenario, out, extra)
        .output()
        .expect("run ftc sim")
}

/// `ftc COMMAND SCENARIO EXTRA -q --out OUT`.
fn ftc_quiet(command: &str, scenario: &str, out: &Path, extra: &[&str]) -> std::process::Command {
    let mut c = std::process::Command::new(binary("ftc"));
    c.arg(command)
        .arg(scenario_file(scenario))
        .args(extra)
        .args(["-q", "--out"])
        .arg(out);
    c
}

/// `ftc launch SCENARIO EXTRA -q --out OUT` in a ROS_DOMAIN_ID of its own.
pub fn launch(scenario: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    let d = domain();
    ftc_quiet("launch", scenario, out, extra)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .expect("run ftc launch")
}

/// The scale tests' scenario: `ftc scenario` of `params/paper_tuned.yaml`
/// with `followers` followers on a ring with chords, every 4th pinned,
/// the coupling fixed for the graph, no network certificate (the scale
/// runs measure the graph, not the loop); written to `dir/s<followers>.yaml`.
/// Panics with `ftc scenario`'s error if it fails.
pub fn ring_chords_scenario(dir: &Path, followers: usize) -> PathBuf {
    let file = dir.join(format!("s{followers}.yaml"));
    let o = std::process::Command::new(binary("ftc"))
        .arg("scenario")
        .arg(repo().join("params/paper_tuned.yaml"))
        .args(["-N", &followers.to_string(), "-t", "ring-chords"])
        .args(["--pinning", "every:4"])
        .args(["--fix-coupling", "-p", "network_certificate:=false"])
        .arg("-o")
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "ftc scenario: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    file
}

/// Asserts that an `ftc launch` succeeded, showing its output if not.
pub fn assert_launched(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "launch failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A file's text, or a panic naming the file.
pub fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A scenario given by path, or by the name of a file in `params/`.
fn scenario_file(scenario: &str) -> PathBuf {
    if scenario.ends_with(".yaml") {
        PathBuf::from(scenario)
    } else {
        repo().join("params").join(format!("{scenario}.yaml"))
    }
}

/// Integer fields of every message of `topic` in a bag, read by the
/// independent Python reader (`tests/python/bag_field.py`, rosbags with
/// the types of `msgs/msg`): one row per message, `fields` comma-separated.
pub fn bag_fields(bag: &Path, topic: &str, fields: &str) -> Vec<Vec<i64>> {
    let v = std::process::Command::new(ros_python())
        .arg(repo().join("tests/python/bag_field.py"))
        .arg(bag)
        .arg(topic)
        .arg(fields)
        .arg("--msg-dir")
        .arg(repo().join("msgs/msg"))
        .envs(ros_env())
        .current_dir(repo().join("tests/python"))
        .output()
        .expect("run bag_field.py");
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
    serde_json::from_slice(&v.stdout).expect("bag_field.py prints JSON rows")
}

/// What `ftc launch --status-file` last wrote once the relay has closed
/// `step` (the run's pids are in it); panics after 90 s.
pub fn status_when_closed(status: &Path, step: u64) -> serde_json::Value {
    status_until(
        status,
        &format!("the run did not reach step {step}"),
        5,
        |v| v["closed"].as_u64().is_some_and(|c| c >= step),
    )
}

/// What a launcher's `--status-file` says once it satisfies `ok`, read
/// every `poll_ms`; panics with `what` after 90 s.
pub fn status_until(
    status: &Path,
    what: &str,
    poll_ms: u64,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
    loop {
        assert!(std::time::Instant::now() < deadline, "{what}");
        let v = std::fs::read_to_string(status)
            .ok()
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok());
        if let Some(v) = v.filter(&ok) {
            return v;
        }
        std::thread::sleep(std::time::Duration::from_millis(poll_ms));
    }
}

/// The node names rclpy's graph API (`ros2 node list`) sees in domain `d`
/// (tests/python/node_names.py, waiting up to 40 s for `expect`).
pub fn rclpy_node_names(d: &Domain, expect: &[String]) -> std::process::Output {
    std::process::Command::new(ros_python())
        .arg(repo().join("tests/python/node_names.py"))
        .args(["--expect", &expect.join(","), "--timeout", "40"])
        .envs(ros_env())
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .unwrap()
}

/// Stops process `pid` (SIGSTOP) for `d`, then continues it (SIGCONT).
pub fn stall(pid: u32, d: std::time::Duration) {
    let pid = pid.to_string();
    for (sig, wait) in [("-STOP", d), ("-CONT", std::time::Duration::ZERO)] {
        let ok = std::process::Command::new("kill")
            .args([sig, &pid])
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "kill {sig} {pid} failed");
        std::thread::sleep(wait);
    }
}

/// `ftc launch SCENARIO ARGS` in domain `d` (SCENARIO: a path or the name
/// of a file in `params/`), for a test to add to and run.
pub fn launch_cmd(d: &Domain, scenario: &str, args: &[&str]) -> std::process::Command {
    let mut c = std::process::Command::new(binary("ftc"));
    c.arg("launch")
        .arg(scenario_file(scenario))
        .args(args)
        .env("ROS_DOMAIN_ID", d.id.to_string());
    c
}

/// The full names of the nodes `ftc launch SCENARIO --dry-run ARGS` lists.
pub fn dry_run_fqns(d: &Domain, scenario: &str, args: &[&str]) -> Vec<String> {
    let mut all = vec!["--dry-run"];
    all.extend_from_slice(args);
    let o = launch_cmd(d, scenario, &all).output().unwrap();
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|n| n["fqn"].as_str().unwrap().to_string())
        .collect()
}

/// Waits, 90 s at most, until a launcher's `--status-file` satisfies `up`
/// ("the graph did not come up" otherwise).
pub fn wait_until_up(status: &Path, up: impl Fn(&serde_json::Value) -> bool) {
    status_until(status, "the graph did not come up", 50, up);
}

/// Stops a launch with SIGINT (as Ctrl-C does) and waits for it.
pub fn interrupt(run: &mut std::process::Child) {
    let _ = std::process::Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status();
    let _ = run.wait();
}

/// Asserts that a command exited with 0, showing its standard error if not.
pub fn assert_ok(o: &std::process::Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A JSON file (summary.json, launch.json, ...), or a panic naming it.
pub fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&read(p)).unwrap()
}

/// What the independent bag reader (`tests/python/bag_check.py`: rosbags,
/// and mcap with only the schemas in the file) finds in a bag.
pub fn check_bag(bag: &Path) -> serde_json::Value {
    let out = bag_check(bag);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bag_check failed: {}{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

/// Kills process `pid` with SIGKILL.
pub fn kill9(pid: impl std::fmt::Display) {
    assert!(std::process::Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap()
        .success());
}

/// `launch_cmd(d, scenario, args) --out OUT --status-file STATUS`, started
/// with its standard output and error piped (for `wait_with_output`).
pub fn spawn_launch(
    d: &Domain,
    scenario: &str,
    args: &[&str],
    out: &Path,
    status: &Path,
) -> std::process::Child {
    launch_cmd(d, scenario, args)
        .arg("--out")
        .arg(out)
        .arg("--status-file")
        .arg(status)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// The command-line arguments of a node of `ftc launch --dry-run`'s list.
pub fn node_args(node: &serde_json::Value) -> Vec<String> {
    node["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap().to_string())
        .collect()
}

/// `tests/python/SCRIPT ARGS` run by the ROS 2 Python in its environment.
pub fn ros_script<S: AsRef<std::ffi::OsStr>>(script: &str, args: &[S]) -> std::process::Output {
    std::process::Command::new(ros_python())
        .arg(repo().join("tests/python").join(script))
        .args(args)
        .envs(ros_env())
        .output()
        .unwrap()
}

/// `tests/python/bag_check.py BAG --msg-dir msgs/msg` (see `check_bag`).
pub fn bag_check(bag: &Path) -> std::process::Output {
    let msgs = repo().join("msgs/msg");
    ros_script(
        "bag_check.py",
        &[bag.as_os_str(), "--msg-dir".as_ref(), msgs.as_os_str()],
    )
}

/// `--mode realtime --period-ms 10 --steps STEPS --respawn -q`: the
/// realtime runs in which nodes are killed (and come back).
pub fn realtime_respawn(steps: &str) -> [&str; 8] {
    [
        "--mode",
        "realtime",
        "--period-ms",
        "10",
        "--steps",
        steps,
        "--respawn",
        "-q",
    ]
}

/// Two run directories hold the same trajectory.csv and summary.json.
pub fn assert_same_run(a: &Path, b: &Path) {
    for f in ["trajectory.csv", "summary.json"] {
        assert!(
            read(&a.join(f)) == read(&b.join(f)),
            "{f} differs: {} vs {}",
            a.display(),
            b.display()
        );
    }
}

/// `ftc sim` of `scenario` into `t/sim` and a lockstep `ftc launch` into
/// `t/dds`, both with `extra`: the same run, byte for byte.
pub fn lockstep_equals_sim(scenario: &str, t: &Path, extra: &[&str]) {
    sim(scenario, &t.join("sim"), extra);
    let mut args = vec!["--mode", "lockstep"];
    args.extend(extra);
    let o = launch(scenario, &t.join("dds"), &args);
    assert_launched(&o);
    assert_same_run(&t.join("sim"), &t.join("dds"));
}

/// One DDS test's own ROS domain and directories: `temp_dir(name)`, the
/// run's output directory `run` in it and its `status.json`.
pub struct RunDirs {
    pub d: Domain,
    pub t: PathBuf,
    pub out: PathBuf,
    pub status: PathBuf,
}

/// A domain of its own (see [`domain`]) and `temp_dir(name)` with `run`
/// and `status.json` in it, for one DDS test.
pub fn run_dirs(name: &str) -> RunDirs {
    let d = domain();
    let t = temp_dir(name);
    RunDirs {
        d,
        out: t.join("run"),
        status: t.join("status.json"),
        t,
    }
}

/// Runs `cmd` and asserts that it exited with 0, with `what` and its
/// standard error if not.
pub fn output_ok(cmd: &mut std::process::Command, what: &str) -> std::process::Output {
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Node binary `bin` run with `args` in ROS domain `domain`, to its end.
pub fn node_output<S: AsRef<std::ffi::OsStr>>(
    bin: &str,
    args: &[S],
    domain: &str,
) -> std::process::Output {
    std::process::Command::new(binary(bin))
        .args(args)
        .env("ROS_DOMAIN_ID", domain)
        .output()
        .unwrap()
}

/// The parameter the `# expect-param: ` line of a file of `params/invalid/`
/// names (`FILE`: the file's own path).
pub fn expected_param(f: &Path) -> String {
    let text = read(f);
    let want = text
        .lines()
        .find_map(|l| l.strip_prefix("# expect-param: "))
        .unwrap();
    if want == "FILE" {
        f.display().to_string()
    } else {
        want.to_string()
    }
}

/// Asserts that a program refused an invalid scenario file: exit code 2
/// and one line of error output that names parameter `want`, no panic;
/// `what` (the program and file) leads the messages.
pub fn assert_refused(o: &std::process::Output, want: &str, what: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{what}: {err}");
    assert!(
        err.contains(&format!("parameter '{want}'")),
        "{what}: {err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{what}: {err}");
    assert!(!err.contains("panicked"));
}

/// The node names rclpy sees in domain `d` (see [`rclpy_node_names`])
/// while `run` goes on; then `run` is stopped (SIGINT). Panics, `what`
/// first, with node_names.py's output if rclpy did not see every node.
pub fn rclpy_sees(
    d: &Domain,
    expect: &[String],
    run: &mut std::process::Child,
    what: &str,
) -> Vec<String> {
    let o = rclpy_node_names(d, expect);
    interrupt(run);
    assert!(
        o.status.success(),
        "{what}rclpy did not see every node: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Runs `cmd`, asserts that it exited with `code` (showing its standard
/// error if not) and returns its standard error.
pub fn exit_stderr(cmd: &mut std::process::Command, code: i32) -> String {
    let o = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "{err}");
    err
}

/// The files in a run's `logs/` directory (none if there is none).
pub fn logs(run: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(run.join("logs"))
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default()
}

/// [`lockstep_equals_sim`] in a fresh `temp_dir(dir)`, which it returns.
pub fn lockstep_equals_sim_in(dir: &str, scenario: &str, extra: &[&str]) -> PathBuf {
    let t = temp_dir(dir);
    lockstep_equals_sim(scenario, &t, extra);
    t
}

/// The `-p` overrides of a periodic, lossless run of 1500 steps with fixed
/// delays (sensor `ts`, actuator `ta` steps), coupling `c`, unstable allowed.
pub fn periodic_fixed(ts: u32, ta: u32, c: &str) -> Vec<String> {
    vec![
        "trigger.law:=periodic".into(),
        "network.loss:=0.0".into(),
        "network.sensor.delay:=fixed".into(),
        format!("network.sensor.delay_fixed:={ts}"),
        "network.actuator.delay:=fixed".into(),
        format!("network.actuator.delay_fixed:={ta}"),
        format!("gains.coupling:={c}"),
        "allow_unstable:=true".into(),
        "steps:=1500".into(),
    ]
}

/// The graphs of one test file on a machine's few cores: most tests run
/// beside each other (`beside_others`, a read guard), a test whose timing
/// needs the cores to itself runs alone (`alone`, a write guard, taken
/// once the running ones are done). A `static` of it is per test binary,
/// so each file orders only its own tests. A test that panicked while
/// holding a guard does not stop the others (the poison is ignored).
pub struct Graphs(std::sync::RwLock<()>);

impl Graphs {
    pub const fn new() -> Graphs {
        Graphs(std::sync::RwLock::new(()))
    }

    pub fn beside_others(&self) -> std::sync::RwLockReadGuard<'_, ()> {
        self.0.read().unwrap_or_else(|e| e.into_inner())
    }

    pub fn alone(&self) -> std::sync::RwLockWriteGuard<'_, ()> {
        self.0.write().unwrap_or_else(|e| e.into_inner())
    }
}

impl Default for Graphs {
    fn default() -> Graphs {
        Graphs::new()
    }
}

pub mod rate;

#[cfg(test)]
mod stale_dirs {
    #[test]
    fn a_dead_process_directories_go_and_a_running_one_stays() {
        let mut child = std::process::Command::new("true").spawn().expect("true");
        let dead = child.id();
        child.wait().expect("wait");
        let tmp = std::env::temp_dir();
        let gone = tmp.join(format!("ftc-stalecheck-{dead}-0-a"));
        let kept = tmp.join(format!("ftc-stalecheck-{}-0-b", std::process::id()));
        let other = tmp.join(format!("ftc-stalechecks-{dead}-0-c"));
        for d in [&gone, &kept, &other] {
            std::fs::create_dir_all(d).unwrap();
        }
        super::remove_stale_dirs("ftc-stalecheck-");
        assert!(!gone.exists(), "{} should be removed", gone.display());
        assert!(kept.exists(), "this process's directory was removed");
        assert!(other.exists(), "another prefix's directory was removed");
        for d in [&kept, &other] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}
