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

use ftc_tests::{assert_launched, assert_same_run, binary, domain, launch, repo, sim, temp_dir};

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
    let o = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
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
    let logs: Vec<_> = std::fs::read_dir(out.join("logs"))
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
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
    let logs: Vec<_> = std::fs::read_dir(out.join("logs"))
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    assert!(logs.is_empty(), "{logs:?}");
    assert!(!out.join("launch.json").exists());
    // One participant per enclave: not with --group agent.
    let o = Command::new(binary("ftc"))
        .arg("launch")
        .arg(repo().join("params/paper.yaml"))
        .args(["--group", "agent", "-q", "--secure"])
        .arg(&ks)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--secure needs --group node"));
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
