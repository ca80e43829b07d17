//! Issue 9: the networked loop's certificate against what the loop does.
//!
//! For the shipped scenarios and for randomly generated systems (random
//! A, B, C, E, F of small dimensions, gains from LQR and its dual, random
//! connected topologies and pinnings, tau_bar 1..=4, c drawn over stable
//! and unstable loops alike), a periodic `ftc sim` run with a fixed delay
//! on each channel and no faults decays or grows at the certified rate:
//! the least-squares slope of log max_i ||x_i(k) - x_0(k)|| over the steps
//! where it lies in [1e-10, 1e6] equals log `spectral_radii.network`
//! within 0.02. With random delays it equals log `network_random` within
//! 0.05.

use ftc_params::design::{default_observer_gain, lqr};
use ftc_params::rng::Rng;
use ftc_params::scenario::{abar, cbar};
use ftc_params::{linalg, PacketInputs, ParamMap, ParamValue, Scenario};
use ftc_tests::fault_free;
use ftc_tests::rate::{run_track, slope, window};
use nalgebra::DMatrix;

fn put(map: &mut ParamMap, k: &str, v: ParamValue) {
    map.insert(k.to_string(), v);
}

fn flat(m: &DMatrix<f64>) -> ParamValue {
    ParamValue::DoubleArray(m.transpose().iter().copied().collect())
}

fn gauss(rng: &mut Rng) -> f64 {
    let (u1, u2) = (rng.uniform().max(1e-300), rng.uniform());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn random_mat(rng: &mut Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * gauss(rng))
}

/// A random scenario (no faults, periodic transmission, fixed delays
/// (ts, ta) or uniform ones), or None when the draw is not a valid system
/// (F rank-deficient, (Abar, Cbar) unobservable, no LQR gain).
fn random_scenario(seed: u64, random_delays: bool) -> Option<Scenario> {
    random_scenario_with(seed, random_delays, PacketInputs::Held)
}

