//! `ftc keystore SCENARIO --out DIR`: an SROS2 keystore for a scenario's
//! graph, laid out as `ros2 security create_keystore` and `create_enclave`
//! (Jazzy) write it:
//!
//! ```text
//! DIR/public/{ca,identity_ca,permissions_ca}.cert.pem
//! DIR/private/{ca,identity_ca,permissions_ca}.key.pem
//! DIR/enclaves/governance.{xml,p7s}
//! DIR/enclaves/<enclave>/{cert,key}.pem, identity_ca.cert.pem, permissions_ca.cert.pem,
//!                        governance.p7s, permissions.{xml,p7s}
//! ```
//!
//! One CA (ECDSA P-256, as sros2), which is both the identity and the
//! permissions CA (`identity_ca.*` and `permissions_ca.*` are symbolic links
//! to `ca.*`, and an enclave's CA certificates and governance are links into
//! `public/` and `enclaves/`, as sros2 makes them). One enclave per node of
//! the graph (its full name: `/follower_1/agent`), plus `/ftc_launch` (the
//! launcher's collector), `/recorder` and the user's `--fault-publisher`s.
//! Each enclave's permissions grant exactly the topics its node uses
//! ([`endpoints`], from the topic table), plus what every ROS 2 node of
//! ros2-client has (`rt/rosout`, `rt/parameter_events`,
//! `ros_discovery_info`, its own parameter services); default DENY.
//! The cryptography is the `openssl` command-line tool's (key generation,
//! certificates, S/MIME signatures): nothing is hand-rolled here.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use ftc_params::agent_namespace;
use ftc_rosnode::security::{new_ca, new_key, openssl, subject};
use ftc_rosnode::topics;

use crate::ScenarioArgs;

#[derive(Args)]
pub struct KeystoreArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// The keystore directory to create (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// An enclave of yours (e.g. /operator) that may publish fault commands
    /// on every agent's fault_inject (repeatable). Nobody else may.
    #[arg(long = "fault-publisher", value_name = "ENCLAVE")]
    pub fault_publishers: Vec<String>,
    /// An enclave of yours (e.g. /monitor) with a certificate of the
    /// keystore's CA whose permissions grant no topic of the suite: only
    /// what every ros2-client node has (rosout, parameter events, the ROS
    /// graph, reading /clock, its own parameter services). Repeatable.
    #[arg(long = "extra-enclave", value_name = "ENCLAVE")]
    pub extra_enclaves: Vec<String>,
    /// Days the certificates and permissions are valid, from now.
    #[arg(long, default_value_t = 365)]
    pub days: u32,
}

/// The ROS domain ids the governance and permissions cover (ROS 2's advice:
/// 0..=101 and 215..=232; the range is the one sros2 writes).
const DOMAINS: (u32, u32) = (0, 230);

/// The launcher's node and the recorder (README, "The ROS 2 graph").
const LAUNCHER: &str = "/ftc_launch";
const RECORDER: &str = "/recorder";
/// `ftc bench-dds`'s nodes (and, with `--secure`, their enclaves).
pub const BENCH_SENDER: &str = "/ftc_bench_tx";
pub const BENCH_RECEIVER: &str = "/ftc_bench_rx";
/// The direct path of `ftc bench-dds`'s latency pings.
pub const BENCH_DIRECT: &str = "/ftc_bench/direct";

/// Which node an enclave is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Member {
    Relay,
    Agent(usize),
    Observer(usize),
    Controller(usize),
    Launcher,
    Recorder,
    /// A user's enclave that may publish fault commands.
    FaultPublisher(String),
    /// A user's enclave that may use no topic of the suite
    /// (`--extra-enclave`).
    Extra(String),
    /// `ftc bench-dds --secure`'s two participants: the sender of the
    /// latency pings (the leader's packet, and the direct path's topic)
    /// and their receiver (follower 1's packet deliveries, the direct path).
    BenchSender,
    BenchReceiver,
}

