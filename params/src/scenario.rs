//! The scenario: a ROS 2 parameter file turned into typed, checked structs.
//!
//! Every check the model needs is made here, once; the cores trust what
//! they are given (ARCHITECTURE.md, "Every input is checked"). See `docs/params.md` for the list of
//! parameters.

use std::path::Path;

use nalgebra::{DMatrix, DVector};

use crate::error::{did_you_mean, ParamError};
use crate::linalg;
use crate::netloop::{self, DelayPair, NetLoop};
use crate::reader::Reader;
use crate::rosparams::{ParamFile, ParamMap, ParamValue};

/// Parameters that nodes read at run time, beside the scenario. They are
/// accepted in scenario files and ignored by the scenario itself.
pub const RUNTIME_PARAMS: &[&str] = &[
    "use_sim_time",
    "mode",
    "period_ms",
    "agent",
    "role",
    "start_delay_ms",
    "diagnostics_period_ms",
    "expected_nodes",
    "collector",
    "record_topics",
    "record_regex",
    "output_dir",
    "start_time_ns",
    "passthrough",
    "segment_ms",
    "live_address",
    "live_queue",
    "live_wait_clients",
    "live_source",
    "run_token",
    CERTIFIED_COUPLING,
];

/// `-p certified_coupling:=c`, given by `ftc launch` to the nodes it
/// starts: the c it chose and certified for this scenario. The node takes
/// it as its coupling and does not certify the loop again (its radii for
/// the network are left unknown: nodes never read them); its parameters
/// stay the file's (`gains.coupling: auto` stays `auto`).
pub const CERTIFIED_COUPLING: &str = "certified_coupling";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// State dimension.
    pub n: usize,
    /// Input dimension.
    pub m: usize,
    /// Output dimension.
    pub p: usize,
    /// Actuator-fault dimension.
    pub qa: usize,
    /// Sensor-fault dimension.
    pub qs: usize,
    /// Number of followers N (agents are 0 = leader, 1..=N).
    pub followers: usize,
}

