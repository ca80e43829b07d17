//! Several hosts (issue 6): three network namespaces joined by veth pairs
//! and a bridge (in a fourth namespace, so the machine's own network is
//! not touched) stand for three hosts. The leader, the relay, the recorder
//! and `ftc launch` run on the first, followers 1-2 on the second,
//! followers 3-4 on the third; the lockstep result equals the one-host
//! result byte for byte. Needs root (ip netns), as CI has. The links have
//! the Ethernet MTU (1500 bytes, set explicitly), so the datagrams RustDDS
//! sends up to 64 KB (third_party/README.md, patch 1) cross them as IP
//! fragments (each follower host reassembles hundreds); the second test
//! also drops 2% of the IP packets arriving at the followers' hosts
//! (iptables' `statistic` match: one lost fragment loses its whole
//! datagram, and reliable DDS sends it again) and still gets the one-host
//! bytes.

use std::process::{Child, Command, Stdio};

use ftc_tests::{binary, domain, repo, sim, temp_dir};

fn ip(args: &[&str]) {
    let o = Command::new("ip").args(args).output().expect("ip(8) runs");
    assert!(
        o.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn in_ns(ns: &str, args: &[&str]) {
    let mut a = vec!["netns", "exec", ns];
    a.extend_from_slice(args);
    ip(&a);
}

/// The namespaces, removed again on drop.
struct Hosts {
    names: Vec<String>,
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

fn make_hosts(tag: u16) -> Hosts {
    let sw = format!("ftc{tag}sw");
    let hosts: Vec<String> = (1..=3).map(|i| format!("ftc{tag}h{i}")).collect();
    let mut names = vec![sw.clone()];
    names.extend(hosts.iter().cloned());
    let guard = Hosts { names };
    for n in &guard.names {
        let _ = Command::new("ip").args(["netns", "del", n]).status();
        ip(&["netns", "add", n]);
        in_ns(n, &["ip", "link", "set", "lo", "up"]);
    }
    in_ns(&sw, &["ip", "link", "add", "br0", "type", "bridge"]);
    in_ns(&sw, &["ip", "link", "set", "br0", "up"]);
    for (i, h) in hosts.iter().enumerate() {
        let (a, b) = (format!("f{tag}a{i}"), format!("f{tag}b{i}"));
        ip(&["link", "add", &a, "type", "veth", "peer", "name", &b]);
        ip(&["link", "set", &a, "netns", h]);
        ip(&["link", "set", &b, "netns", &sw]);
        in_ns(&sw, &["ip", "link", "set", &b, "master", "br0"]);
        in_ns(&sw, &["ip", "link", "set", &b, "up"]);
        in_ns(h, &["ip", "link", "set", &a, "name", "eth0"]);
        in_ns(
            h,
            &[
                "ip",
                "addr",
                "add",
                &format!("10.77.{}.{}/24", tag % 250, i + 1),
                "dev",
                "eth0",
            ],
        );
        in_ns(h, &["ip", "link", "set", "eth0", "mtu", "1500"]);
        in_ns(h, &["ip", "link", "set", "eth0", "up"]);
        in_ns(h, &["ip", "route", "add", "224.0.0.0/4", "dev", "eth0"]);
    }
    guard
}

fn spawn_in(ns: &str, bin: &str, args: &[String], domain: u16, log: &std::path::Path) -> Child {
    let f = std::fs::File::create(log).unwrap();
    Command::new("ip")
        .args(["netns", "exec", ns])
        .arg(binary(bin))
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap()
}

#[test]
fn three_hosts_give_the_one_host_result() {
    three_hosts(None);
}

/// Every IP packet arriving at the followers' hosts is dropped with
/// probability `p` (a fragment, unless the kernel reassembled first).
fn lossy(hosts: &Hosts, p: f64) {
    for h in &hosts.names[2..] {
        in_ns(
            h,
            &[
                "iptables-legacy",
                "-t",
                "raw",
                "-A",
                "PREROUTING",
                "-i",
                "eth0",
                "-m",
                "statistic",
                "--mode",
                "random",
                "--probability",
                &p.to_string(),
                "-j",
                "DROP",
            ],
        );
    }
}

/// Packets the `lossy` rule of host `h` dropped.
fn dropped(h: &str) -> u64 {
    let o = Command::new("ip")
        .args([
            "netns",
            "exec",
            h,
            "iptables-legacy",
            "-t",
            "raw",
            "-L",
            "PREROUTING",
        ])
        .args(["-v", "-x", "-n"])
        .output()
        .expect("iptables-legacy runs");
    let text = String::from_utf8_lossy(&o.stdout);
    text.lines()
        .filter(|l| l.contains("DROP"))
        .filter_map(|l| l.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}

/// IP datagrams host `h` reassembled from fragments and fragments it made
/// (`/proc/net/snmp`: ReasmOKs, FragCreates).
fn fragments(h: &str) -> (u64, u64) {
    let o = Command::new("ip")
        .args(["netns", "exec", h, "cat", "/proc/net/snmp"])
        .output()
        .expect("cat runs");
    let text = String::from_utf8_lossy(&o.stdout);
    let ip: Vec<&str> = text.lines().filter(|l| l.starts_with("Ip:")).collect();
    let (names, values) = (ip[0].split_whitespace(), ip[1].split_whitespace());
    let m: std::collections::HashMap<&str, u64> = names
        .zip(values)
        .filter_map(|(n, v)| Some((n, v.parse().ok()?)))
        .collect();
    (m["ReasmOKs"], m["FragCreates"])
}

#[test]
fn a_lossy_link_with_the_ethernet_mtu_loses_nothing() {
    three_hosts(Some(0.02));
}

/// The paper's graph on three hosts (with `loss`: a lossy link into the
/// followers' hosts) gives the one-host trajectory byte for byte.
fn three_hosts(loss: Option<f64>) {
    assert!(
        Command::new("id")
            .arg("-u")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
            .unwrap_or(false),
        "this test builds network namespaces and needs root"
    );
    let d = domain();
    let t = temp_dir("multihost");
    let hosts = make_hosts(d.id);
    if let Some(p) = loss {
        lossy(&hosts, p);
    }
    let scenario = repo().join("params/paper.yaml");
    // One host, for reference.
    sim("paper", &t.join("sim"), &[]);
    // The graph, from `ftc launch --dry-run`.
    let plan = Command::new(binary("ftc"))
        .arg("launch")
        .arg(&scenario)
        .arg("--dry-run")
        .output()
        .unwrap();
    let plan: Vec<serde_json::Value> = serde_json::from_slice(&plan.stdout).unwrap();
    let mut remote: Vec<(String, String, Vec<String>)> = Vec::new(); // (host, binary, args)
    let mut external = Vec::new();
    for n in &plan {
        let fqn = n["fqn"].as_str().unwrap();
        let host = match fqn {
            f if f.starts_with("/follower_1/") || f.starts_with("/follower_2/") => &hosts.names[2],
            f if f.starts_with("/follower_3/") || f.starts_with("/follower_4/") => &hosts.names[3],
            _ => continue,
        };
        remote.push((
            host.clone(),
            n["binary"].as_str().unwrap().to_string(),
            ftc_tests::node_args(n),
        ));
        external.push(fqn.to_string());
    }
    assert_eq!(remote.len(), 12);
    std::fs::create_dir_all(t.join("logs")).unwrap();
    let mut children: Vec<Child> = remote
        .iter()
        .enumerate()
        .map(|(i, (h, bin, args))| {
            spawn_in(h, bin, args, d.id, &t.join(format!("logs/{i}-{bin}.log")))
        })
        .collect();
    // The first host: the leader, the relay, the recorder and the launcher.
    let mut launch = Command::new("ip");
    launch
        .args(["netns", "exec", &hosts.names[1]])
        .arg(binary("ftc"))
        .arg("launch")
        .arg(&scenario)
        .args(["--mode", "lockstep", "-q", "--out"])
        .arg(t.join("dds"));
    for e in &external {
        launch.args(["--external", e]);
    }
    let o = launch
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    for c in &mut children {
        let _ = c.kill();
        let _ = c.wait();
    }
    assert!(
        o.status.success(),
        "launch on host 1 failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let a = std::fs::read_to_string(t.join("sim/trajectory.csv")).unwrap();
    let b = std::fs::read_to_string(t.join("dds/trajectory.csv")).unwrap();
    assert!(a == b, "three hosts differ from one host");
    for h in &hosts.names[1..] {
        let (reassembled, made) = fragments(h);
        eprintln!(
            "{h}: {reassembled} datagrams reassembled, {made} fragments made, {} packets dropped",
            dropped(h)
        );
    }
    if loss.is_some() {
        let lost: u64 = hosts.names[2..].iter().map(|h| dropped(h)).sum();
        assert!(lost > 0, "the lossy link dropped nothing");
        // Datagrams above the MTU did cross the lossy link.
        for h in &hosts.names[2..] {
            assert!(fragments(h).0 > 0, "{h} reassembled no datagram");
        }
    }
    drop(hosts);
}
