//! `ftc launch --secure KEYSTORE` and the nodes' `ROS_SECURITY_*` (issue
//! 13 item 2): missing credentials stop the launch before anything starts,
//! and a node of an enforcing enclave without them, before it joins the
//! graph, each with an error naming the enclave and the files; with
//! complete credentials the secure lockstep run is `ftc sim`'s byte for
//! byte. That one needs the node binaries built with DDS Security
//! (`--features ftc_rosnode/security`, as `scripts/test.sh` builds them).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use ftc_tests::{
    assert_launched, assert_same_run, binary, domain, launch, launch_cmd, read, repo, sim, temp_dir,
};

fn keystore(out: &Path) {
    let o = Command::new(binary("ftc"))
        .arg("keystore")
        .arg(repo().join("params/paper.yaml"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn openssl(dir: &Path, args: &[&str]) {
    ftc_rosnode::security::openssl(dir, args).unwrap();
}

/// Replaces the certificate of enclave `enclave` of `ks` by one for the
/// same key and name, signed by the keystore's identity CA, valid from
/// 2025-01-01 to 2025-12-01 (`openssl ca` with a back-dated validity):
/// expired.
fn expire_cert(ks: &Path, enclave: &str, work: &Path) {
    std::fs::create_dir_all(work).unwrap();
    let dir = ks.join("enclaves").join(enclave.trim_start_matches('/'));
    let key = dir.join("key.pem");
    let subj = format!("/CN={}", enclave.replace('/', "\\/"));
    openssl(
        work,
        &[
            "req",
            "-new",
            "-key",
            key.to_str().unwrap(),
            "-subj",
            &subj,
            "-out",
            "req.csr",
        ],
    );
    std::fs::write(work.join("index.txt"), "").unwrap();
    std::fs::write(work.join("serial"), "1000\n").unwrap();
    std::fs::write(
        work.join("ca.cnf"),
        "[ca]\ndefault_ca = d\n[d]\ndatabase = index.txt\nnew_certs_dir = .\n\
         serial = serial\ndefault_md = sha256\npolicy = p\n[p]\ncommonName = supplied\n",
    )
    .unwrap();
    let ca = ks.join("public/identity_ca.cert.pem");
    let ca_key = ks.join("private/identity_ca.key.pem");
    openssl(
        work,
        &[
            "ca",
            "-batch",
            "-config",
            "ca.cnf",
            "-cert",
            ca.to_str().unwrap(),
            "-keyfile",
            ca_key.to_str().unwrap(),
            "-startdate",
            "20250101000000Z",
            "-enddate",
            "20251201000000Z",
            "-notext",
            "-in",
            "req.csr",
            "-out",
            "cert.pem",
        ],
    );
    std::fs::copy(work.join("cert.pem"), dir.join("cert.pem")).unwrap();
}

/// `ftc launch paper --steps 20 --secure KS` (lockstep): its exit code,
/// stderr, and that it started nothing (no log written, no launch.json).
fn secure_launch(ks: &Path, out: &Path) -> (Option<i32>, String) {
    let d = domain();
    let o = Command::new(binary("ftc"))
        .arg("launch")
        .arg(repo().join("params/paper.yaml"))
        .args([
            "--mode",
            "lockstep",
            "--steps",
            "20",
            "-q",
            "--no-record",
            "--secure",
        ])
        .arg(ks)
        .arg("--out")
        .arg(out)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .unwrap();
    let logs = ftc_tests::logs(out);
    assert!(logs.is_empty(), "nodes were started: {logs:?}");
    assert!(!out.join("launch.json").exists());
    assert!(!out.join("trajectory.csv").exists());
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Issue 13: RustDDS does not check a certificate's dates; the launcher
/// does, and the signatures, before step 0. An expired certificate, a
/// certificate signed by another CA, and a missing one each stop
/// `ftc launch --secure` before anything starts, naming the enclave, the
/// file and what is wrong.
#[test]
fn a_launch_with_an_expired_foreign_or_missing_certificate_starts_nothing() {
    let t = temp_dir("secure-invalid");
    let ks = t.join("ks");
    keystore(&ks);
    let other = t.join("other");
    keystore(&other);
    let enclaves = ks.join("enclaves");
    let cert = |e: &str| enclaves.join(e).join("cert.pem");
    let good = std::fs::read(cert("follower_1/agent")).unwrap();
    // Expired.
    expire_cert(&ks, "/follower_1/agent", &t.join("ca"));
    let (code, err) = secure_launch(&ks, &t.join("run-expired"));
    assert_eq!(code, Some(1), "{err}");
    for want in [
        "no valid credentials for 1 enclave(s), nothing started",
        "/follower_1/agent (cert.pem expired at Dec  1 00:00:00 2025 GMT (now ",
    ] {
        assert!(err.contains(want), "{want}: {err}");
    }
    std::fs::write(cert("follower_1/agent"), &good).unwrap();
    // Signed by another keystore's CA (valid dates, its own key).
    std::fs::copy(
        other.join("enclaves/follower_2/controller/cert.pem"),
        cert("follower_2/controller"),
    )
    .unwrap();
    let (code, err) = secure_launch(&ks, &t.join("run-foreign"));
    assert_eq!(code, Some(1), "{err}");
    for want in [
        "no valid credentials for 1 enclave(s), nothing started",
        "/follower_2/controller (cert.pem is not signed by identity_ca.cert.pem (its signature \
         does not verify with the CA's key); key.pem is not the key of cert.pem)",
    ] {
        assert!(err.contains(want), "{want}: {err}");
    }
    // Missing, and permissions signed by the other keystore's CA.
    std::fs::remove_file(cert("follower_2/controller")).unwrap();
    std::fs::remove_file(cert("leader/observer")).unwrap();
    std::fs::remove_file(enclaves.join("follower_3/agent/permissions.p7s")).unwrap();
    std::fs::copy(
        other.join("enclaves/follower_3/agent/permissions.p7s"),
        enclaves.join("follower_3/agent/permissions.p7s"),
    )
    .unwrap();
    let (code, err) = secure_launch(&ks, &t.join("run-missing"));
    assert_eq!(code, Some(1), "{err}");
    for want in [
        "no valid credentials for 3 enclave(s), nothing started",
        "/leader/observer (cert.pem)",
        "/follower_2/controller (cert.pem)",
        "/follower_3/agent (permissions.p7s does not verify against permissions_ca.cert.pem (",
    ] {
        assert!(err.contains(want), "{want}: {err}");
    }
}

#[test]
fn a_launch_without_credentials_for_every_enclave_starts_nothing() {
    let t = temp_dir("secure-missing");
    let ks = t.join("ks");
    keystore(&ks);
    let ctl = ks.join("enclaves/follower_2/controller");
    std::fs::remove_file(ctl.join("key.pem")).unwrap();
    std::fs::write(ctl.join("permissions.p7s"), "").unwrap();
    std::fs::remove_dir_all(ks.join("enclaves/ftc_launch")).unwrap();
    let d = domain();
    let out = t.join("run");
    let o = Command::new(binary("ftc"))
        .arg("launch")
        .arg(repo().join("params/paper.yaml"))
        .args(["--steps", "20", "-q", "--no-record", "--secure"])
        .arg(&ks)
        .arg("--out")
        .arg(&out)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    for want in [
        "no valid credentials for 2 enclave(s), nothing started",
        "/follower_2/controller (key.pem, permissions.p7s)",
        "/ftc_launch (identity_ca.cert.pem, cert.pem, key.pem",
        "ftc keystore",
    ] {
        assert!(err.contains(want), "{want}: {err}");
    }
    // No node was started: no log has anything in it, no launch.json.
    let logs = ftc_tests::logs(&out);
    assert!(logs.is_empty(), "{logs:?}");
    assert!(!out.join("launch.json").exists());
    // One participant per enclave: not with --group agent.
    let err = ftc_tests::exit_stderr(
        Command::new(binary("ftc"))
            .arg("launch")
            .arg(repo().join("params/paper.yaml"))
            .args(["--group", "agent", "-q", "--secure"])
            .arg(&ks)
            .env("ROS_DOMAIN_ID", d.id.to_string()),
        1,
    );
    assert!(err.contains("--secure needs --group node"));
}

#[test]
fn a_node_of_an_enforcing_enclave_without_credentials_exits_before_joining() {
    let t = temp_dir("secure-node");
    let ks = t.join("ks");
    keystore(&ks);
    let d = domain();
    let run = |enclave: &str, strategy: &str| {
        let start = Instant::now();
        let o = Command::new(binary("agent_node"))
            .args(["--ros-args", "--params-file"])
            .arg(repo().join("params/paper.yaml"))
            .args(["-p", "agent:=1"])
            .env("ROS_DOMAIN_ID", d.id.to_string())
            .env("ROS_SECURITY_ENABLE", "true")
            .env("ROS_SECURITY_KEYSTORE", &ks)
            .env("ROS_SECURITY_ENCLAVE", enclave)
            .env("ROS_SECURITY_STRATEGY", strategy)
            .output()
            .unwrap();
        (o, start.elapsed())
    };
    // An enclave the keystore does not have.
    let (o, took) = run("/intruder", "Enforce");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("enclave /intruder")
            && err.contains("missing or empty: identity_ca.cert.pem, cert.pem, key.pem")
            && err.contains("Enforce"),
        "{err}"
    );
    assert!(took < Duration::from_secs(10), "{took:?}");
    // An enclave whose certificate is gone.
    std::fs::remove_file(ks.join("enclaves/follower_1/agent/cert.pem")).unwrap();
    let (o, _) = run("/follower_1/agent", "Enforce");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("missing or empty: cert.pem"), "{err}");
    // A strategy that is not one.
    let (o, _) = run("/follower_1/agent", "Strict");
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("ROS_SECURITY_STRATEGY 'Strict'"));
    // An enclave whose certificate has expired (its other files valid).
    expire_cert(&ks, "/follower_1/agent", &t.join("ca"));
    let (o, took) = run("/follower_1/agent", "Enforce");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("enclave /follower_1/agent")
            && err
                .contains("has no valid credentials: cert.pem expired at Dec  1 00:00:00 2025 GMT")
            && err.contains("Enforce"),
        "{err}"
    );
    assert!(took < Duration::from_secs(10), "{took:?}");
}

