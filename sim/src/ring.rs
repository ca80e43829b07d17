//! The benchmark system: the paper's agents (n = 2, m = 1, p = 2) on a ring
//! of N followers, the leader pinning follower 1, the predictive trigger
//! law, uniform delays of 1..=3 steps, the leader's actuator fault at
//! k = 100 and a sensor ramp on follower 2 from k = 60.

use ftc_params::{ParamError, ParamFile, ParamMap, ParamValue, Scenario};

/// The ring scenario's parameters, as a parameter map (also written as a
/// file by `ftc bench --write-scenario`, for the numpy baseline).
pub fn ring_params(followers: usize, steps: u64) -> ParamMap {
    let base = include_str!("ring_base.yaml");
    let mut m = ParamFile::parse(base, "ring_base.yaml")
        .expect("ring_base.yaml parses")
        .global();
    let n = followers;
    let mut adj = vec![0.0; n * n];
    for i in 0..n {
        if n > 1 {
            let j = (i + 1) % n;
            if j != i {
                adj[i * n + j] = 1.0;
                adj[j * n + i] = 1.0;
            }
        }
    }
    let mut pin = vec![0.0; n];
    pin[0] = 1.0;
    let mut x0 = vec![1.0, 1.0];
    for i in 0..n {
        // Spread the followers' initial states deterministically.
        let a = i as f64 * 2.399_963; // golden angle
        x0.push(2.0 * a.cos());
        x0.push(2.0 * a.sin());
    }
    m.insert("topology.followers".into(), ParamValue::Integer(n as i64));
    m.insert("topology.adjacency".into(), ParamValue::DoubleArray(adj));
    m.insert("topology.pinning".into(), ParamValue::DoubleArray(pin));
    m.insert("initial.x".into(), ParamValue::DoubleArray(x0));
    m.insert("steps".into(), ParamValue::Integer(steps as i64));
    // The networked loop of a thousand followers is a matrix of 8000 rows
    // per delay pair: not certified here (the benchmark times the steps).
    m.insert("network_certificate".into(), ParamValue::Bool(false));
    m
}

pub fn ring_scenario(followers: usize, steps: u64) -> Result<Scenario, ParamError> {
    Scenario::from_map(&ring_params(followers, steps))
}

/// The same parameters as a `--params-file` text.
pub fn ring_yaml(followers: usize, steps: u64) -> String {
    let m = ring_params(followers, steps);
    let mut s = String::from("/**:\n  ros__parameters:\n");
    for (k, v) in &m {
        s += &format!("    {k}: {v}\n");
    }
    s
}
