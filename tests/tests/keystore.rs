//! `ftc keystore` (issue 13 item 1): the SROS2 layout, every document
//! verified by the openssl tool against the keystore's CA, and each
//! enclave's permissions exactly its node's topics.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;

use ftc_params::agent_namespace;
use ftc_tests::{binary, repo, temp_dir};

fn openssl(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the openssl tool (scripts/test.sh installs it)")
}

fn keystore(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(binary("ftc"))
        .arg("keystore")
        .arg(repo().join("params/paper.yaml"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// The `<topic>`s between `<tag>` and `</tag>` of a permissions document.
fn topics(xml: &str, tag: &str) -> BTreeSet<String> {
    let start = xml.find(&format!("<{tag}>")).expect(tag);
    let end = xml.find(&format!("</{tag}>")).expect(tag);
    xml[start..end]
        .split("<topic>")
        .skip(1)
        .map(|t| t.split("</topic>").next().unwrap().to_string())
        .collect()
}

fn set(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// The signed content of an S/MIME document, verified against `ca`.
fn verified(dir: &Path, p7s: &str, ca: &Path) -> Result<String, String> {
    let o = openssl(
        dir,
        &[
            "smime",
            "-verify",
            "-text",
            "-in",
            p7s,
            "-CAfile",
            ca.to_str().unwrap(),
        ],
    );
    if o.status.success() {
        // S/MIME text is canonical CRLF.
        Ok(String::from_utf8(o.stdout).unwrap().replace("\r\n", "\n"))
    } else {
        Err(String::from_utf8_lossy(&o.stderr).to_string())
    }
}

#[test]
fn the_keystore_verifies_and_grants_each_node_exactly_its_topics() {
    let t = temp_dir("keystore");
    let ks = t.join("ks");
    let o = keystore(&ks, &["--fault-publisher", "/operator"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ca_cert = ks.join("public/ca.cert.pem");
    let perm_ca = ks.join("public/permissions_ca.cert.pem");
    let id_ca = ks.join("public/identity_ca.cert.pem");
    for f in [&ca_cert, &perm_ca, &id_ca] {
        assert!(f.exists(), "{}", f.display());
    }
    for f in ["ca", "identity_ca", "permissions_ca"] {
        assert!(ks.join(format!("private/{f}.key.pem")).exists(), "{f}");
    }
    // The governance, signed by the permissions CA.
    let enclaves = ks.join("enclaves");
    let gov = verified(&enclaves, "governance.p7s", &perm_ca).expect("governance verifies");
    assert_eq!(
        gov,
        std::fs::read_to_string(enclaves.join("governance.xml")).unwrap()
    );
    assert!(gov.contains("<allow_unauthenticated_participants>false<"));
    assert!(gov.contains("<data_protection_kind>ENCRYPT<"));
    // Every node of the paper's graph (4 followers), the launcher, the
    // recorder and the user's fault publisher.
    let mut names = vec!["/netsim", "/ftc_launch", "/recorder", "/operator"]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
    for i in 0..5 {
        let ns = agent_namespace(i);
        names.push(format!("{ns}/agent"));
        names.push(format!("{ns}/observer"));
        if i > 0 {
            names.push(format!("{ns}/controller"));
        }
    }
    assert_eq!(names.len(), 18);
    let mut grants = std::collections::BTreeMap::new();
    for name in &names {
        let dir = enclaves.join(name.trim_start_matches('/'));
        for f in [
            "cert.pem",
            "key.pem",
            "identity_ca.cert.pem",
            "permissions_ca.cert.pem",
            "governance.p7s",
            "permissions.p7s",
            "permissions.xml",
        ] {
            assert!(dir.join(f).exists(), "{name}: {f}");
        }
        // The certificate: signed by the identity CA, for this enclave, with its key.
        let v = openssl(
            &dir,
            &["verify", "-CAfile", id_ca.to_str().unwrap(), "cert.pem"],
        );
        assert!(v.status.success(), "{name}: {v:?}");
        let s = openssl(
            &dir,
            &[
                "x509", "-in", "cert.pem", "-noout", "-subject", "-nameopt", "RFC2253",
            ],
        );
        let subject = String::from_utf8(s.stdout).unwrap();
        assert_eq!(subject.trim(), format!("subject=CN={name}"));
        let from_cert = openssl(&dir, &["x509", "-in", "cert.pem", "-noout", "-pubkey"]).stdout;
        let from_key = openssl(&dir, &["pkey", "-in", "key.pem", "-pubout"]).stdout;
        assert!(!from_key.is_empty() && from_cert == from_key, "{name}: key");
        // The permissions: signed by the permissions CA, for this subject.
        let xml = std::fs::read_to_string(dir.join("permissions.xml")).unwrap();
        let signed = verified(&dir, "permissions.p7s", &perm_ca)
            .unwrap_or_else(|e| panic!("{name}: permissions do not verify: {e}"));
        assert_eq!(signed, xml, "{name}");
        assert!(xml.contains(&format!("<subject_name>CN={name}</subject_name>")));
        assert!(xml.contains("<default>DENY</default>"));
        let pubs = topics(&xml, "publish");
        let subs = topics(&xml, "subscribe");
        // What every ros2-client node has.
        let node = name.trim_start_matches('/');
        for t in [
            "rt/rosout",
            "rt/parameter_events",
            "ros_discovery_info",
            &format!("rr/{node}/*"),
        ] {
            assert!(pubs.contains(t), "{name}: {t}");
        }
        assert!(subs.contains(&format!("rq/{node}/*")), "{name}");
        grants.insert(name.clone(), (pubs, subs));
    }
    // Exactly a node's topics (beside the common ones above).
    let common_pub = |node: &str| {
        set(&[
            "rt/rosout",
            "rt/parameter_events",
            "ros_discovery_info",
            "rt/diagnostics",
            "rt/ftc/ready",
        ])
        .into_iter()
        .chain([format!("rr/{node}/*")])
        .collect::<BTreeSet<_>>()
    };
    let common_sub = |node: &str| set(&["ros_discovery_info", "rt/clock", &format!("rq/{node}/*")]);
    let want = |node: &str, p: &[&str], s: &[&str]| {
        let mut pubs = common_pub(node);
        pubs.extend(set(p));
        let mut subs = common_sub(node);
        subs.extend(set(s));
        (pubs, subs)
    };
    assert_eq!(
        grants["/follower_1/agent"],
        want(
            "follower_1/agent",
            &["rt/follower_1/output", "rt/follower_1/state"],
            &[
                "rt/follower_1/control_in",
                "rt/follower_1/fault_inject",
                "rt/clock",
                "rt/ftc/start_time"
            ]
        )
    );
    assert_eq!(
        grants["/follower_1/controller"],
        want(
            "follower_1/controller",
            &["rt/follower_1/control", "rt/ftc/step_done"],
            &["rt/follower_1/packets_in"]
        )
    );
    assert_eq!(
        grants["/leader/observer"],
        want(
            "leader/observer",
            &[
                "rt/leader/estimate",
                "rt/leader/trigger",
                "rt/leader/packet",
                "rt/ftc/step_done"
            ],
            &["rt/leader/output"]
        )
    );
    // The user's enclave: fault commands, nothing else of the suite's.
    let (op_pub, op_sub) = &grants["/operator"];
    let faults: BTreeSet<String> = (0..5)
        .map(|i| format!("rt{}/fault_inject", agent_namespace(i)))
        .collect();
    let mut op_want = set(&[
        "rt/rosout",
        "rt/parameter_events",
        "ros_discovery_info",
        "rr/operator/*",
    ]);
    op_want.extend(faults.clone());
    assert_eq!(op_pub, &op_want);
    assert_eq!(op_sub, &common_sub("operator"));
    // Who may publish what nobody else may: deliveries only the relay,
    // fault commands only the user's enclave; the recorder publishes no
    // suite data.
    for (name, (pubs, _)) in &grants {
        let delivers = pubs
            .iter()
            .any(|t| t.ends_with("/control_in") || t.ends_with("/packets_in"));
        assert_eq!(delivers, name == "/netsim", "{name}");
        let faulting = pubs.iter().any(|t| t.ends_with("/fault_inject"));
        assert_eq!(faulting, name == "/operator", "{name}");
    }
    assert_eq!(grants["/recorder"].0, common_pub("recorder"));
    let relay_pub = &grants["/netsim"].0;
    for i in 1..=4 {
        assert!(relay_pub.contains(&format!("rt/follower_{i}/control_in")));
        assert!(relay_pub.contains(&format!("rt/follower_{i}/packets_in")));
    }
    // A document altered after signing does not verify.
    let dir = enclaves.join("follower_1/agent");
    let p7s = std::fs::read_to_string(dir.join("permissions.p7s")).unwrap();
    let forged = p7s.replacen("rt/follower_1/output", "rt/follower_1/contro", 1);
    assert_ne!(forged, p7s);
    std::fs::write(t.join("forged.p7s"), forged).unwrap();
    assert!(verified(&t, "forged.p7s", &perm_ca).is_err());
    // Against another keystore's CA neither verifies.
    let other = t.join("other");
    assert!(keystore(&other, &[]).status.success());
    assert!(verified(
        &dir,
        "permissions.p7s",
        &other.join("public/permissions_ca.cert.pem")
    )
    .is_err());
    assert!(!other.join("enclaves/operator").exists());
}

#[test]
fn bad_keystore_arguments_are_refused() {
    let t = temp_dir("keystore-bad");
    let o = keystore(&t.join("ks"), &["--fault-publisher", "operator"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("absolute ROS name"));
    std::fs::create_dir_all(t.join("full")).unwrap();
    std::fs::write(t.join("full/x"), "x").unwrap();
    let o = keystore(&t.join("full"), &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not empty"));
}