/// The whole graph of `params/paper.yaml` authenticated, access-controlled
/// and encrypted (every participant with its own enclave of one keystore):
/// the lockstep run gives the reference simulation's trajectory.csv and
/// summary.json, byte for byte.
#[test]
fn a_secure_lockstep_run_equals_the_simulation() {
    let t = temp_dir("secure-run");
    let ks = t.join("ks");
    keystore(&ks);
    let steps = ["--steps", "300"];
    sim("paper", &t.join("sim"), &steps);
    let ks = ks.to_str().unwrap();
    let mut args = vec!["--mode", "lockstep", "--no-record", "--secure", ks];
    args.extend(steps);
    let o = launch("paper", &t.join("dds"), &args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !err.contains("this build has none"),
        "the node binaries have no DDS Security: build them with \
         `cargo build --release --workspace --features ftc_rosnode/security` \
         (scripts/test.sh does): {err}"
    );
    assert_launched(&o);
    assert_same_run(&t.join("sim"), &t.join("dds"));
}

// ------------------------------------------------------------ attacks

/// What a forger sent (publish calls that returned Ok), by kind.
#[derive(Debug, Default)]
struct Sent {
    control_in: u64,
    packets_in: u64,
    fault_inject: u64,
    clock: u64,
    set_parameters: u64,
    /// The last step it saw on /follower_1/state (None: it read none).
    saw_step: Option<u64>,
}