impl Member {
    /// The enclave's name: the node's full name (or the user's).
    pub fn enclave(&self) -> String {
        let ns = |i: &usize| agent_namespace(*i);
        match self {
            Member::Relay => topics::NETSIM.to_string(),
            Member::Agent(i) => format!("{}/agent", ns(i)),
            Member::Observer(i) => format!("{}/observer", ns(i)),
            Member::Controller(i) => format!("{}/controller", ns(i)),
            Member::Launcher => LAUNCHER.to_string(),
            Member::Recorder => RECORDER.to_string(),
            Member::FaultPublisher(e) | Member::Extra(e) => e.clone(),
            Member::BenchSender => BENCH_SENDER.to_string(),
            Member::BenchReceiver => BENCH_RECEIVER.to_string(),
        }
    }
}

/// Every enclave of a graph of `followers` followers.
pub fn members(followers: usize, fault_publishers: &[String]) -> Vec<Member> {
    let mut m = vec![Member::Relay, Member::Launcher, Member::Recorder];
    for i in 0..=followers {
        m.push(Member::Agent(i));
        m.push(Member::Observer(i));
        if i > 0 {
            m.push(Member::Controller(i));
        }
    }
    m.extend(fault_publishers.iter().cloned().map(Member::FaultPublisher));
    m
}

/// What a member publishes and subscribes to (ROS topic names), in any
/// mode (lockstep, realtime, use_sim_time): the suite's topics as the
/// nodes' wiring uses them (`node.rs` of each crate, the launcher's
/// collector), which is what the topic table says.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Endpoints {
    pub publish: Vec<String>,
    pub subscribe: Vec<String>,
}

pub fn endpoints(m: &Member, followers: usize) -> Endpoints {
    let at = |i: usize, t: &str| format!("{}/{t}", agent_namespace(i));
    let s = |t: &str| t.to_string();
    let (mut publish, mut subscribe) = (Vec::new(), Vec::new());
    // Every suite node announces itself and reports its health.
    let member_of_graph = !matches!(
        m,
        Member::FaultPublisher(_) | Member::Extra(_) | Member::BenchSender | Member::BenchReceiver
    );
    if member_of_graph && *m != Member::Launcher {
        publish.extend([s(topics::READY), s(topics::DIAGNOSTICS)]);
    }
    match m {
        Member::Relay => {
            publish.extend([
                s(topics::CLOCK),
                s(topics::LINK_STATS),
                s(topics::STEP_CLOSED),
                s(topics::START_TIME),
            ]);
            for i in 1..=followers {
                publish.extend([at(i, topics::PACKETS_IN), at(i, topics::CONTROL_IN)]);
                subscribe.push(at(i, topics::CONTROL));
            }
            for i in 0..=followers {
                subscribe.push(at(i, topics::PACKET));
            }
            subscribe.extend([s(topics::STEP_DONE), s(topics::READY), s(topics::CLOCK)]);
        }
        Member::Agent(i) => {
            publish.extend([at(*i, topics::OUTPUT), at(*i, topics::STATE)]);
            if *i > 0 {
                subscribe.push(at(*i, topics::CONTROL_IN));
            }
            subscribe.extend([
                at(*i, topics::FAULT_INJECT),
                s(topics::CLOCK),
                s(topics::START_TIME),
            ]);
        }
        Member::Observer(i) => {
            publish.extend([
                at(*i, topics::ESTIMATE),
                at(*i, topics::TRIGGER),
                at(*i, topics::PACKET),
                s(topics::STEP_DONE),
            ]);
            subscribe.push(at(*i, topics::OUTPUT));
        }
        Member::Controller(i) => {
            publish.extend([at(*i, topics::CONTROL), s(topics::STEP_DONE)]);
            subscribe.push(at(*i, topics::PACKETS_IN));
        }
        Member::Launcher => {
            publish.push(s(topics::STEP_DONE));
            for i in 0..=followers {
                for t in [
                    topics::STATE,
                    topics::OUTPUT,
                    topics::ESTIMATE,
                    topics::TRIGGER,
                ] {
                    subscribe.push(at(i, t));
                }
            }
            subscribe.extend([
                s(topics::READY),
                s(topics::START_TIME),
                s(topics::STEP_CLOSED),
                s(topics::LINK_STATS),
                s(topics::DIAGNOSTICS),
            ]);
        }
        Member::Recorder => {
            subscribe.extend(recorder_node::node::suite_topics(followers + 1));
        }
        Member::FaultPublisher(_) => {
            publish.extend((0..=followers).map(|i| at(i, topics::FAULT_INJECT)));
        }
        Member::Extra(_) => {}
        Member::BenchSender => publish.extend([at(0, topics::PACKET), s(BENCH_DIRECT)]),
        Member::BenchReceiver => {
            subscribe.extend([at(1, topics::PACKETS_IN), s(BENCH_DIRECT)]);
        }
    }
    Endpoints { publish, subscribe }
}