impl Dims {
    pub fn agents(&self) -> usize {
        self.followers + 1
    }
    /// The one padded dimension the step loop works in (see `model`).
    pub fn max_dim(&self) -> usize {
        self.n.max(self.m).max(self.p).max(self.qa).max(self.qs)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TriggerLaw {
    /// Eqs. (10)-(12) exactly: the held-value error.
    Paper,
    /// The receivers' model prediction stands in for the held value.
    Predictive,
    /// Fire every step (the baseline).
    Periodic,
}

impl TriggerLaw {
    pub const NAMES: [&'static str; 3] = ["paper", "predictive", "periodic"];
    pub fn parse(s: &str) -> Option<TriggerLaw> {
        match s {
            "paper" => Some(TriggerLaw::Paper),
            "predictive" => Some(TriggerLaw::Predictive),
            "periodic" => Some(TriggerLaw::Periodic),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            TriggerLaw::Paper => "paper",
            TriggerLaw::Predictive => "predictive",
            TriggerLaw::Periodic => "periodic",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TriggerParams {
    pub law: TriggerLaw,
    /// Forgetting factor of eq. (12).
    pub lambda: f64,
    /// Error gain of eq. (12).
    pub mu: f64,
    /// Euler step of eq. (12).
    pub h: f64,
    /// sigma(0).
    pub sigma0: f64,
    /// Absolute floor of the threshold (0 = the paper's law).
    pub eps: f64,
    /// Steps without a transmission, with e != 0, after which a stall is
    /// reported (0 = never).
    pub stall_steps: u64,
    /// Fire anyway after this many silent steps (a heartbeat; 0 = off, the
    /// paper's law). Not in the paper: the suite's guard against stalls.
    pub max_silence: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum DelayDist {
    /// tau uniform in 1..=tau_bar.
    Uniform,
    /// tau = the given value, always.
    Fixed(u32),
    /// P(tau = i + 1) = weights[i] / sum(weights), i in 0..tau_bar.
    Pmf(Vec<f64>),
}

/// Gilbert-Elliott burst loss: a two-state Markov chain per link.
#[derive(Debug, Clone, PartialEq)]
pub struct Burst {
    /// P(good -> bad) per packet.
    pub p_good_bad: f64,
    /// P(bad -> good) per packet.
    pub p_bad_good: f64,
    /// Loss probability in the good state.
    pub loss_good: f64,
    /// Loss probability in the bad state.
    pub loss_bad: f64,
}

impl Burst {
    /// Stationary loss rate.
    pub fn mean_loss(&self) -> f64 {
        let s = self.p_good_bad + self.p_bad_good;
        if s == 0.0 {
            return self.loss_good;
        }
        let pi_bad = self.p_good_bad / s;
        pi_bad * self.loss_bad + (1.0 - pi_bad) * self.loss_good
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum LossModel {
    Bernoulli(f64),
    GilbertElliott(Burst),
}

#[derive(Debug, Clone, PartialEq)]
pub struct ChannelParams {
    pub delay: DelayDist,
    pub loss: LossModel,
    /// P(a packet is held back to tau_bar, so later ones can overtake it).
    pub reorder: f64,
    /// P(a packet is delivered twice, the copy with its own delay).
    pub duplicate: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NetworkParams {
    /// Largest delay, in steps (Assumption 3); delays are in 1..=tau_bar.
    pub tau_bar: u32,
    pub seed: u64,
    /// Observer -> controller packets.
    pub sensor: ChannelParams,
    /// Controller -> agent control sequences.
    pub actuator: ChannelParams,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    Actuator,
    Sensor,
}

impl FaultKind {
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Actuator => "actuator",
            FaultKind::Sensor => "sensor",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultShape {
    /// a
    Step,
    /// a (k - onset)
    Ramp,
    /// a sin(w (k - onset) + phase)
    Sine,
    /// a while (k - onset) mod period < duty * period, else 0
    Square,
    /// a (1 - exp(-(k - onset) / tau)): an incipient fault
    Exponential,
    /// a * N(0, 1), seeded per (seed, agent, component, k)
    Noise,
}

impl FaultShape {
    pub const NAMES: [&'static str; 6] = ["step", "ramp", "sine", "square", "exponential", "noise"];
    pub fn parse(s: &str) -> Option<FaultShape> {
        Some(match s {
            "step" => FaultShape::Step,
            "ramp" => FaultShape::Ramp,
            "sine" => FaultShape::Sine,
            "square" => FaultShape::Square,
            "exponential" => FaultShape::Exponential,
            "noise" => FaultShape::Noise,
            _ => return None,
        })
    }
    pub fn name(&self) -> &'static str {
        FaultShape::NAMES[*self as usize]
    }
}

/// One additive fault signal on one component of an agent's f_a or f_s.
/// Its value at step k is `offset + shape(k)` for onset <= k < end, else 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    pub name: String,
    pub agent: usize,
    pub kind: FaultKind,
    pub component: usize,
    pub shape: FaultShape,
    pub onset: u64,
    /// First step without the fault; None = to the end of the run.
    pub end: Option<u64>,
    pub amplitude: f64,
    /// rad / step (sine).
    pub frequency: f64,
    pub phase: f64,
    pub offset: f64,
    /// steps (square).
    pub period: u64,
    pub duty: f64,
    /// steps (exponential).
    pub tau: f64,
    pub seed: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlOptions {
    /// Followers add + B^+ E f_a_hat_0 (the leader's fault estimate).
    pub feedforward: bool,
    /// The controller predicts sources forward (eqs. 35-36); off = eq. (13) on held values.
    pub prediction: bool,
    /// The agent applies U[min(k - k*, tau_bar)] (eq. 18); off = U[0].
    pub delay_compensation: bool,
    /// The controller subtracts B^+ E f_a_hat_i; off = no fault tolerance.
    pub ftc: bool,
    /// What a trigger packet tells receivers about its sender's inputs.
    pub packet_inputs: PacketInputs,
}

/// What a trigger packet tells its receivers about the sender's inputs
/// (`control.packet_inputs`; docs/model.md, "Predictor variants").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PacketInputs {
    /// The control applied at the stamp, held by the receivers' predictor
    /// (eqs. 35-36 as the paper writes them).
    #[default]
    Held,
    /// Also the control sequence the sender holds at the stamp (stamp k*):
    /// receivers predict it with u(t) = U[min(t - k*, tau_bar)], the
    /// inputs it will apply unless a newer sequence reaches it.
    Sequence,
}

impl PacketInputs {
    pub const NAMES: [&'static str; 2] = ["held", "sequence"];

    pub fn name(self) -> &'static str {
        match self {
            PacketInputs::Held => "held",
            PacketInputs::Sequence => "sequence",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CouplingMode {
    Auto,
    Fixed(f64),
}

/// Spectral radii computed at load time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Radii {
    /// rho(Abar - Lbar Cbar), eq. (31).
    pub observer: f64,
    /// rho(A - B K).
    pub controller: f64,
    /// rho(I (x) A - c L_s (x) B K) at the c used.
    pub consensus: f64,
    /// The same at c = 1 (the paper as printed).
    pub consensus_c1: f64,
    /// The networked loop's radius (docs/model.md, "Stability of the
    /// networked loop"): the worst over the constant delay pairs the
    /// scenario's laws can produce, the observer's radius included.
    pub network: f64,
    /// The same without the observer (what `coupling: auto` minimises).
    pub network_loop: f64,
    /// The delay pair that gives it.
    pub network_pair: DelayPair,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub dims: Dims,
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c_mat: DMatrix<f64>,
    pub e: DMatrix<f64>,
    pub f: DMatrix<f64>,
    pub k_gain: DMatrix<f64>,
    /// Observer gain L (n x p), eq. (5).
    pub l_obs: DMatrix<f64>,
    /// Observer gain H (qa x p), eq. (7).
    pub h_gain: DMatrix<f64>,
    /// M1 = -(F^T F)^-1 F^T (qs x p).
    pub m1: DMatrix<f64>,
    /// M2 (qs x p), eq. (6).
    pub m2: DMatrix<f64>,
    /// B^+ E (m x qa).
    pub b_pinv_e: DMatrix<f64>,
    /// Followers' adjacency a_ij (N x N).
    pub adjacency: DMatrix<f64>,
    /// Pinning gains g_i (N).
    pub pinning: Vec<f64>,
    /// L_s = L + diag(g).
    pub l_s: DMatrix<f64>,
    pub coupling_mode: CouplingMode,
    /// The coupling gain c used.
    pub coupling: f64,
    /// Trigger parameters per agent (index 0 = leader).
    pub trigger: Vec<TriggerParams>,
    pub network: NetworkParams,
    pub control: ControlOptions,
    pub faults: Vec<Fault>,
    /// Initial states per agent.
    pub x0: Vec<DVector<f64>>,
    pub x_hat0: Vec<DVector<f64>>,
    pub f_a_hat0: Vec<DVector<f64>>,
    pub steps: u64,
    /// Tracking metrics "after settling" use k >= settle_step.
    pub settle_step: u64,
    /// Seconds of sim time per step (stamps, /clock, realtime period).
    pub sample_time: f64,
    pub allow_unstable: bool,
    pub radii: Radii,
}

pub(crate) fn mat(
    r: &Reader,
    name: &str,
    rows: usize,
    cols: usize,
    why: &str,
) -> Result<DMatrix<f64>, ParamError> {
    let v = r.f64_array(name, (rows * cols, why))?;
    Ok(DMatrix::from_row_slice(rows, cols, &v))
}

/// `mat` of a matrix whose dimensions have names ("n x m = 2 x 1, row-major").
fn row_major(
    r: &Reader,
    name: &str,
    (rn, rows): (&str, usize),
    (cn, cols): (&str, usize),
) -> Result<DMatrix<f64>, ParamError> {
    let why = format!("{rn} x {cn} = {rows} x {cols}, row-major");
    mat(r, name, rows, cols, &why)
}

fn err(name: &str, msg: String) -> ParamError {
    ParamError::new(name, msg)
}

/// Abar of eq. (31) for one agent: [[A, E, 0], [0, I, 0], [M1 C A, M1 C E, 0]].
pub fn abar(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    e: &DMatrix<f64>,
    m1: &DMatrix<f64>,
) -> DMatrix<f64> {
    let (n, qa, qs) = (a.nrows(), e.ncols(), m1.nrows());
    let mut m = DMatrix::zeros(n + qa + qs, n + qa + qs);
    m.view_mut((0, 0), (n, n)).copy_from(a);
    m.view_mut((0, n), (n, qa)).copy_from(e);
    m.view_mut((n, n), (qa, qa)).fill_with_identity();
    m.view_mut((n + qa, 0), (qs, n)).copy_from(&(m1 * c * a));
    m.view_mut((n + qa, n), (qs, qa)).copy_from(&(m1 * c * e));
    m
}

/// Cbar of eq. (31): [C, 0, F].
pub fn cbar(c: &DMatrix<f64>, f: &DMatrix<f64>, qa: usize) -> DMatrix<f64> {
    let (p, n, qs) = (c.nrows(), c.ncols(), f.ncols());
    let mut m = DMatrix::zeros(p, n + qa + qs);
    m.view_mut((0, 0), (p, n)).copy_from(c);
    m.view_mut((0, n + qa), (p, qs)).copy_from(f);
    m
}

/// rho(I (x) A - c L_s (x) B K), computed blockwise from the eigenvalues of
/// the symmetric L_s: max over them of rho(A - c lambda B K).
pub fn consensus_radius(a: &DMatrix<f64>, bk: &DMatrix<f64>, ls_eigs: &[f64], c: f64) -> f64 {
    ls_eigs
        .iter()
        .map(|&l| linalg::spectral_radius(&(a - bk * (c * l))))
        .fold(0.0, f64::max)
}

/// The c in 0.001..=1 (grid 0.01, then 0.001 around the best) with the
/// smallest undelayed consensus radius.
fn best_consensus_coupling(a: &DMatrix<f64>, bk: &DMatrix<f64>, eigs: &[f64]) -> f64 {
    let radius = |c: f64| consensus_radius(a, bk, eigs, c);
    let best_of = |cs: &mut dyn Iterator<Item = f64>| {
        cs.map(|c| (radius(c), c))
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .map_or(1.0, |(_, c)| c)
    };
    let coarse = best_of(&mut (1..=100).map(|i| i as f64 / 100.0));
    let centre = (coarse * 1000.0).round() as i64;
    best_of(&mut ((centre - 9).max(1)..=(centre + 9).min(1000)).map(|i| i as f64 / 1000.0))
}

fn unique_eigs(ls: &DMatrix<f64>) -> Vec<f64> {
    let mut e: Vec<f64> = ls.clone().symmetric_eigenvalues().iter().copied().collect();
    e.sort_by(|a, b| a.total_cmp(b));
    let mut out: Vec<f64> = Vec::new();
    for x in e {
        if out
            .last()
            .is_none_or(|&l| (x - l).abs() > 1e-9 * x.abs().max(1.0))
        {
            out.push(x);
        }
    }
    out
}

/// `gains.coupling`: `auto` (the default) or a number > 0.
fn read_coupling_mode(r: &Reader) -> Result<CouplingMode, ParamError> {
    match r.string_opt("gains.coupling") {
        Ok(Some("auto")) | Ok(None) => Ok(CouplingMode::Auto),
        Ok(Some(other)) => Err(err(
            "gains.coupling",
            format!("value '{other}' is neither 'auto' nor a number > 0"),
        )),
        Err(_) => {
            let c = r.f64_req("gains.coupling")?;
            if c <= 0.0 {
                return Err(err(
                    "gains.coupling",
                    format!("value {c} must be > 0, or 'auto'"),
                ));
            }
            Ok(CouplingMode::Fixed(c))
        }
    }
}

/// Refuses a loop that cannot work: an unstable observer, A - BK, the
/// undelayed consensus, or the networked loop at its worst delay pair.
fn check_radii(
    radii: &Radii,
    coupling: f64,
    mode: CouplingMode,
    lbar_name: &str,
    net_loop: &NetLoop,
    pairs: &[DelayPair],
) -> Result<(), ParamError> {
    if radii.observer >= 1.0 {
        return Err(err(
            lbar_name,
            format!("gives spectral radius rho(Abar - Lbar Cbar) = {:.4} >= 1: the observer diverges (set allow_unstable: true to run it anyway)", radii.observer),
        ));
    }
    if radii.controller >= 1.0 {
        return Err(err(
            "gains.K",
            format!("gives spectral radius rho(A - B K) = {:.4} >= 1 (set allow_unstable: true to run it anyway)", radii.controller),
        ));
    }
    if radii.consensus >= 1.0 {
        // With `coupling: auto` the c is already the search's best: telling
        // the user to use 'auto' would send them in a circle.
        let hint = match mode {
            CouplingMode::Fixed(_) => "use 'auto', or set allow_unstable: true",
            CouplingMode::Auto => "'auto' searched c in (0, 1] and found none below 1: redesign K for this graph (ftc design --network), or set allow_unstable: true",
        };
        return Err(err(
            "gains.coupling",
            format!(
                "c = {coupling} gives consensus spectral radius rho(I (x) A - c L_s (x) B K) = {:.4} >= 1: the closed loop diverges ({hint})", radii.consensus
            ),
        ));
    }
    if radii.network >= 1.0 {
        let c_max = coupling.max(1.0);
        let hint = match net_loop.largest_stable_coupling(pairs, c_max) {
            Some(c) => format!("the largest stable c is {c}"),
            None => format!("no c in (0, {c_max}] is stable: redesign K (ftc design --network)"),
        };
        return Err(err(
            "gains.coupling",
            format!(
                "c = {coupling} gives networked-loop spectral radius {:.4} >= 1 at the worst delay pair {}: the loop diverges over the network; {hint} (or set allow_unstable: true)",
                radii.network, radii.network_pair
            ),
        ));
    }
    Ok(())
}

/// The c in (0, 1] (grid of step 0.001) that minimises the consensus radius.
pub fn best_coupling(a: &DMatrix<f64>, bk: &DMatrix<f64>, ls_eigs: &[f64]) -> (f64, f64) {
    let mut best = (1.0, consensus_radius(a, bk, ls_eigs, 1.0));
    for i in 1..1000 {
        let c = i as f64 / 1000.0;
        let r = consensus_radius(a, bk, ls_eigs, c);
        if r < best.1 {
            best = (c, r);
        }
    }
    best
}

fn read_channel(
    r: &Reader,
    prefix: &str,
    base: Option<&ChannelParams>,
    tau_bar: u32,
) -> Result<ChannelParams, ParamError> {
    let name = |s: &str| format!("{prefix}.{s}");
    // A channel section overrides the shared `network.*` defaults.
    let delay_kind = match (r.string_opt(&name("delay"))?, base) {
        (None, Some(b)) => Some(b.delay.clone()),
        (s, _) => {
            let s = s.unwrap_or("uniform");
            match s {
                "uniform" => Some(DelayDist::Uniform),
                "fixed" => {
                    let v = r.usize_min(&name("delay_fixed"), None, 1)?;
                    if v > tau_bar as usize {
                        return Err(err(
                            &name("delay_fixed"),
                            format!("value {v} exceeds network.tau_bar = {tau_bar}; delays are in 1..=tau_bar"),
                        ));
                    }
                    Some(DelayDist::Fixed(v as u32))
                }
                "pmf" => {
                    let w = r.f64_array(
                        &name("delay_pmf"),
                        (tau_bar as usize, "one weight per delay 1..=tau_bar"),
                    )?;
                    if w.iter().any(|&x| x < 0.0) || w.iter().sum::<f64>() <= 0.0 {
                        return Err(err(
                            &name("delay_pmf"),
                            format!("weights {w:?} must be >= 0 with a positive sum"),
                        ));
                    }
                    Some(DelayDist::Pmf(w))
                }
                other => {
                    let hint = did_you_mean(other, ["uniform", "fixed", "pmf"])
                        .map(|h| format!(" (did you mean '{h}'?)"))
                        .unwrap_or_default();
                    return Err(err(
                        &name("delay"),
                        format!("value '{other}' is not one of uniform, fixed, pmf{hint}"),
                    ));
                }
            }
        }
    };
    // Names read only to be accepted when the delay kind does not use them.
    r.allow(&name("delay_fixed"));
    r.allow(&name("delay_pmf"));
    let delay = delay_kind.expect("set above");

    let default_model = match base.map(|b| &b.loss) {
        Some(LossModel::GilbertElliott(_)) => "gilbert_elliott",
        _ => "bernoulli",
    };
    let model = r.choice(
        &name("loss_model"),
        default_model,
        &["bernoulli", "gilbert_elliott"],
    )?;
    let loss = match model {
        "bernoulli" => {
            let d = match base.map(|b| &b.loss) {
                Some(LossModel::Bernoulli(p)) => *p,
                _ => 0.0,
            };
            LossModel::Bernoulli(r.prob(&name("loss"), d)?)
        }
        _ => {
            let d = match base.map(|b| &b.loss) {
                Some(LossModel::GilbertElliott(g)) => g.clone(),
                _ => Burst {
                    p_good_bad: 0.0,
                    p_bad_good: 1.0,
                    loss_good: 0.0,
                    loss_bad: 1.0,
                },
            };
            LossModel::GilbertElliott(Burst {
                p_good_bad: r.prob(&name("burst.p_good_bad"), d.p_good_bad)?,
                p_bad_good: r.prob(&name("burst.p_bad_good"), d.p_bad_good)?,
                loss_good: r.prob(&name("burst.loss_good"), d.loss_good)?,
                loss_bad: r.prob(&name("burst.loss_bad"), d.loss_bad)?,
            })
        }
    };
    if model == "bernoulli" {
        for k in [
            "burst.p_good_bad",
            "burst.p_bad_good",
            "burst.loss_good",
            "burst.loss_bad",
        ] {
            if r.has(&name(k)) {
                return Err(err(
                    &name(k),
                    format!("is set but {prefix}.loss_model is 'bernoulli'; set it to 'gilbert_elliott'"),
                ));
            }
        }
    } else if r.f64_opt(&name("loss"))?.is_some_and(|l| l != 0.0) {
        return Err(err(
            &name("loss"),
            format!("is set but {prefix}.loss_model is 'gilbert_elliott'; give burst.* instead"),
        ));
    }
    Ok(ChannelParams {
        delay,
        loss,
        reorder: r.prob(&name("reorder"), base.map_or(0.0, |b| b.reorder))?,
        duplicate: r.prob(&name("duplicate"), base.map_or(0.0, |b| b.duplicate))?,
    })
}

fn read_trigger(r: &Reader, base: Option<&TriggerParams>) -> Result<TriggerParams, ParamError> {
    let law_s = r.choice(
        "trigger.law",
        base.map_or("paper", |b| b.law.name()),
        &TriggerLaw::NAMES,
    )?;
    // trigger.NAME (default: the base's or `def`) if `ok`, else "value v must be WHAT".
    let num = |name: &str, def: f64, ok: fn(f64) -> bool, what: &str| -> Result<f64, ParamError> {
        let key = format!("trigger.{name}");
        let v = r.f64(&key, def)?;
        if ok(v) {
            Ok(v)
        } else {
            Err(err(&key, format!("value {v} must be {what}")))
        }
    };
    let positive = |v: f64| v > 0.0;
    let nonneg = |v: f64| v >= 0.0;
    Ok(TriggerParams {
        law: TriggerLaw::parse(law_s).expect("checked"),
        lambda: num("lambda", base.map_or(1.0, |b| b.lambda), positive, "> 0")?,
        mu: num("mu", base.map_or(1.0, |b| b.mu), positive, "> 0")?,
        h: num("h", base.map_or(1.0, |b| b.h), positive, "> 0")?,
        sigma0: num("sigma0", base.map_or(0.5, |b| b.sigma0), nonneg, ">= 0")?,
        eps: num("eps", base.map_or(0.0, |b| b.eps), nonneg, ">= 0")?,
        stall_steps: r.usize_min(
            "trigger.stall_steps",
            Some(base.map_or(50, |b| b.stall_steps as usize)),
            0,
        )? as u64,
        max_silence: r.usize_min(
            "trigger.max_silence",
            Some(base.map_or(0, |b| b.max_silence as usize)),
            0,
        )? as u64,
    })
}

const FAULT_FIELDS: &[&str] = &[
    "agent",
    "kind",
    "component",
    "shape",
    "onset",
    "end",
    "amplitude",
    "frequency",
    "phase",
    "offset",
    "period",
    "duty",
    "tau",
    "seed",
];

fn read_fault(r: &Reader, fname: &str, dims: &Dims) -> Result<Fault, ParamError> {
    let name = |s: &str| format!("faults.{fname}.{s}");
    for f in FAULT_FIELDS {
        r.allow(&name(f));
    }
    let agent = r.usize_min(&name("agent"), None, 0)?;
    if agent > dims.followers {
        return Err(err(
            &name("agent"),
            format!(
                "value {agent} names no agent; agents are 0 (leader) to {} (followers)",
                dims.followers
            ),
        ));
    }
    let kind = match r.choice(&name("kind"), "", &["actuator", "sensor"]) {
        Ok("actuator") => FaultKind::Actuator,
        Ok(_) => FaultKind::Sensor,
        Err(e) if !r.has(&name("kind")) => {
            let _ = e;
            return Err(err(
                &name("kind"),
                "is missing; expected actuator or sensor".into(),
            ));
        }
        Err(e) => return Err(e),
    };
    let width = match kind {
        FaultKind::Actuator => dims.qa,
        FaultKind::Sensor => dims.qs,
    };
    let component = r.usize_min(&name("component"), Some(0), 0)?;
    if component >= width {
        return Err(err(
            &name("component"),
            format!(
                "value {component} is out of range; a {} fault has components 0..{} (system.{} = {width})",
                kind.name(),
                width - 1,
                if kind == FaultKind::Actuator { "qa" } else { "qs" }
            ),
        ));
    }
    let shape_s = r.choice(&name("shape"), "step", &FaultShape::NAMES)?;
    let shape = FaultShape::parse(shape_s).expect("checked");
    let onset = r.usize_min(&name("onset"), Some(0), 0)? as u64;
    let end = match r.i64_opt(&name("end"))? {
        None | Some(-1) => None,
        Some(e) if e > onset as i64 => Some(e as u64),
        Some(e) => {
            return Err(err(
                &name("end"),
                format!("value {e} must be > onset ({onset}), or -1 for no end"),
            ))
        }
    };
    let period = r.usize_min(&name("period"), Some(20), 1)? as u64;
    let duty = r.prob(&name("duty"), 0.5)?;
    let tau = r.f64(&name("tau"), 10.0)?;
    if tau <= 0.0 {
        return Err(err(&name("tau"), format!("value {tau} must be > 0")));
    }
    Ok(Fault {
        name: fname.to_string(),
        agent,
        kind,
        component,
        shape,
        onset,
        end,
        amplitude: r.f64(&name("amplitude"), 1.0)?,
        frequency: r.f64(&name("frequency"), 0.1)?,
        phase: r.f64(&name("phase"), 0.0)?,
        offset: r.f64(&name("offset"), 0.0)?,
        period,
        duty,
        tau,
        seed: r.usize_min(&name("seed"), Some(0), 0)? as u64,
    })
}

/// The run-wide parameters: name, length, step time.
struct RunParams {
    name: String,
    steps: u64,
    sample_time: f64,
    allow_unstable: bool,
    network_certificate: bool,
    /// [`CERTIFIED_COUPLING`].
    certified_coupling: Option<f64>,
}

/// Accepts the run-time parameters and reads the run-wide ones.
fn read_run(r: &Reader, map: &ParamMap) -> Result<RunParams, ParamError> {
    for p in RUNTIME_PARAMS {
        r.allow(p);
    }
    // `resume.*`: the state a respawned node continues from (given by the launcher).
    for k in map.keys().filter(|k| k.starts_with("resume.")) {
        r.allow(k);
    }
    let name = r.string_opt("name")?.unwrap_or("scenario").to_string();
    r.allow("description");
    let steps = r.usize_min("steps", Some(300), 1)? as u64;
    let sample_time = r.f64("sample_time", 0.01)?;
    if sample_time <= 0.0 {
        return Err(err(
            "sample_time",
            format!("value {sample_time} must be > 0 (seconds per step)"),
        ));
    }
    let allow_unstable = r.bool("allow_unstable", false)?;
    let network_certificate = r.bool("network_certificate", true)?;
    let certified_coupling = r.f64_opt(CERTIFIED_COUPLING)?;
    if let Some(c) = certified_coupling.filter(|c| *c <= 0.0) {
        return Err(err(
            CERTIFIED_COUPLING,
            format!("value {c} must be > 0 (the c ftc launch certified)"),
        ));
    }
    Ok(RunParams {
        name,
        steps,
        sample_time,
        allow_unstable,
        network_certificate,
        certified_coupling,
    })
}

/// The plant of eq. (3), as read.
struct System {
    n: usize,
    m: usize,
    p: usize,
    qa: usize,
    qs: usize,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c_mat: DMatrix<f64>,
    e: DMatrix<f64>,
    f: DMatrix<f64>,
}

/// `system.*` (eq. 3): the dimensions and the matrices A, B, C, E, F.
fn read_system(r: &Reader) -> Result<System, ParamError> {
    let n = r.usize_min("system.n", None, 1)?;
    let m = r.usize_min("system.m", None, 1)?;
    let p = r.usize_min("system.p", None, 1)?;
    let qa = r.usize_min("system.qa", None, 1)?;
    let qs = r.usize_min("system.qs", None, 1)?;
    let a = row_major(r, "system.A", ("n", n), ("n", n))?;
    let b = row_major(r, "system.B", ("n", n), ("m", m))?;
    let c_mat = row_major(r, "system.C", ("p", p), ("n", n))?;
    let e = row_major(r, "system.E", ("n", n), ("qa", qa))?;
    let f = row_major(r, "system.F", ("p", p), ("qs", qs))?;
    Ok(System {
        n,
        m,
        p,
        qa,
        qs,
        a,
        b,
        c_mat,
        e,
        f,
    })
}

/// Checks that F has full column rank and E is in the range of B; returns
/// M1 = -(F^T F)^-1 F^T and B^+ E.
fn check_system(sys: &System) -> Result<(DMatrix<f64>, DMatrix<f64>), ParamError> {
    let (n, p, qs) = (sys.n, sys.p, sys.qs);
    let (b, e, f) = (&sys.b, &sys.e, &sys.f);
    if qs > p || linalg::rank(f) < qs {
        return Err(err(
            "system.F",
            format!(
                "has rank {} but must have full column rank qs = {qs} (M1 = -(F^T F)^-1 F^T needs it)",
                linalg::rank(f)
            ),
        ));
    }
    let ftf = f.transpose() * f;
    let m1 = -(ftf.try_inverse().expect("full column rank checked") * f.transpose());
    let b_pinv = linalg::pinv(b);
    let resid = (DMatrix::identity(n, n) - b * &b_pinv) * e;
    if resid.amax() > 1e-9 * e.amax().max(1.0) {
        return Err(err(
            "system.E",
            format!(
                "is not in the range of B: |(I - B B^+) E| = {:.3e}; the fault-tolerant term -B^+ E f_a needs (I - B B^+) E = 0",
                resid.amax()
            ),
        ));
    }
    let b_pinv_e = &b_pinv * e;
    Ok((m1, b_pinv_e))
}

/// The followers' graph, checked.
struct Topology {
    nf: usize,
    adjacency: DMatrix<f64>,
    pinning: Vec<f64>,
    l_s: DMatrix<f64>,
}

/// `topology.*`: the graph (adjacency or Laplacian) and the pinning gains,
/// checked, and L_s = L + diag(g).
fn read_topology(r: &Reader) -> Result<Topology, ParamError> {
    let nf = r.usize_min("topology.followers", None, 1)?;
    let adjacency = read_adjacency(r, nf)?;
    check_adjacency(r, &adjacency, nf)?;
    let pinning = read_pinning(r, &adjacency, nf)?;
    let mut l_s = -adjacency.clone();
    for i in 0..nf {
        l_s[(i, i)] = adjacency.row(i).sum() + pinning[i];
    }
    Ok(Topology {
        nf,
        adjacency,
        pinning,
        l_s,
    })
}

/// `topology.adjacency` or `topology.laplacian` (exactly one), as an adjacency.
fn read_adjacency(r: &Reader, nf: usize) -> Result<DMatrix<f64>, ParamError> {
    let nn = format!("followers x followers = {nf} x {nf}, row-major");
    match (r.has("topology.adjacency"), r.has("topology.laplacian")) {
        (true, true) => Err(err(
            "topology.laplacian",
            "and topology.adjacency are both given; give one".into(),
        )),
        (false, false) => Err(err(
            "topology.adjacency",
            "is missing; give topology.adjacency or topology.laplacian".into(),
        )),
        (true, false) => {
            let adj = mat(r, "topology.adjacency", nf, nf, &nn)?;
            for i in 0..nf {
                if adj[(i, i)] != 0.0 {
                    return Err(err(
                        "topology.adjacency",
                        format!(
                            "diagonal entry ({i}, {i}) is {}; expected 0 (no self-loops)",
                            adj[(i, i)]
                        ),
                    ));
                }
            }
            Ok(adj)
        }
        (false, true) => {
            let lap = mat(r, "topology.laplacian", nf, nf, &nn)?;
            let mut adj = -lap.clone();
            for i in 0..nf {
                adj[(i, i)] = 0.0;
                let row: f64 = lap.row(i).sum();
                if row.abs() > 1e-9 * lap.amax().max(1.0) {
                    return Err(err(
                        "topology.laplacian",
                        format!("row {i} sums to {row}; a Laplacian's rows sum to 0"),
                    ));
                }
            }
            Ok(adj)
        }
    }
}

/// The graph is undirected (Assumption 4) with weights >= 0.
fn check_adjacency(r: &Reader, adjacency: &DMatrix<f64>, nf: usize) -> Result<(), ParamError> {
    let topo_name = if r.has("topology.laplacian") {
        "topology.laplacian"
    } else {
        "topology.adjacency"
    };
    if linalg::asymmetry(adjacency) > 0.0 {
        return Err(err(
            topo_name,
            format!(
                "is not symmetric (largest |a_ij - a_ji| = {}); the topology must be undirected (Assumption 4)",
                linalg::asymmetry(adjacency)
            ),
        ));
    }
    if let Some(((i, j), v)) = adjacency
        .iter()
        .enumerate()
        .map(|(k, v)| ((k % nf, k / nf), *v))
        .find(|(_, v)| *v < 0.0)
    {
        return Err(err(
            topo_name,
            format!(
                "edge weight a_{}{} = {v} is negative; weights must be >= 0",
                i + 1,
                j + 1
            ),
        ));
    }
    Ok(())
}

/// `topology.pinning`: gains >= 0 that reach every follower from the leader.
fn read_pinning(r: &Reader, adjacency: &DMatrix<f64>, nf: usize) -> Result<Vec<f64>, ParamError> {
    let pinning = r.f64_array("topology.pinning", (nf, "one gain g_i per follower"))?;
    if let Some((i, g)) = pinning.iter().enumerate().find(|(_, g)| **g < 0.0) {
        return Err(err(
            "topology.pinning",
            format!("g_{} = {g} is negative; pinning gains are >= 0", i + 1),
        ));
    }
    let unreachable = linalg::unreachable_followers(adjacency, &pinning);
    if !unreachable.is_empty() {
        let names: Vec<String> = unreachable
            .iter()
            .map(|i| format!("follower_{}", i + 1))
            .collect();
        return Err(err(
            "topology.pinning",
            format!(
                "leaves {} unreachable from the leader; every follower needs a path from a pinned follower",
                names.join(", ")
            ),
        ));
    }
    Ok(pinning)
}

/// The controller and observer gains.
struct Gains {
    k_gain: DMatrix<f64>,
    l_obs: DMatrix<f64>,
    h_gain: DMatrix<f64>,
    m2: DMatrix<f64>,
    /// The name the observer's gains were given under (for messages).
    lbar_name: &'static str,
}

/// `gains.K` and either `gains.Lbar` or `gains.L`, `gains.H`, `gains.M2`.
fn read_gains(r: &Reader, sys: &System) -> Result<Gains, ParamError> {
    let (n, m, p, qa, qs) = (sys.n, sys.m, sys.p, sys.qa, sys.qs);
    let k_gain = row_major(r, "gains.K", ("m", m), ("n", n))?;
    let (l_obs, h_gain, m2) = if r.has("gains.Lbar") {
        for k in ["gains.L", "gains.H", "gains.M2"] {
            if r.has(k) {
                return Err(err(
                    k,
                    "and gains.Lbar are both given; give Lbar or L, H, M2".into(),
                ));
            }
        }
        let rows = n + qa + qs;
        let lbar = mat(
            r,
            "gains.Lbar",
            rows,
            p,
            &format!("(n + qa + qs) x p = {rows} x {p}, rows L, H, M2, row-major"),
        )?;
        (
            lbar.rows(0, n).into_owned(),
            lbar.rows(n, qa).into_owned(),
            lbar.rows(n + qa, qs).into_owned(),
        )
    } else {
        (
            mat(r, "gains.L", n, p, &format!("n x p = {n} x {p}"))?,
            mat(r, "gains.H", qa, p, &format!("qa x p = {qa} x {p}"))?,
            mat(r, "gains.M2", qs, p, &format!("qs x p = {qs} x {p}"))?,
        )
    };
    let lbar_name = if r.has("gains.Lbar") {
        "gains.Lbar"
    } else {
        "gains.L"
    };
    Ok(Gains {
        k_gain,
        l_obs,
        h_gain,
        m2,
        lbar_name,
    })
}

/// Checks that (Abar, Cbar), the pair eq. (31) needs, is observable; returns
/// rho(Abar - Lbar Cbar).
fn observer_radius(sys: &System, m1: &DMatrix<f64>, gains: &Gains) -> Result<f64, ParamError> {
    let (n, p, qa, qs) = (sys.n, sys.p, sys.qa, sys.qs);
    let abar_m = abar(&sys.a, &sys.c_mat, &sys.e, m1);
    let cbar_m = cbar(&sys.c_mat, &sys.f, qa);
    let dim = n + qa + qs;
    let orank = linalg::observability_rank(&abar_m, &cbar_m);
    if orank < dim {
        return Err(err(
            "system.C",
            format!(
                "(Abar, Cbar) of eq. (31) is not observable: rank {orank} of {dim}; state and faults cannot all be estimated (check C, F and E)"
            ),
        ));
    }
    let mut lbar = DMatrix::zeros(dim, p);
    lbar.rows_mut(0, n).copy_from(&gains.l_obs);
    lbar.rows_mut(n, qa).copy_from(&gains.h_gain);
    lbar.rows_mut(n + qa, qs).copy_from(&gains.m2);
    Ok(linalg::spectral_radius(&(&abar_m - &lbar * &cbar_m)))
}

/// `network.*`: tau_bar, the seed, and the sensor and actuator channels.
fn read_network(r: &Reader) -> Result<NetworkParams, ParamError> {
    let tau_bar_i = r.i64_opt("network.tau_bar")?.unwrap_or(1);
    if tau_bar_i < 1 {
        return Err(err(
            "network.tau_bar",
            format!("value {tau_bar_i} must be >= 1 (delays are integers >= 1, Assumption 3)"),
        ));
    }
    if tau_bar_i > 1000 {
        return Err(err(
            "network.tau_bar",
            format!("value {tau_bar_i} is too large; expected <= 1000"),
        ));
    }
    let tau_bar = tau_bar_i as u32;
    let seed_i = r.i64_opt("network.seed")?.unwrap_or(1);
    if seed_i < 0 {
        return Err(err("network.seed", format!("value {seed_i} must be >= 0")));
    }
    let shared = read_channel(r, "network", None, tau_bar)?;
    let sensor = read_channel(r, "network.sensor", Some(&shared), tau_bar)?;
    let actuator = read_channel(r, "network.actuator", Some(&shared), tau_bar)?;
    Ok(NetworkParams {
        tau_bar,
        seed: seed_i as u64,
        sensor,
        actuator,
    })
}

/// `control.*`: the options of the control law (the one place they are read).
fn read_control(r: &Reader) -> Result<ControlOptions, ParamError> {
    Ok(ControlOptions {
        feedforward: r.bool("control.feedforward", false)?,
        prediction: r.bool("control.prediction", true)?,
        delay_compensation: r.bool("control.delay_compensation", true)?,
        ftc: r.bool("control.ftc", true)?,
        packet_inputs: match r.choice("control.packet_inputs", "held", &PacketInputs::NAMES)? {
            "sequence" => PacketInputs::Sequence,
            _ => PacketInputs::Held,
        },
    })
}

/// The coupling gain c and the loop's radii: without the network
/// (consensus) and with it (docs/model.md, "Stability of the networked
/// loop"); with the loop and the delay pairs `check_radii` needs.
#[allow(clippy::too_many_arguments)]
fn loop_model(
    sys: &System,
    gains: &Gains,
    topo: &Topology,
    network: &NetworkParams,
    control: &ControlOptions,
    coupling_mode: CouplingMode,
    rho_obs: f64,
    certify: bool,
) -> (f64, Radii, NetLoop, Vec<DelayPair>) {
    let a = &sys.a;
    let bk = &sys.b * &gains.k_gain;
    let eigs = unique_eigs(&topo.l_s);
    let net_loop = NetLoop::new(
        a,
        &sys.b,
        &gains.k_gain,
        &topo.adjacency,
        &topo.pinning,
        network.tau_bar,
        control.prediction,
        control.delay_compensation,
    )
    .with_packet_inputs(control.packet_inputs);
    let pairs = netloop::pairs_of(network);
    let (coupling, loop_radius, worst_pair) = match (coupling_mode, certify) {
        (CouplingMode::Auto, true) => net_loop.best_coupling(&pairs),
        (CouplingMode::Fixed(c), true) => {
            let (r, d) = net_loop.worst(c, &pairs);
            (c, r, d)
        }
        // `network_certificate: false`: the networked loop is not
        // certified (its matrix has N (n + 2 tau_bar m) rows: too large
        // to take apart for thousands of followers); auto minimises the
        // undelayed consensus radius.
        (CouplingMode::Auto, false) => {
            let c = best_consensus_coupling(a, &bk, &eigs);
            (c, f64::NAN, pairs[0])
        }
        (CouplingMode::Fixed(c), false) => (c, f64::NAN, pairs[0]),
    };
    let radii = Radii {
        observer: rho_obs,
        controller: linalg::spectral_radius(&(a - &bk)),
        consensus: consensus_radius(a, &bk, &eigs, coupling),
        consensus_c1: consensus_radius(a, &bk, &eigs, 1.0),
        network: if loop_radius.is_nan() {
            f64::NAN
        } else {
            loop_radius.max(rho_obs)
        },
        network_loop: loop_radius,
        network_pair: worst_pair,
    };
    (coupling, radii, net_loop, pairs)
}

/// Per-agent initial states.
type InitialStates = (Vec<DVector<f64>>, Vec<DVector<f64>>, Vec<DVector<f64>>);

/// `initial.x` (required), `initial.x_hat` and `initial.f_a_hat` (zero by default).
fn read_initial(
    r: &Reader,
    n: usize,
    qa: usize,
    agents: usize,
) -> Result<InitialStates, ParamError> {
    let per_agent =
        |name: &str, w: usize, what: &str| -> Result<Option<Vec<DVector<f64>>>, ParamError> {
            Ok(r.f64_array_opt(
                name,
                Some((
                    agents * w,
                    &format!("(followers + 1) x {what} = {agents} x {w}, row-major, leader first"),
                )),
            )?
            .map(|v| v.chunks(w).map(DVector::from_column_slice).collect()))
        };
    let x0 = per_agent("initial.x", n, "n")?.ok_or_else(|| {
        err(
            "initial.x",
            format!(
                "is missing; expected {} numbers (followers + 1) x n, leader first",
                agents * n
            ),
        )
    })?;
    let x_hat0 =
        per_agent("initial.x_hat", n, "n")?.unwrap_or_else(|| vec![DVector::zeros(n); agents]);
    let f_a_hat0 =
        per_agent("initial.f_a_hat", qa, "qa")?.unwrap_or_else(|| vec![DVector::zeros(qa); agents]);
    Ok((x0, x_hat0, f_a_hat0))
}

/// `settle_step`: where the "after settling" metrics start, < steps.
fn read_settle_step(r: &Reader, steps: u64) -> Result<u64, ParamError> {
    let settle_default = steps.saturating_sub(50).min(steps * 5 / 6);
    let settle_step = r.usize_min("settle_step", Some(settle_default as usize), 0)? as u64;
    if settle_step >= steps {
        return Err(err(
            "settle_step",
            format!("value {settle_step} must be < steps ({steps})"),
        ));
    }
    Ok(settle_step)
}

impl Scenario {
    /// Loads a scenario file, with `-p` overrides applied over every section.
    pub fn load(path: &Path, overrides: &ParamMap) -> Result<Scenario, ParamError> {
        let file = ParamFile::load(path)?;
        Scenario::from_file(&file, overrides)
    }

    /// Builds the scenario from a parsed file: the `/**` sections give the
    /// graph-wide parameters; sections for one node may set that node's
    /// trigger parameters (`/follower_2/observer: ... trigger.eps`) and
    /// run-time parameters, and may repeat graph-wide ones only unchanged.
    pub fn from_file(file: &ParamFile, overrides: &ParamMap) -> Result<Scenario, ParamError> {
        let mut global = file.global();
        for (k, v) in overrides {
            global.insert(k.clone(), v.clone());
        }
        let (mut sc, known) = Scenario::from_map_known(&global)?;
        for s in &file.sections {
            if s.pattern == "/**" {
                continue;
            }
            for (k, v) in &s.params {
                let shown = format!("{} (in section {})", k, s.pattern);
                if k.starts_with("trigger.")
                    || k.starts_with("resume.")
                    || RUNTIME_PARAMS.contains(&k.as_str())
                {
                    if !known.contains(k)
                        && !RUNTIME_PARAMS.contains(&k.as_str())
                        && !k.starts_with("resume.")
                    {
                        let hint = did_you_mean(k, known.iter().map(|s| s.as_str()))
                            .map(|h| format!("; did you mean '{h}'?"))
                            .unwrap_or_default();
                        return Err(err(&shown, format!("is not a known parameter{hint}")));
                    }
                    continue;
                }
                if !known.contains(k) {
                    let hint = did_you_mean(k, known.iter().map(|s| s.as_str()))
                        .map(|h| format!("; did you mean '{h}'?"))
                        .unwrap_or_default();
                    return Err(err(&shown, format!("is not a known parameter{hint}")));
                }
                if global.get(k) != Some(v) {
                    return Err(err(
                        &shown,
                        format!("is graph-wide: value {v} differs from the `/**` value; set it under `/**`"),
                    ));
                }
            }
        }
        // Per-agent trigger parameters.
        for i in 0..sc.dims.agents() {
            let fqn = format!("{}/observer", agent_namespace(i));
            let mut m = file.resolve(&fqn);
            for (k, v) in overrides {
                m.insert(k.clone(), v.clone());
            }
            let r = Reader::new(&m);
            sc.trigger[i] = read_trigger(&r, None)?;
        }
        Ok(sc)
    }

    /// Builds the scenario from one flat parameter map.
    pub fn from_map(map: &ParamMap) -> Result<Scenario, ParamError> {
        Scenario::from_map_known(map).map(|(s, _)| s)
    }

    fn from_map_known(
        map: &ParamMap,
    ) -> Result<(Scenario, std::collections::BTreeSet<String>), ParamError> {
        let r = Reader::new(map);
        let run = read_run(&r, map)?;
        let sys = read_system(&r)?;
        let (m1, b_pinv_e) = check_system(&sys)?;
        let topo = read_topology(&r)?;
        let gains = read_gains(&r, &sys)?;
        let rho_obs = observer_radius(&sys, &m1, &gains)?;
        // Trigger, network, control options.
        let trigger0 = read_trigger(&r, None)?;
        let network = read_network(&r)?;
        let control = read_control(&r)?;
        let coupling_mode = read_coupling_mode(&r)?;
        // Certified by the launcher: its c, and no certificate again.
        let (mode, certify) = match run.certified_coupling {
            Some(c) => (CouplingMode::Fixed(c), false),
            None => (coupling_mode, run.network_certificate),
        };
        let (coupling, radii, net_loop, pairs) = loop_model(
            &sys, &gains, &topo, &network, &control, mode, rho_obs, certify,
        );
        if !run.allow_unstable {
            check_radii(&radii, coupling, mode, gains.lbar_name, &net_loop, &pairs)?;
        }

        let dims = Dims {
            n: sys.n,
            m: sys.m,
            p: sys.p,
            qa: sys.qa,
            qs: sys.qs,
            followers: topo.nf,
        };
        let agents = topo.nf + 1;
        let (x0, x_hat0, f_a_hat0) = read_initial(&r, sys.n, sys.qa, agents)?;
        let mut faults = Vec::new();
        for fname in r.children("faults") {
            faults.push(read_fault(&r, &fname, &dims)?);
        }
        let settle_step = read_settle_step(&r, run.steps)?;
        r.finish()?;
        let known = r.known_names();
        let System {
            a, b, c_mat, e, f, ..
        } = sys;
        Ok((
            Scenario {
                name: run.name,
                dims,
                a,
                b,
                c_mat,
                e,
                f,
                k_gain: gains.k_gain,
                l_obs: gains.l_obs,
                h_gain: gains.h_gain,
                m1,
                m2: gains.m2,
                b_pinv_e,
                adjacency: topo.adjacency,
                pinning: topo.pinning,
                l_s: topo.l_s,
                coupling_mode,
                coupling,
                trigger: vec![trigger0; agents],
                network,
                control,
                faults,
                x0,
                x_hat0,
                f_a_hat0,
                steps: run.steps,
                settle_step,
                sample_time: run.sample_time,
                allow_unstable: run.allow_unstable,
                radii,
            },
            known,
        ))
    }

    /// Followers j with a_ij > 0, for follower i (1-based agent ids).
    pub fn neighbours(&self, i: usize) -> Vec<usize> {
        (1..=self.dims.followers)
            .filter(|&j| j != i && self.adjacency[(i - 1, j - 1)] > 0.0)
            .collect()
    }

    /// The agents whose packets the controller of follower i uses: itself,
    /// its neighbours, and the leader if pinned (or if feed-forward is on).
    pub fn sources(&self, i: usize) -> Vec<usize> {
        let mut s = Vec::new();
        if self.pinning[i - 1] > 0.0 || self.control.feedforward {
            s.push(0);
        }
        for j in 1..=self.dims.followers {
            if j == i || self.adjacency[(i - 1, j - 1)] > 0.0 {
                s.push(j);
            }
        }
        s
    }

    /// The weight of source `j` (see `sources`) in follower i's consensus
    /// term: the pinning gain for the leader, 0 for itself, a_ij otherwise.
    pub fn source_weight(&self, i: usize, j: usize) -> f64 {
        if j == 0 {
            self.pinning[i - 1]
        } else if j == i {
            0.0
        } else {
            self.adjacency[(i - 1, j - 1)]
        }
    }

    /// The controllers (follower ids) that receive agent j's packets.
    pub fn subscribers(&self, j: usize) -> Vec<usize> {
        self.subscriber_lists().swap_remove(j)
    }

    /// `subscribers(j)` for every agent j, in one pass.
    pub fn subscriber_lists(&self) -> Vec<Vec<usize>> {
        let mut out = vec![Vec::new(); self.dims.agents()];
        for i in 1..=self.dims.followers {
            for j in self.sources(i) {
                out[j].push(i);
            }
        }
        out
    }

    /// One-line description of the c used, for logs.
    pub fn coupling_note(&self) -> String {
        let r = &self.radii;
        let how = match self.coupling_mode {
            CouplingMode::Auto => "chosen automatically to minimise the networked loop's radius",
            CouplingMode::Fixed(_) => "fixed",
        };
        let packets = match self.control.packet_inputs {
            PacketInputs::Held => "",
            PacketInputs::Sequence => "; packets carry the senders' control sequences",
        };
        if r.network.is_nan() {
            let how = match self.coupling_mode {
                CouplingMode::Auto => {
                    "chosen automatically to minimise the undelayed consensus radius"
                }
                CouplingMode::Fixed(_) => "fixed",
            };
            return format!(
                "coupling c = {} ({how}): the networked loop is not certified (network_certificate: false); consensus without the network {:.4} (c = 1, the paper as printed: {:.4}), observer {:.4}",
                self.coupling, r.consensus, r.consensus_c1, r.observer
            );
        }
        format!(
            "coupling c = {} ({how}): networked loop {:.4} at the worst delay pair {} (periodic transmission; observer {:.4}{packets}), consensus without the network {:.4} (c = 1, the paper as printed: {:.4})",
            self.coupling, r.network, r.network_pair, r.observer, r.consensus, r.consensus_c1
        )
    }
}

/// The topology families `ftc scenario --topology` generates.
pub const TOPOLOGY_FAMILIES: [&str; 6] = [
    "ring",
    "ring-chords",
    "star",
    "grid",
    "random-geometric",
    "complete",
];

/// The ROS namespace of agent i: `/leader` or `/follower_<i>`.
pub fn agent_namespace(i: usize) -> String {
    if i == 0 {
        "/leader".to_string()
    } else {
        format!("/follower_{i}")
    }
}

/// The frame id / name of agent i: `leader` or `follower_<i>`.
pub fn agent_name(i: usize) -> String {
    agent_namespace(i)[1..].to_string()
}

/// Parses `-p name:=value` items into a map.
pub fn parse_overrides<'a>(
    items: impl IntoIterator<Item = &'a str>,
) -> Result<ParamMap, ParamError> {
    let mut out = ParamMap::new();
    for item in items {
        let Some((name, value)) = item.split_once(":=") else {
            return Err(err(
                item,
                "is not of the form name:=value (as in `-p trigger.eps:=0.01`)".into(),
            ));
        };
        if name.is_empty() {
            return Err(err(item, "has an empty parameter name".into()));
        }
        out.insert(name.to_string(), ParamValue::parse_cli(name, value)?);
    }
    Ok(out)
}