/// A participant outside the suite, in its own thread, publishing
/// well-formed forgeries on every input topic of the suite's nodes until
/// stopped: on each follower's `control_in` a delivery of one sequence of
/// the right size with u = 5.0 and on its `packets_in` one packet of the
/// leader, both for the step after the last it read on
/// `/follower_1/state` (before any: step 389 r mod 1000 in round r, steps
/// spread over a run of 1000), without the run token; on every agent's
/// `fault_inject` an actuator step fault of amplitude 5.0 from the next
/// step; on `/clock` that next step (every 10 ms); and, as `ros2 param
/// set` would, `trigger.eps := 10.0` to `/follower_1/observer` and
/// `network.loss := 1.0` to `/netsim` (every 100 ms). `env`: its
/// `ROS_SECURITY_*` (empty: none).
struct Forger {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Result<Sent, String>>,
}

impl Forger {
    fn start(domain: u16, name: &str, env: Vec<(&'static str, String)>) -> Forger {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (flag, name) = (stop.clone(), name.to_string());
        let thread = std::thread::spawn(move || {
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .map_err(|e| e.to_string())?
                .block_on(forge(domain, &name, env, flag))
        });
        Forger { stop, thread }
    }

    fn stop(self) -> Result<Sent, String> {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        self.thread.join().unwrap()
    }
}

async fn forge(
    domain: u16,
    name: &str,
    env: Vec<(&'static str, String)>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<Sent, String> {
    use ftc_msgs::ftc_msgs::{
        AgentState, ControlDelivery, ControlSequence, FaultCommand, PacketDelivery, TriggerPacket,
    };
    use ftc_msgs::rosgraph_msgs::Clock;
    use ftc_rosnode::host::{create_publisher, create_subscription};
    use ftc_rosnode::topics::QosClass;
    use futures::StreamExt;
    use ros2_client::parameters::{raw, ParameterValue};
    use ros2_client::rcl_interfaces::{SetParametersRequest, SetParametersResponse};
    use ros2_client::{Name, NodeName, NodeOptions, ServiceMapping, ServiceTypeName};
    let get = |k: &str| env.iter().find(|(n, _)| *n == k).map(|(_, v)| v.clone());
    let ctx = ftc_rosnode::context_in(domain, &get)?;
    let mut node = ctx
        .new_node(
            NodeName::new("/", name).map_err(|e| e.to_string())?,
            NodeOptions::new().sim_time_reader(false),
        )
        .map_err(|e| format!("{e:?}"))?;
    let (followers, m, horizon) = (4u32, 1u32, 3u32);
    let ns = |i: u32| ftc_params::agent_namespace(i as usize);
    let mut controls = Vec::new();
    let mut packets = Vec::new();
    for i in 1..=followers {
        controls.push(create_publisher::<ControlDelivery>(
            &mut node,
            &format!("{}/control_in", ns(i)),
            QosClass::Deliveries,
        )?);
        packets.push(create_publisher::<PacketDelivery>(
            &mut node,
            &format!("{}/packets_in", ns(i)),
            QosClass::Deliveries,
        )?);
    }
    let mut faults = Vec::new();
    for i in 0..=followers {
        faults.push(create_publisher::<FaultCommand>(
            &mut node,
            &format!("{}/fault_inject", ns(i)),
            QosClass::Command,
        )?);
    }
    let clock = create_publisher::<Clock>(&mut node, "/clock", QosClass::Clock)?;
    let service_qos = ros2_client::qos::QosProfile::publisher_default()
        .history(ros2_client::qos::History::KeepLast { depth: 1 });
    let mut params = Vec::new();
    for (target, p, v) in [
        ("/follower_1/observer", "trigger.eps", 10.0),
        ("/netsim", "network.loss", 1.0),
    ] {
        let c = node
            .create_client::<SetParametersRequest, SetParametersResponse>(
                ServiceMapping::Enhanced,
                &Name::new(target, "set_parameters").map_err(|e| e.to_string())?,
                &ServiceTypeName::new("rcl_interfaces", "SetParameters"),
                service_qos.clone(),
                service_qos.clone(),
            )
            .map_err(|e| format!("cannot create the client of {target}/set_parameters: {e:?}"))?;
        let value = raw::ParameterValue::from(ParameterValue::Double(v));
        params.push((
            c,
            raw::Parameter {
                name: p.to_string(),
                value,
            },
        ));
    }
    let state = create_subscription::<AgentState>(&mut node, "/follower_1/state", QosClass::Step)?;
    let spinner = node.spinner().map_err(|e| format!("{e:?}"))?;
    tokio::spawn(async move {
        let _ = spinner.spin().await;
    });
    let states = state.async_stream();
    futures::pin_mut!(states);
    let mut sent = Sent::default();
    let ok = |r: bool, n: &mut u64| *n += u64::from(r);
    let mut round = 0u64;
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        // The latest step seen, without waiting.
        while let Ok(Some(Ok((s, _)))) =
            tokio::time::timeout(Duration::from_millis(1), states.next()).await
        {
            sent.saw_step = Some(sent.saw_step.map_or(s.step, |k| k.max(s.step)));
        }
        // Without the state (a secure graph), steps spread over the run's.
        let k = sent.saw_step.map_or(round * 389 % 1000, |s| s + 1);
        for (i, (c, p)) in (1..=followers).zip(controls.iter().zip(&packets)) {
            let seq = ControlSequence {
                agent: i,
                generation_step: k,
                horizon,
                m,
                u: vec![5.0; ((horizon + 1) * m) as usize],
                ..Default::default()
            };
            let d = ControlDelivery {
                step: k,
                receiver: i,
                sequences: vec![seq],
                run_token: 0x5eed,
                ..Default::default()
            };
            ok(c.publish(d).is_ok(), &mut sent.control_in);
            let packet = TriggerPacket {
                agent: 0,
                stamp_step: k,
                x_hat: vec![0.0; 2],
                f_a_hat: vec![0.0],
                u: vec![0.0],
                ..Default::default()
            };
            let d = PacketDelivery {
                step: k,
                receiver: i,
                packets: vec![packet],
                run_token: 0x5eed,
                ..Default::default()
            };
            ok(p.publish(d).is_ok(), &mut sent.packets_in);
        }
        for (i, f) in (0..=followers).zip(&faults) {
            let c = FaultCommand {
                agent: i,
                kind: "actuator".into(),
                component: 0,
                shape: "step".into(),
                onset: -1,
                end: -1,
                amplitude: 5.0,
                ..Default::default()
            };
            ok(f.publish(c).is_ok(), &mut sent.fault_inject);
        }
        let t = (k as f64 * 0.05 * 1e9) as i64;
        let c = Clock {
            clock: ftc_msgs::builtin_interfaces::Time {
                sec: (t / 1_000_000_000) as i32,
                nanosec: (t % 1_000_000_000) as u32,
            },
        };
        ok(clock.publish(c).is_ok(), &mut sent.clock);
        // Parameter requests at a tenth of the rate: the nodes answer each.
        for (c, p) in params.iter().filter(|_| round.is_multiple_of(10)) {
            let r = c.send_request(SetParametersRequest {
                parameter: vec![p.clone()],
            });
            ok(r.is_ok(), &mut sent.set_parameters);
        }
        round += 1;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    Ok(sent)
}

/// `ftc launch paper --mode lockstep --steps 1000 [--secure KS]` in domain
/// `d` with a forger (`forger_env`: its ROS_SECURITY_*) publishing from
/// before the launch to its end: the launch's output and what the
/// forger sent.
fn launch_under_forgery(
    t: &Path,
    which: &str,
    secure: Option<&Path>,
    forger_env: Vec<(&'static str, String)>,
) -> (std::process::Output, Sent, std::path::PathBuf) {
    let d = domain();
    let out = t.join(which);
    let forger = Forger::start(d.id, "forger", forger_env);
    let mut args = vec!["--mode", "lockstep", "--steps", STEPS, "--no-record", "-q"];
    let ks;
    if let Some(k) = secure {
        ks = k.to_str().unwrap().to_string();
        args.extend(["--secure", ks.as_str()]);
    }
    let o = launch_cmd(&d, "paper", &args)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let sent = forger
        .stop()
        .unwrap_or_else(|e| panic!("the forger failed: {e}"));
    (o, sent, out)
}

const STEPS: &str = "1000";

/// The counters of launch.json: `node`'s `key` (0 when absent).
fn counter(run: &Path, node: &str, key: &str) -> u64 {
    let l: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("launch.json")).unwrap()).unwrap();
    l["node_counters"][node][key].as_u64().unwrap_or(0)
}

/// A secure run under forgery: it completed and equals the simulation
/// byte for byte; no node refused anything for a reason the forgeries
/// give (every `rejected:*` but `stale` and `duplicate`, which DDS's own
/// repairs can give in a clean run: printed) nor injected a fault, and
/// neither the observer nor the relay set a parameter; while the forger
/// sent every kind and read nothing.
fn assert_untouched(t: &Path, o: &std::process::Output, sent: &Sent, run: &Path) {
    assert_launched(o);
    println!("forger sent: {sent:?}");
    assert!(
        sent.control_in > 0
            && sent.packets_in > 0
            && sent.fault_inject > 0
            && sent.clock > 0
            && sent.set_parameters > 0,
        "{sent:?}"
    );
    assert_eq!(sent.saw_step, None, "the forger read the graph's state");
    assert_same_run(&t.join("sim"), run);
    let l: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("launch.json")).unwrap()).unwrap();
    let nodes = l["node_counters"].as_object().unwrap();
    assert_eq!(nodes.len(), 15, "{nodes:?}");
    for (n, c) in nodes {
        for (k, v) in c.as_object().unwrap() {
            let repair = k == "rejected:stale" || k == "rejected:duplicate" || k == "rejected";
            if k.starts_with("rejected") && repair && v.as_u64() != Some(0) {
                println!("{n} {k}: {v}");
            } else if k.starts_with("rejected") || k == "faults_injected" {
                assert_eq!(v.as_u64(), Some(0), "{n} {k}: {c}");
            }
        }
        assert_eq!(counter(run, n, "rejected:wrong_sender"), 0, "{n}");
    }
    for log in ["netsim.log", "follower_1.observer.log"] {
        let text = read(&run.join("logs").join(log));
        assert!(!text.contains("parameter network.loss set"), "{log}");
        assert!(!text.contains("parameter trigger.eps set"), "{log}");
    }
}