/// `random_scenario` with packets carrying `inputs` (the same draw).
fn random_scenario_with(seed: u64, random_delays: bool, inputs: PacketInputs) -> Option<Scenario> {
    let mut rng = Rng::new(0xC0FFEE ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let pick =
        |rng: &mut Rng, lo: usize, hi: usize| lo + (rng.uniform() * (hi - lo + 1) as f64) as usize;
    let n = pick(&mut rng, 1, 3);
    let m = pick(&mut rng, 1, n.min(2));
    let p = pick(&mut rng, 1, 3);
    let qa = pick(&mut rng, 1, m);
    let qs = pick(&mut rng, 1, p.min(2));
    let a = random_mat(&mut rng, n, n, 0.6);
    let b = random_mat(&mut rng, n, m, 1.0);
    let c = random_mat(&mut rng, p, n, 1.0);
    let g = random_mat(&mut rng, m, qa, 1.0);
    let e = &b * g;
    let f = random_mat(&mut rng, p, qs, 1.0);
    if linalg::rank(&f) < qs || linalg::rank(&b) < m {
        return None;
    }
    let q = 10f64.powf(rng.uniform() * 3.0 - 1.5);
    let k = lqr(
        &a,
        &b,
        &(DMatrix::identity(n, n) * q),
        &DMatrix::identity(m, m),
    )?;
    let m1 = -((f.transpose() * &f).try_inverse()? * f.transpose());
    let (ab, cb) = (abar(&a, &c, &e, &m1), cbar(&c, &f, qa));
    let lbar = default_observer_gain(&ab, &cb)?;
    // A connected follower graph: a random tree, then extra edges.
    let nf = pick(&mut rng, 2, 6);
    let mut adj = DMatrix::zeros(nf, nf);
    for i in 1..nf {
        let j = pick(&mut rng, 0, i - 1);
        let w = 0.5 + rng.uniform();
        adj[(i, j)] = w;
        adj[(j, i)] = w;
    }
    for i in 0..nf {
        for j in (i + 1)..nf {
            if adj[(i, j)] == 0.0 && rng.uniform() < 0.25 {
                let w = 0.5 + rng.uniform();
                adj[(i, j)] = w;
                adj[(j, i)] = w;
            }
        }
    }
    let mut pin: Vec<f64> = (0..nf)
        .map(|_| {
            if rng.uniform() < 0.35 {
                0.5 + rng.uniform()
            } else {
                0.0
            }
        })
        .collect();
    if pin.iter().all(|&g| g == 0.0) {
        pin[pick(&mut rng, 0, nf - 1)] = 1.0;
    }
    let tau_bar = pick(&mut rng, 1, 4) as i64;
    let ts = pick(&mut rng, 1, tau_bar as usize) as i64;
    let ta = pick(&mut rng, 1, tau_bar as usize) as i64;
    let coupling = 0.05 + 1.15 * rng.uniform();
    let x0: Vec<f64> = (0..(nf + 1) * n).map(|_| 2.0 * gauss(&mut rng)).collect();

    let mut map = ParamMap::new();
    put(
        &mut map,
        "name",
        ParamValue::String(format!("random_{seed}")),
    );
    put(&mut map, "steps", ParamValue::Integer(1500));
    put(&mut map, "allow_unstable", ParamValue::Bool(true));
    for (k, v) in [("n", n), ("m", m), ("p", p), ("qa", qa), ("qs", qs)] {
        put(
            &mut map,
            &format!("system.{k}"),
            ParamValue::Integer(v as i64),
        );
    }
    put(&mut map, "system.A", flat(&a));
    put(&mut map, "system.B", flat(&b));
    put(&mut map, "system.C", flat(&c));
    put(&mut map, "system.E", flat(&e));
    put(&mut map, "system.F", flat(&f));
    put(
        &mut map,
        "topology.followers",
        ParamValue::Integer(nf as i64),
    );
    put(&mut map, "topology.adjacency", flat(&adj));
    put(&mut map, "topology.pinning", ParamValue::DoubleArray(pin));
    put(&mut map, "gains.K", flat(&k));
    put(&mut map, "gains.Lbar", flat(&lbar));
    put(&mut map, "gains.coupling", ParamValue::Double(coupling));
    put(
        &mut map,
        "trigger.law",
        ParamValue::String("periodic".into()),
    );
    put(&mut map, "network.tau_bar", ParamValue::Integer(tau_bar));
    put(&mut map, "network.seed", ParamValue::Integer(seed as i64));
    let delays = if random_delays {
        vec![("network.delay", ParamValue::String("uniform".into()))]
    } else {
        vec![
            ("network.sensor.delay", ParamValue::String("fixed".into())),
            ("network.sensor.delay_fixed", ParamValue::Integer(ts)),
            ("network.actuator.delay", ParamValue::String("fixed".into())),
            ("network.actuator.delay_fixed", ParamValue::Integer(ta)),
        ]
    };
    for (k, v) in delays {
        put(&mut map, k, v);
    }
    put(
        &mut map,
        "control.feedforward",
        ParamValue::Bool(rng.uniform() < 0.5),
    );
    put(&mut map, "initial.x", ParamValue::DoubleArray(x0));
    put(
        &mut map,
        "control.packet_inputs",
        ParamValue::String(inputs.name().into()),
    );
    Scenario::from_map(&map).ok()
}

/// Windows shorter than this are too short to measure a rate.
const MIN_POINTS: usize = 24;
/// Windows at least this long are measured whole (the criterion);
/// in shorter ones the start-up (no control before every source has sent,
/// observer transients) is a large part of the window, so only the later
/// half is compared.
const WHOLE_WINDOW: usize = 80;

/// The shortest window for the rate of a loop with random delays.
const RANDOM_MIN_POINTS: usize = 60;

/// How a run was measured.
#[derive(Debug, PartialEq)]
enum Measured {
    Whole,
    LaterHalf,
}

/// The measured rate against the certified one, for a scenario: the
/// slope over the whole window (and, always, over its later half, where
/// the asymptotic rate shows) within `tol` of log `certified`.
fn compare(sc: &Scenario, certified: f64, tol: f64) -> Result<Measured, String> {
    compare_min(sc, certified, tol, MIN_POINTS)
}

/// `compare` with another shortest window.
fn compare_min(sc: &Scenario, certified: f64, tol: f64, min: usize) -> Result<Measured, String> {
    let e = run_track(sc);
    let pts = window(&e);
    if pts.len() < min {
        return Err("too few steps in [1e-10, 1e6]".into());
    }
    let want = certified.ln();
    let later = slope(&pts[pts.len() / 2..]);
    let whole = slope(&pts);
    let what = format!(
        "log rate over the window {whole:.4}, over its later half {later:.4}, log certified {want:.4} ({} steps; radius {certified:.4}, c = {}, pair {}, observer {:.4})",
        pts.len(),
        sc.coupling,
        sc.radii.network_pair,
        sc.radii.observer
    );
    if (later - want).abs() > tol {
        return Err(what);
    }
    if pts.len() >= WHOLE_WINDOW {
        if (whole - want).abs() > tol {
            return Err(what);
        }
        return Ok(Measured::Whole);
    }
    Ok(Measured::LaterHalf)
}

#[test]
fn shipped_scenarios_decay_at_the_certified_rate_with_fixed_delays() {
    let mut whole = 0;
    for file in ["paper.yaml", "general.yaml"] {
        for (ts, ta) in [(1, 1), (3, 1), (2, 3)] {
            for c in ["auto", "0.3", "0.45"] {
                let over = ftc_tests::periodic_fixed(ts, ta, c);
                let over: Vec<&str> = over.iter().map(|s| s.as_str()).collect();
                let sc = fault_free(file, &over).unwrap();
                if let Err(e) = compare(&sc, sc.radii.network, 0.02) {
                    panic!("{file} ({ts}, {ta}) c = {c}: {e}");
                }
                whole += 1;
            }
        }
    }
    assert_eq!(whole, 18);
}

/// What `check_random` found.
struct RandomCheck {
    /// Scenarios measured (at most `want`).
    checked: usize,
    /// Of those, the ones that were unstable (network radius >= 1),
    /// counted over every valid scenario drawn.
    unstable: usize,
    /// Measured over the whole window.
    whole: usize,
    failures: Vec<String>,
}

/// Draws `random_scenario_with(seed, random_delays, inputs)` over `seeds` and measures
/// each valid one with `measure` until `want` are measured ("too few"
/// points: skipped).
fn check_random(
    seeds: std::ops::Range<u64>,
    random_delays: bool,
    inputs: PacketInputs,
    want: usize,
    measure: impl Fn(&Scenario) -> Result<Measured, String>,
) -> RandomCheck {
    let mut r = RandomCheck {
        checked: 0,
        unstable: 0,
        whole: 0,
        failures: Vec::new(),
    };
    for seed in seeds {
        let Some(sc) = random_scenario_with(seed, random_delays, inputs) else {
            continue;
        };
        if sc.radii.network >= 1.0 {
            r.unstable += 1;
        }
        match measure(&sc) {
            Ok(m) => r.whole += usize::from(m == Measured::Whole),
            Err(e) if e.starts_with("too few") => continue,
            Err(e) => r.failures.push(format!("seed {seed}: {e}")),
        }
        r.checked += 1;
        if r.checked == want {
            break;
        }
    }
    assert!(
        r.checked >= want,
        "only {} random systems were valid",
        r.checked
    );
    r
}

/// No measured scenario failed.
fn assert_no_failures(r: &RandomCheck) {
    assert!(
        r.failures.is_empty(),
        "{} of {}:\n{}",
        r.failures.len(),
        r.checked,
        r.failures.join("\n")
    );
}

#[test]
fn random_systems_decay_or_grow_at_the_certified_rate_with_fixed_delays() {
    let r = check_random(0..400, false, PacketInputs::Held, 60, |sc| {
        compare(sc, sc.radii.network, 0.02)
    });
    let (checked, unstable, whole) = (r.checked, r.unstable, r.whole);
    assert!(
        unstable >= 5,
        "only {unstable} unstable loops among {checked}"
    );
    assert!(
        whole >= 20,
        "only {whole} of {checked} measured over the whole window"
    );
    assert_no_failures(&r);
}

#[test]
fn random_systems_grow_at_the_random_rate_with_random_delays() {
    let r = check_random(1000..1400, true, PacketInputs::Held, 40, |sc| {
        let rate = ftc_sim::certify::network_random(sc);
        // A switched system's growth is an average over its switching: a
        // window of a few dozen steps shows the few delays drawn in it.
        compare_min(sc, rate, 0.05, RANDOM_MIN_POINTS)
    });
    let (checked, whole) = (r.checked, r.whole);
    assert!(
        whole >= 10,
        "only {whole} of {checked} measured over the whole window"
    );
    assert_no_failures(&r);
}

/// `control.packet_inputs: sequence` (issue 9 item 6): the same random
/// systems with packets carrying the sender's sequence decay or grow at
/// that loop's certificate (`NetLoop::sequence_matrix`), with fixed
/// delays; the certificate differs from the held one on many of them.
#[test]
fn random_systems_with_sequence_packets_decay_at_their_certified_rate() {
    let r = check_random(0..400, false, PacketInputs::Sequence, 40, |sc| {
        compare(sc, sc.radii.network, 0.02)
    });
    assert!(r.unstable >= 3, "only {} unstable loops", r.unstable);
    assert!(
        r.whole >= 12,
        "only {} of {} over the whole window",
        r.whole,
        r.checked
    );
    assert_no_failures(&r);
    let differ = (0..400u64)
        .filter_map(|seed| {
            let held = random_scenario(seed, false)?;
            let seq = random_scenario_with(seed, false, PacketInputs::Sequence)?;
            Some((held.radii.network_loop - seq.radii.network_loop).abs() > 1e-3)
        })
        .take(40)
        .filter(|&d| d)
        .count();
    assert!(differ >= 10, "only {differ} of 40 certificates differ");
}

/// The same with random delays: the run grows at `network_random` of the
/// sequence loop.
#[test]
fn random_systems_with_sequence_packets_grow_at_the_random_rate() {
    let r = check_random(1000..1400, true, PacketInputs::Sequence, 20, |sc| {
        let rate = ftc_sim::certify::network_random(sc);
        compare_min(sc, rate, 0.05, RANDOM_MIN_POINTS)
    });
    assert!(
        r.whole >= 5,
        "only {} of {} over the whole window",
        r.whole,
        r.checked
    );
    assert_no_failures(&r);
}

/// Not a check: a helper that prints one random system's certificate and
/// its tracking error step by step, to look into a seed by hand
/// (`SEED=N [RANDOM=1] cargo test --release -p ftc_tests --test
/// network_stability -- --ignored debug_seed --nocapture`). It asserts
/// nothing, so it never runs with the suite.
#[test]
#[ignore = "a debugging helper, not a check: SEED=N ... -- --ignored debug_seed --nocapture"]
fn debug_seed() {
    let seed: u64 = std::env::var("SEED").unwrap().parse().unwrap();
    let rd = std::env::var("RANDOM").is_ok();
    let sc = random_scenario(seed, rd).unwrap();
    let e = run_track(&sc);
    println!(
        "radius {} loop {} obs {} pair {} c {}",
        sc.radii.network,
        sc.radii.network_loop,
        sc.radii.observer,
        sc.radii.network_pair,
        sc.coupling
    );
    for (k, v) in e.iter().enumerate().take(200) {
        let prev = if k > 0 { (v / e[k - 1]).ln() } else { 0.0 };
        println!("{k} {v:.3e} {prev:.4}");
    }
}

/// The same divergence rule over DDS: a lockstep graph of a loop that
/// diverges ends at the same step as `ftc sim`, with exit code 3 and the
/// same rows.
#[test]
fn lockstep_graph_ends_at_the_step_the_sim_diverges() {
    use ftc_tests::{json, launch, read, temp_dir};
    let t = temp_dir("diverge");
    // Every sensor delay 3 steps, every actuator delay 1: the worst pair.
    let over = [
        "network.sensor.delay:=fixed",
        "network.sensor.delay_fixed:=3",
        "network.actuator.delay:=fixed",
        "network.actuator.delay_fixed:=1",
    ];
    let mut args = vec!["--trigger", "periodic"];
    for o in over {
        args.extend(["-p", o]);
    }
    let sim = ftc_tests::sim_output("paper_as_printed", &t.join("sim"), &args);
    assert_eq!(
        sim.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let mut extra = vec!["--mode", "lockstep"];
    extra.extend(args);
    let o = launch("paper_as_printed", &t.join("dds"), &extra);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("the loop diverged"), "{err}");
    assert_eq!(
        read(&t.join("sim/trajectory.csv")),
        read(&t.join("dds/trajectory.csv"))
    );
    let step = |d: &str| -> serde_json::Value {
        let s: serde_json::Value = json(&t.join(d).join("summary.json"));
        s["diverged_at_step"].clone()
    };
    assert!(step("sim").is_u64());
    assert_eq!(step("sim"), step("dds"));
}

/// Without the certificate (`network_certificate: false`, as `ftc
/// scenario` writes for large graphs) the summary says the networked loop
/// is not certified; it printed "networked loop NaN ... under the random
/// network NaN".
#[test]
fn an_uncertified_loop_is_said_so_in_the_summary() {
    let t = ftc_tests::temp_dir("uncertified-summary");
    let o = std::process::Command::new(ftc_tests::binary("ftc"))
        .args(["sim", "params/paper_tuned.yaml", "--steps", "20"])
        .args(["-p", "network_certificate:=false", "--out"])
        .arg(t.join("sim"))
        .current_dir(env!("CARGO_MANIFEST_DIR").trim_end_matches("/tests"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("networked loop not certified (network_certificate: false)"),
        "{out}"
    );
    assert!(!out.contains("NaN"), "{out}");
}
