//! What the model must do on the shipped scenarios (issue 2, "Tests").

use ftc_tests::{run, scenario};

#[test]
fn paper_every_fault_estimate_converges() {
    let (s, _) = run(&scenario("paper", &[]));
    assert_eq!(s.faults.len(), 3);
    for f in &s.faults {
        let settled = f.max_error_settled.expect("window not empty");
        let last = f.final_error.expect("window not empty");
        assert!(
            settled < 1e-3,
            "{}: max error {settled} after {} steps",
            f.name,
            s.fault_settle_steps
        );
        assert!(last < 1e-6, "{}: final error {last}", f.name);
    }
}

#[test]
fn paper_law_stalls_and_the_run_says_so() {
    let (s, _) = run(&scenario("paper", &[]));
    assert!(
        s.overall.stalls >= 1,
        "the paper's law is expected to stall: {:?}",
        s.overall
    );
}

#[test]
fn periodic_with_feedforward_tracks_exactly() {
    let (s, _) = run(&scenario(
        "paper",
        &["trigger.law:=periodic", "control.feedforward:=true"],
    ));
    let e = s.overall.max_tracking_error_settled.unwrap();
    assert!(e < 1e-3, "max tracking error after settling {e}");
    assert_eq!(s.overall.transmission_rate, 1.0);
}

#[test]
fn without_feedforward_even_periodic_keeps_a_steady_error() {
    // docs/model.md (leader feed-forward): ~3.8, the followers cannot know the faulty leader's input.
    let (s, _) = run(&scenario("paper", &["trigger.law:=periodic"]));
    let e = s.overall.max_tracking_error_settled.unwrap();
    assert!((3.0..4.5).contains(&e), "{e}");
}

#[test]
fn paper_tuned_saves_transmissions_and_tracks() {
    let (s, _) = run(&scenario("paper_tuned", &[]));
    let rate = s.overall.transmission_rate;
    let e = s.overall.max_tracking_error_settled.unwrap();
    assert_eq!(s.settle_step, 250);
    assert!(rate < 0.15, "follower transmission rate {rate}");
    assert!(e < 0.05, "max tracking error over k >= 250: {e}");
    assert_eq!(s.overall.stalls, 0);
}

#[test]
fn paper_as_printed_diverges() {
    // Periodic transmission shows the divergence of c = 1 plainly (under the
    // paper's own trigger law the agents stall and freeze it at a large error).
    let sc = scenario("paper_as_printed", &["trigger.law:=periodic"]);
    assert!(sc.radii.consensus > 1.04);
    let (s, csv) = run(&sc);
    // The tracking error keeps growing: compare the last 50 steps with 100..150.
    let mut early = 0.0f64;
    let mut late = 0.0f64;
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    for k in 0..s.steps as usize {
        let leader = &rows[k * 5];
        for i in 1..5 {
            let r = &rows[k * 5 + i];
            let d = ((r[2] - leader[2]).powi(2) + (r[3] - leader[3]).powi(2)).sqrt();
            if (100..150).contains(&k) {
                early = early.max(d);
            }
            if k >= 250 {
                late = late.max(d);
            }
        }
    }
    assert!(
        late > 10.0 * early && late > 100.0,
        "early {early}, late {late}"
    );
    let (stalled, _) = run(&scenario("paper_as_printed", &[]));
    assert!(stalled.overall.max_tracking_error_settled.unwrap() > 10.0);
}

#[test]
fn general_system_runs_and_estimates_its_constant_faults() {
    let sc = scenario("general", &[]);
    assert_eq!(
        (sc.dims.n, sc.dims.m, sc.dims.p, sc.dims.followers),
        (3, 2, 3, 6)
    );
    let (s, csv) = run(&sc);
    assert_eq!(csv.lines().count(), 1 + 400 * 7);
    for f in s
        .faults
        .iter()
        .filter(|f| f.shape == "step" || f.shape == "ramp")
    {
        assert!(f.max_error_settled.unwrap() < 1e-3, "{}: {:?}", f.name, f);
    }
    assert!(s.overall.dropped_packets > 0, "5% loss must drop packets");
    assert!(s.overall.max_tracking_error_settled.unwrap().is_finite());
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let sc = scenario("paper_tuned", &[]);
    let (s1, c1) = run(&sc);
    let (s2, c2) = run(&sc);
    assert_eq!(c1, c2);
    assert_eq!(
        serde_json::to_string(&s1).unwrap(),
        serde_json::to_string(&s2).unwrap()
    );
    let (_, c3) = run(&scenario("paper_tuned", &["network.seed:=2"]));
    assert_ne!(c1, c3);
}

#[test]
fn trajectory_header_is_exact() {
    let (_, csv) = run(&scenario("general", &[]));
    assert_eq!(
        csv.lines().next().unwrap(),
        "step,agent,x_0,x_1,x_2,y_0,y_1,y_2,u_0,u_1,x_hat_0,x_hat_1,x_hat_2,f_a_0,f_a_1,f_a_hat_0,f_a_hat_1,f_s_0,f_s_hat_0,triggered,sigma,err_norm"
    );
}

#[test]
fn ablations_change_what_they_should() {
    let base = run(&scenario("paper_tuned", &[])).0;
    let no_ftc = run(&scenario("paper_tuned", &["control.ftc:=false"])).0;
    let no_comp = run(&scenario(
        "paper_tuned",
        &["control.delay_compensation:=false"],
    ))
    .0;
    let no_pred = run(&scenario("paper_tuned", &["control.prediction:=false"])).0;
    let b = base.overall.rms_tracking_error.unwrap();
    for (name, s) in [
        ("no-ftc", &no_ftc),
        ("no-delay-comp", &no_comp),
        ("no-prediction", &no_pred),
    ] {
        let e = s.overall.rms_tracking_error.unwrap();
        assert!(e != b, "{name} changed nothing");
    }
    assert!(
        !no_ftc.options.ftc && !no_comp.options.delay_compensation && !no_pred.options.prediction
    );
}
