//! The validated scenario as JSON: every matrix at its real size (row-major
//! nested lists) plus what loading computed (M1, B^+ E, c, L_s). For tools
//! outside Rust, e.g. the numpy baseline of `ftc bench`.

use ftc_params::{DelayDist, FaultKind, LossModel, Scenario};
use nalgebra::DMatrix;
use serde_json::{json, Value};

fn m(x: &DMatrix<f64>) -> Value {
    Value::Array(
        (0..x.nrows())
            .map(|i| json!(x.row(i).iter().copied().collect::<Vec<f64>>()))
            .collect(),
    )
}

pub fn scenario_json(sc: &Scenario) -> Value {
    let t = &sc.trigger[1];
    let net = &sc.network;
    let chan = |c: &ftc_params::ChannelParams| {
        json!({
            "delay": match &c.delay { DelayDist::Uniform => json!("uniform"), DelayDist::Fixed(v) => json!({"fixed": v}), DelayDist::Pmf(w) => json!({"pmf": w}) },
            "loss": match &c.loss { LossModel::Bernoulli(p) => json!({"bernoulli": p}), LossModel::GilbertElliott(g) => json!({"gilbert_elliott": [g.p_good_bad, g.p_bad_good, g.loss_good, g.loss_bad]}) },
            "reorder": c.reorder,
            "duplicate": c.duplicate,
        })
    };
    json!({
        "name": sc.name,
        "steps": sc.steps,
        "dims": {"n": sc.dims.n, "m": sc.dims.m, "p": sc.dims.p, "qa": sc.dims.qa, "qs": sc.dims.qs, "followers": sc.dims.followers},
        "A": m(&sc.a), "B": m(&sc.b), "C": m(&sc.c_mat), "E": m(&sc.e), "F": m(&sc.f),
        "K": m(&sc.k_gain), "L": m(&sc.l_obs), "H": m(&sc.h_gain), "M1": m(&sc.m1), "M2": m(&sc.m2),
        "BpE": m(&sc.b_pinv_e),
        "adjacency": m(&sc.adjacency),
        "pinning": sc.pinning,
        "coupling": sc.coupling,
        // Top-level trigger keys are follower 1's (the common case: one law for all).
        "trigger": {
            "law": t.law.name(), "lambda": t.lambda, "mu": t.mu, "h": t.h, "sigma0": t.sigma0, "eps": t.eps,
            "max_silence": t.max_silence,
            "per_agent_law": sc.trigger.iter().map(|x| x.law.name()).collect::<Vec<_>>(),
            "per_agent": sc.trigger.iter().map(|t| json!({
                "law": t.law.name(), "lambda": t.lambda, "mu": t.mu, "h": t.h, "sigma0": t.sigma0,
                "eps": t.eps, "max_silence": t.max_silence, "stall_steps": t.stall_steps,
            })).collect::<Vec<_>>(),
        },
        "network": {"tau_bar": net.tau_bar, "seed": net.seed, "sensor": chan(&net.sensor), "actuator": chan(&net.actuator)},
        "control": {
            "feedforward": sc.control.feedforward, "prediction": sc.control.prediction,
            "delay_compensation": sc.control.delay_compensation, "ftc": sc.control.ftc,
            "packet_inputs": sc.control.packet_inputs.name(),
        },
        "x0": sc.x0.iter().map(|v| v.iter().copied().collect::<Vec<f64>>()).collect::<Vec<_>>(),
        "x_hat0": sc.x_hat0.iter().map(|v| v.iter().copied().collect::<Vec<f64>>()).collect::<Vec<_>>(),
        "f_a_hat0": sc.f_a_hat0.iter().map(|v| v.iter().copied().collect::<Vec<f64>>()).collect::<Vec<_>>(),
        "faults": sc.faults.iter().map(|f| json!({
            "name": f.name, "agent": f.agent,
            "kind": match f.kind { FaultKind::Actuator => "actuator", FaultKind::Sensor => "sensor" },
            "component": f.component, "shape": f.shape.name(), "onset": f.onset, "end": f.end,
            "amplitude": f.amplitude, "frequency": f.frequency, "phase": f.phase, "offset": f.offset,
            "period": f.period, "duty": f.duty, "tau": f.tau, "seed": f.seed,
        })).collect::<Vec<_>>(),
    })
}