/// The DDS topic of a ROS topic (`/a/b` -> `rt/a/b`).
pub fn dds_topic(ros: &str) -> String {
    format!("rt/{}", ros.trim_start_matches('/'))
}

/// The DDS topics an enclave's permissions grant: its [`endpoints`], and
/// what every ros2-client node has (rosout, parameter events, the ROS
/// graph's `ros_discovery_info`, /clock, its parameter services).
pub fn granted(m: &Member, followers: usize) -> Endpoints {
    let e = endpoints(m, followers);
    let mut publish: Vec<String> = e.publish.iter().map(|t| dds_topic(t)).collect();
    let mut subscribe: Vec<String> = e.subscribe.iter().map(|t| dds_topic(t)).collect();
    let node = m.enclave();
    let node = node.trim_start_matches('/');
    publish.extend([
        "rt/rosout".to_string(),
        "rt/parameter_events".to_string(),
        "ros_discovery_info".to_string(),
        format!("rr/{node}/*"),
    ]);
    // ros2-client's node makes the /clock topic (for use_sim_time) in any case.
    subscribe.extend([
        "ros_discovery_info".to_string(),
        "rt/clock".to_string(),
        format!("rq/{node}/*"),
    ]);
    for v in [&mut publish, &mut subscribe] {
        v.sort();
        v.dedup();
    }
    Endpoints { publish, subscribe }
}

/// An enclave name: absolute, of ROS name characters (it becomes a
/// directory and a certificate's common name).
fn check_enclave(e: &str) -> Result<(), String> {
    let ok = e.len() > 1
        && e.starts_with('/')
        && !e.ends_with('/')
        && !e.contains("//")
        && e.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{e}: an enclave is an absolute ROS name such as /operator \
             (letters, digits, '_' and '/')"
        ))
    }
}