/// `ftc keystore paper --out KS --extra-enclave /intruder`.
fn keystore_with_intruder(ks: &Path) {
    let o = Command::new(binary("ftc"))
        .arg("keystore")
        .arg(repo().join("params/paper.yaml"))
        .arg("--out")
        .arg(ks)
        .args(["--extra-enclave", "/intruder"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Issue 13, item 2 (a): a participant without DDS Security (no
/// certificate) publishes the forgeries of [`Forger`] during a secure
/// lockstep run: the governance admits no unauthenticated participant,
/// so none reaches a node (no counter moves, the forger reads nothing)
/// and the run is the simulation's.
#[test]
fn an_unauthenticated_forger_changes_nothing_in_a_secure_run() {
    let t = temp_dir("secure-forger-unauth");
    let ks = t.join("ks");
    keystore(&ks);
    sim("paper", &t.join("sim"), &["--steps", STEPS]);
    let (o, sent, run) = launch_under_forgery(&t, "secure", Some(&ks), Vec::new());
    assert_untouched(&t, &o, &sent, &run);
}

/// Issue 13, item 2 (b): a participant authenticated by the keystore's CA
/// (its enclave `/intruder`, `ftc keystore --extra-enclave`) whose
/// permissions grant no suite topic. With its own permissions RustDDS
/// refuses it the forgers' writers when it makes them. With permissions
/// granting every topic, signed by a CA of its own (its local
/// permissions CA, so that its participant starts), it publishes the
/// forgeries during a secure lockstep run: the nodes check its
/// permissions against the keystore's permissions CA, so none reaches a
/// node and the run is the simulation's.
#[test]
fn an_authenticated_forger_without_permissions_changes_nothing_in_a_secure_run() {
    let t = temp_dir("secure-forger-auth");
    let ks = t.join("ks");
    keystore_with_intruder(&ks);
    let d = domain();
    // Its own permissions: the writers are refused.
    let env = ftc_rosnode::security::env_for(&ks, "/intruder").to_vec();
    let forger = Forger::start(d.id, "intruder", env);
    let e = forger
        .stop()
        .expect_err("the intruder made writers its permissions do not grant");
    assert!(
        e.contains("/follower_1/control_in") && e.to_lowercase().contains("not allowed"),
        "{e}"
    );
    // Its certificate and key, permissions of its own making.
    let own = t.join("own");
    let enclave = own.join("enclaves/intruder");
    std::fs::create_dir_all(&enclave).unwrap();
    let theirs = ks.join("enclaves/intruder");
    for f in ["cert.pem", "key.pem", "identity_ca.cert.pem"] {
        std::fs::copy(theirs.join(f), enclave.join(f)).unwrap();
    }
    let ca = t.join("ca");
    std::fs::create_dir_all(&ca).unwrap();
    ftc_rosnode::security::new_ca(&ca, "ca.key", "ca.pem", "intruder_ca", 10).unwrap();
    std::fs::copy(ca.join("ca.pem"), enclave.join("permissions_ca.cert.pem")).unwrap();
    let xml = std::fs::read_to_string(theirs.join("permissions.xml")).unwrap();
    let all = xml
        .replace(
            "<topic>rt/rosout</topic>",
            "<topic>rt/rosout</topic><topic>*</topic>",
        )
        .replace(
            "<topic>rt/clock</topic>",
            "<topic>rt/clock</topic><topic>*</topic>",
        );
    assert_eq!(all.matches("<topic>*</topic>").count(), 2);
    std::fs::write(enclave.join("permissions.xml"), all).unwrap();
    std::fs::copy(
        ks.join("enclaves/governance.xml"),
        enclave.join("governance.xml"),
    )
    .unwrap();
    for doc in ["permissions", "governance"] {
        openssl(
            &enclave,
            &[
                "smime",
                "-sign",
                "-text",
                "-in",
                &format!("{doc}.xml"),
                "-out",
                &format!("{doc}.p7s"),
                "-signer",
                ca.join("ca.pem").to_str().unwrap(),
                "-inkey",
                ca.join("ca.key").to_str().unwrap(),
            ],
        );
    }
    sim("paper", &t.join("sim"), &["--steps", STEPS]);
    let (o, sent, run) = launch_under_forgery(
        &t,
        "secure",
        Some(&ks),
        ftc_rosnode::security::env_for(&own, "/intruder").to_vec(),
    );
    assert_untouched(&t, &o, &sent, &run);
}

/// The forger against a plain graph (the control of the secure runs
/// below: what they must stop). It reads the graph's state, its parameter
/// requests are applied (the nodes log each), and the run is not the
/// simulation's: either it completes with another trajectory, the
/// agents and controllers having refused its deliveries as
/// `rejected:wrong_sender` (no run token) and the agents applied its
/// fault commands, or it stalls: a step is not closed within 30 s (in 14
/// of 17 runs, at step 64-83, "no row yet from /netsim or a controller";
/// the cause, among thousands of accepted faults and parameter sets, is
/// not looked into).
#[test]
fn the_forger_reaches_a_plain_graph() {
    let t = temp_dir("secure-forger-plain");
    sim("paper", &t.join("sim"), &["--steps", STEPS]);
    let (o, sent, run) = launch_under_forgery(&t, "plain", None, Vec::new());
    println!("forger sent (plain): {sent:?}");
    assert!(
        sent.saw_step.is_some(),
        "the forger read no state: {sent:?}"
    );
    for (log, want) in [
        ("netsim.log", "parameter network.loss set to Double(1.0)"),
        (
            "follower_1.observer.log",
            "parameter trigger.eps set to Double(10.0)",
        ),
    ] {
        let text = read(&run.join("logs").join(log));
        assert!(text.contains(want), "{log}: no '{want}'");
    }
    if !o.status.success() {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("not finished after 30 s"), "{err}");
        println!("the plain run stalled: {err}");
        return;
    }
    let agent = counter(&run, "/follower_1/agent", "rejected:wrong_sender");
    let ctl = counter(&run, "/follower_1/controller", "rejected:wrong_sender");
    assert!(
        agent > 0 && ctl > 0,
        "agent {agent}, controller {ctl} wrong_sender"
    );
    assert!(counter(&run, "/leader/agent", "faults_injected") > 0);
    let same = read(&t.join("sim/trajectory.csv")) == read(&run.join("trajectory.csv"));
    assert!(!same, "the forgeries changed nothing in a plain run");
}