pub fn run(a: KeystoreArgs) -> ExitCode {
    let sc = match a.scenario.load_unchecked() {
        Ok(s) => s,
        Err(e) => return crate::fail_input(e),
    };
    for e in a.fault_publishers.iter().chain(&a.extra_enclaves) {
        if let Err(m) = check_enclave(e) {
            eprintln!("error: {m}");
            return ExitCode::from(2);
        }
    }
    let mut ms = members(sc.dims.followers, &a.fault_publishers);
    ms.extend(a.extra_enclaves.iter().cloned().map(Member::Extra));
    let mut names: Vec<String> = ms.iter().map(Member::enclave).collect();
    names.sort();
    if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
        eprintln!(
            "error: the enclave {} is given twice (or is a node's)",
            w[0]
        );
        return ExitCode::from(2);
    }
    match write_keystore(&a.out, &ms, sc.dims.followers, a.days) {
        Ok(()) => {
            println!(
                "wrote the keystore {} with {} enclaves (one CA, ECDSA P-256, valid {} days)",
                a.out.display(),
                ms.len(),
                a.days
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

fn write(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

fn mkdir(path: &Path) -> Result<(), String> {
    std::fs::create_dir_all(path).map_err(|e| format!("cannot create {}: {e}", path.display()))
}

fn symlink(target: &str, link: &Path) -> Result<(), String> {
    std::os::unix::fs::symlink(target, link)
        .map_err(|e| format!("cannot link {} -> {target}: {e}", link.display()))
}

/// Signs `file` (in `dir`) as S/MIME with the permissions CA, as sros2
/// does (clear text, detached signature): `file.p7s` next to it.
fn sign(dir: &Path, ks: &Path, xml: &str, p7s: &str) -> Result<(), String> {
    let cert = ks.join("public/permissions_ca.cert.pem");
    let key = ks.join("private/permissions_ca.key.pem");
    ftc_rosnode::security::smime_sign(dir, &cert, &key, xml, p7s)
}

pub(crate) fn write_keystore(
    ks: &Path,
    ms: &[Member],
    followers: usize,
    days: u32,
) -> Result<(), String> {
    if ks.exists()
        && std::fs::read_dir(ks)
            .map_err(|e| format!("cannot read {}: {e}", ks.display()))?
            .next()
            .is_some()
    {
        return Err(format!(
            "{} exists and is not empty: give a new directory",
            ks.display()
        ));
    }
    let ks = &std::path::absolute(ks).map_err(|e| format!("{}: {e}", ks.display()))?;
    for d in ["public", "private", "enclaves"] {
        mkdir(&ks.join(d))?;
    }
    let days_s = days.to_string();
    // The CA (sros2: one CA for identities and permissions).
    new_ca(
        ks,
        "private/ca.key.pem",
        "public/ca.cert.pem",
        "ftc-mas keystore CA",
        days,
    )?;
    for (dir, f) in [("public", "cert"), ("private", "key")] {
        for ca in ["identity_ca", "permissions_ca"] {
            symlink(
                &format!("ca.{f}.pem"),
                &ks.join(dir).join(format!("{ca}.{f}.pem")),
            )?;
        }
    }
    let enclaves = ks.join("enclaves");
    write(&enclaves.join("governance.xml"), &governance_xml())?;
    sign(&enclaves, ks, "governance.xml", "governance.p7s")?;
    let (not_before, not_after) = validity(days);
    for m in ms {
        enclave(ks, m, followers, &days_s, (&not_before, &not_after))?;
    }
    Ok(())
}

/// One enclave's directory: key, certificate signed by the CA, links to the
/// CA certificates and the governance, signed permissions.
fn enclave(
    ks: &Path,
    m: &Member,
    followers: usize,
    days: &str,
    (not_before, not_after): (&str, &str),
) -> Result<(), String> {
    let name = m.enclave();
    let rel = name.trim_start_matches('/');
    let dir = ks.join("enclaves").join(rel);
    mkdir(&dir)?;
    new_key(&dir, "key.pem")?;
    openssl(
        &dir,
        &[
            "req",
            "-new",
            "-key",
            "key.pem",
            "-subj",
            &subject(&name),
            "-out",
            "req.csr",
        ],
    )?;
    let serial = format!("0x{:x}", getrandom::u64().map_err(|e| e.to_string())? >> 1);
    let ca_cert = ks.join("public/identity_ca.cert.pem").display().to_string();
    let ca_key = ks.join("private/identity_ca.key.pem").display().to_string();
    openssl(
        &dir,
        &[
            "x509",
            "-req",
            "-in",
            "req.csr",
            "-CA",
            &ca_cert,
            "-CAkey",
            &ca_key,
            "-set_serial",
            &serial,
            "-days",
            days,
            "-sha256",
            "-out",
            "cert.pem",
        ],
    )?;
    let _ = std::fs::remove_file(dir.join("req.csr"));
    // Links, relative, as sros2 makes them.
    let up = "../".repeat(rel.split('/').count());
    for f in ["identity_ca.cert.pem", "permissions_ca.cert.pem"] {
        symlink(&format!("{up}../public/{f}"), &dir.join(f))?;
    }
    symlink(&format!("{up}governance.p7s"), &dir.join("governance.p7s"))?;
    let xml = permissions_xml(&name, &granted(m, followers), not_before, not_after);
    write(&dir.join("permissions.xml"), &xml)?;
    sign(&dir, ks, "permissions.xml", "permissions.p7s")
}

/// sros2's default governance: no unauthenticated participant, join
/// access control, discovery, liveliness and every topic's data and
/// metadata encrypted, read and write access controlled.
/// The `<domains>` element of both documents: every ROS_DOMAIN_ID in
/// DOMAINS, indented by `indent` spaces.
fn domains_xml(indent: usize) -> String {
    let (lo, hi) = DOMAINS;
    let lines = [
        "<domains>".to_string(),
        "  <id_range>".to_string(),
        format!("    <min>{lo}</min>"),
        format!("    <max>{hi}</max>"),
        "  </id_range>".to_string(),
        "</domains>".to_string(),
    ];
    lines
        .iter()
        .map(|l| format!("{:indent$}{l}\n", ""))
        .collect()
}

pub fn governance_xml() -> String {
    let domains = domains_xml(6);
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
{domains}      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"#
    )
}

/// An enclave's permissions document (the DDS Security schema sros2
/// writes): one grant for the certificate's subject, the topics it may
/// publish and subscribe to, default DENY.
pub fn permissions_xml(enclave: &str, g: &Endpoints, not_before: &str, not_after: &str) -> String {
    let domains = domains_xml(8);
    let list = |ts: &[String]| -> String {
        ts.iter()
            .map(|t| format!("            <topic>{t}</topic>\n"))
            .collect()
    };
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{enclave}">
      <subject_name>CN={enclave}</subject_name>
      <validity>
        <not_before>{not_before}</not_before>
        <not_after>{not_after}</not_after>
      </validity>
      <allow_rule>
{domains}        <publish>
          <topics>
{pubs}          </topics>
        </publish>
        <subscribe>
          <topics>
{subs}          </topics>
        </subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"#,
        pubs = list(&g.publish),
        subs = list(&g.subscribe),
    )
}

/// Now and `days` days later, as the permissions' validity (UTC, ISO 8601).
fn validity(days: u32) -> (String, String) {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    (iso8601(now), iso8601(now + u64::from(days) * 86_400))
}

/// Seconds since the epoch as `YYYY-MM-DDTHH:MM:SS` (UTC; the civil
/// calendar from days, H. Hinnant's algorithm).
pub fn iso8601(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates() {
        assert_eq!(iso8601(0), "1970-01-01T00:00:00");
        assert_eq!(iso8601(951_782_400), "2000-02-29T00:00:00");
        assert_eq!(iso8601(1_797_332_271), "2026-12-15T10:57:51");
    }

    /// Every topic a member publishes (subscribes to) is one the topic
    /// table gives that kind of node (`publishers`, `subscribers`).
    #[test]
    fn endpoints_are_the_topic_tables() {
        let n = 3;
        let word = |m: &Member| match m {
            Member::Relay => "netsim",
            Member::Agent(_) => "agent",
            Member::Observer(_) => "observer",
            Member::Controller(_) => "controller",
            Member::Launcher => "launcher",
            Member::Recorder
            | Member::FaultPublisher(_)
            | Member::Extra(_)
            | Member::BenchSender
            | Member::BenchReceiver => "",
        };
        let spec = |ros: &str| {
            let rel = ros.rsplit('/').next().unwrap();
            topics::TOPICS
                .iter()
                .find(|t| t.name == ros || (!t.name.starts_with('/') && t.name == rel))
                .unwrap_or_else(|| panic!("{ros} is not in the topic table"))
        };
        for m in members(n, &["/operator".into()]) {
            let e = endpoints(&m, n);
            let w = word(&m);
            if w.is_empty() {
                continue;
            }
            for t in &e.publish {
                let p = spec(t).publishers;
                assert!(
                    p.contains(w) || p.contains("every node"),
                    "{m:?} publishes {t}: {p}"
                );
            }
            for t in &e.subscribe {
                let s = spec(t).subscribers;
                assert!(
                    s.contains(w) || s.contains("every node"),
                    "{m:?} reads {t}: {s}"
                );
            }
        }
        // Only the relay publishes deliveries, only the user's enclaves fault commands.
        for m in members(n, &["/operator".into()]) {
            let e = endpoints(&m, n);
            let delivers = e.publish.iter().any(|t| t.ends_with("_in"));
            assert_eq!(delivers, m == Member::Relay, "{m:?}");
            let faults = e.publish.iter().any(|t| t.ends_with("/fault_inject"));
            assert_eq!(faults, matches!(m, Member::FaultPublisher(_)), "{m:?}");
        }
    }

    /// An `--extra-enclave` may use no topic of the suite: only what every
    /// ros2-client node has.
    #[test]
    fn an_extra_enclave_is_granted_no_suite_topic() {
        let g = granted(&Member::Extra("/monitor".into()), 3);
        assert_eq!(
            g.publish,
            [
                "ros_discovery_info",
                "rr/monitor/*",
                "rt/parameter_events",
                "rt/rosout"
            ]
        );
        assert_eq!(
            g.subscribe,
            ["ros_discovery_info", "rq/monitor/*", "rt/clock"]
        );
    }

    #[test]
    fn enclave_names_are_checked() {
        assert!(check_enclave("/operator").is_ok());
        assert!(check_enclave("/ops/console_1").is_ok());
        for bad in ["operator", "/", "/a/", "/a//b", "/a b", "/../x", "/a\"b"] {
            assert!(check_enclave(bad).is_err(), "{bad}");
        }
    }
}
