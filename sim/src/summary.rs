//! What a run measured: transmissions, tracking errors, fault-estimate
//! errors, per-link network statistics, the spectral radii and the c used.
//! Built from the step loop's accumulators (no history is kept).

use ftc_params::{CouplingMode, FaultKind, Scenario};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use serde::{Deserialize, Serialize};

use crate::{ArrivalCounts, Sim};

/// Fault-estimate errors "settled" are taken from this many steps after onset.
pub const FAULT_SETTLE_STEPS: u64 = 20;

/// The sum of squares, count and maximum of a series (its RMS and max).
#[derive(Debug, Clone, Default)]
struct Peak {
    sumsq: f64,
    count: u64,
    max: f64,
}

impl Peak {
    #[inline]
    fn add(&mut self, v: f64) {
        self.sumsq += v * v;
        self.count += 1;
        // NaN propagates into max so a diverged run is not reported as fine.
        if v > self.max || v.is_nan() {
            self.max = v;
        }
    }
    fn rms(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sumsq / self.count as f64).sqrt())
    }
    fn max(&self) -> Option<f64> {
        (self.count > 0).then_some(self.max)
    }
}

/// A [`Peak`] and the last value.
#[derive(Debug, Clone, Default)]
struct Acc {
    peak: Peak,
    last: f64,
}

impl Acc {
    #[inline]
    fn add(&mut self, v: f64) {
        self.peak.add(v);
        self.last = v;
    }
}

/// One agent's tracking error, all steps and settled, and where its
/// faults are in `Metrics::fault_order`: one struct (56 bytes) that a
/// step of `ftc sim` reads for every agent, in agent order.
#[derive(Debug, Clone, Default)]
struct AgentAcc {
    track: Peak,
    settled: Peak,
    faults: [u32; 2],
}

#[derive(Debug, Clone)]
struct FaultAcc {
    agent: usize,
    kind: FaultKind,
    component: usize,
    onset: u64,
    end: Option<u64>,
    all: Acc,
    settled: Acc,
}

/// Running accumulators, fed once per agent per step.
#[derive(Debug, Clone)]
pub struct Metrics {
    settle_step: u64,
    agents: Vec<AgentAcc>,
    faults: Vec<FaultAcc>,
    /// Indices into `faults` by agent, each agent's in the scenario's
    /// order (agent i's: `agents[i].faults[0]..agents[i].faults[1]`).
    fault_order: Vec<u32>,
}

impl Metrics {
    pub fn new(sc: &Scenario) -> Metrics {
        let na = sc.dims.agents();
        let mut agents = vec![AgentAcc::default(); na];
        // The faults by agent (a stable sort: each agent's in file order),
        // each agent's range into them: O(F log F), not O(agents x F).
        let agent_of = |f: u32| sc.faults[f as usize].agent;
        let mut fault_order: Vec<u32> = (0..sc.faults.len() as u32)
            .filter(|&f| agent_of(f) < na)
            .collect();
        fault_order.sort_by_key(|&f| agent_of(f));
        let mut k = 0;
        for (i, a) in agents.iter_mut().enumerate() {
            a.faults[0] = k as u32;
            while k < fault_order.len() && agent_of(fault_order[k]) == i {
                k += 1;
            }
            a.faults[1] = k as u32;
        }
        Metrics {
            agents,
            fault_order,
            settle_step: sc.settle_step,
            faults: sc
                .faults
                .iter()
                .map(|f| FaultAcc {
                    agent: f.agent,
                    kind: f.kind,
                    component: f.component,
                    onset: f.onset,
                    end: f.end,
                    all: Acc::default(),
                    settled: Acc::default(),
                })
                .collect(),
        }
    }

    /// One agent at step k: its tracking error ||x_i - x_0|| and its faults.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn observe(
        &mut self,
        k: u64,
        agent: usize,
        track: f64,
        f_a: &[f64],
        f_s: &[f64],
        f_a_hat: &[f64],
        f_s_hat: &[f64],
    ) {
        let a = &mut self.agents[agent];
        if agent > 0 {
            a.track.add(track);
            if k >= self.settle_step {
                a.settled.add(track);
            }
        }
        let [first, end] = a.faults;
        for &fi in &self.fault_order[first as usize..end as usize] {
            let f = &mut self.faults[fi as usize];
            if k < f.onset || f.end.is_some_and(|e| k >= e) {
                continue;
            }
            let err = match f.kind {
                FaultKind::Actuator => (f_a_hat[f.component] - f_a[f.component]).abs(),
                FaultKind::Sensor => (f_s_hat[f.component] - f_s[f.component]).abs(),
            };
            f.all.add(err);
            if k >= f.onset + FAULT_SETTLE_STEPS {
                f.settled.add(err);
            }
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Options {
    pub feedforward: bool,
    pub prediction: bool,
    pub delay_compensation: bool,
    pub ftc: bool,
    /// `control.packet_inputs`: "held" or "sequence".
    #[serde(default = "held")]
    pub packet_inputs: String,
}

/// A number, or NaN for JSON's null (serde_json writes NaN as null).
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn held() -> String {
    "held".into()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RadiiOut {
    pub observer: f64,
    pub controller: f64,
    pub consensus: f64,
    pub consensus_at_c_1: f64,
    /// The networked loop, worst constant delay pair (docs/model.md).
    /// null in JSON (NaN here) with `network_certificate: false`.
    #[serde(deserialize_with = "nan_if_null")]
    pub network: f64,
    /// That pair, [tau_s, tau_a].
    pub network_pair: [u32; 2],
    /// Per-step growth under the scenario's random network (certify.rs).
    #[serde(deserialize_with = "nan_if_null")]
    pub network_random: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Overall {
    pub follower_transmissions: u64,
    pub follower_steps: u64,
    /// follower_transmissions / follower_steps.
    pub transmission_rate: f64,
    pub leader_transmissions: u64,
    pub control_packets: u64,
    pub control_rate: f64,
    pub rms_tracking_error: Option<f64>,
    pub max_tracking_error: Option<f64>,
    pub rms_tracking_error_settled: Option<f64>,
    pub max_tracking_error_settled: Option<f64>,
    pub dropped_packets: u64,
    pub duplicated_packets: u64,
    pub stalls: u64,
    pub sensor_arrivals: ArrivalCounts,
    pub actuator_arrivals: ArrivalCounts,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentSummary {
    pub agent: usize,
    pub name: String,
    pub trigger_law: String,
    pub transmissions: u64,
    pub transmission_rate: f64,
    pub stalls: u64,
    pub rms_tracking_error: Option<f64>,
    pub max_tracking_error: Option<f64>,
    pub rms_tracking_error_settled: Option<f64>,
    pub max_tracking_error_settled: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FaultSummary {
    pub name: String,
    pub agent: usize,
    pub kind: String,
    pub component: usize,
    pub shape: String,
    pub onset: u64,
    pub end: Option<u64>,
    /// |f_hat - f| over onset <= k < end.
    pub rms_error: Option<f64>,
    pub max_error: Option<f64>,
    /// The same from onset + FAULT_SETTLE_STEPS.
    pub rms_error_settled: Option<f64>,
    pub max_error_settled: Option<f64>,
    /// At the last step of the window.
    pub final_error: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LinkSummary {
    pub channel: String,
    pub from: usize,
    pub to: usize,
    pub sent: u64,
    #[serde(default)]
    pub dropped: u64,
    pub duplicated: u64,
    pub reordered: u64,
    /// delay_histogram[tau] = copies delivered after tau steps.
    pub delay_histogram: Vec<u64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub scenario: String,
    pub steps: u64,
    pub agents: usize,
    pub followers: usize,
    pub settle_step: u64,
    #[serde(default)]
    pub fault_settle_steps: u64,
    pub tau_bar: u32,
    pub seed: u64,
    pub options: Options,
    pub coupling: f64,
    pub coupling_mode: String,
    pub spectral_radii: RadiiOut,
    /// The run ended early: a state or estimate was not finite or above
    /// 1e12 (divergence.rs) at `diverged_at_step`.
    #[serde(default)]
    pub diverged: bool,
    #[serde(default)]
    pub diverged_at_step: Option<u64>,
    pub overall: Overall,
    pub per_agent: Vec<AgentSummary>,
    #[serde(default)]
    pub faults: Vec<FaultSummary>,
    #[serde(default)]
    pub links: Vec<LinkSummary>,
}

/// What a run counted, besides the metrics: the inputs of a summary.
#[derive(Debug, Clone, Default)]
pub struct RunCounts {
    pub steps: u64,
    /// (transmissions, stalls) per agent.
    pub triggers: Vec<(u64, u64)>,
    pub links: Vec<LinkSummary>,
    pub control_packets: u64,
    pub sensor_arrivals: ArrivalCounts,
    pub actuator_arrivals: ArrivalCounts,
    /// The step at which the loop diverged (the run ended after it).
    pub diverged: Option<u64>,
}

impl LinkSummary {
    pub fn from_link(l: &netsim_node::Link) -> LinkSummary {
        LinkSummary {
            channel: l.channel.name().to_string(),
            from: l.from,
            to: l.to,
            sent: l.stats.sent,
            dropped: l.stats.dropped,
            duplicated: l.stats.duplicated,
            reordered: l.stats.reordered,
            delay_histogram: l.stats.delay_histogram.clone(),
        }
    }
}

impl Summary {
    pub(crate) fn build<D: Dim + Copy>(sc: &Scenario, sim: &Sim<D>) -> Summary
    where
        DefaultAllocator: Allocator<D, D> + Allocator<D>,
    {
        let counts = RunCounts {
            steps: sim.steps_run(),
            triggers: sim.trigger_counts(),
            links: sim
                .relay
                .network()
                .links()
                .map(LinkSummary::from_link)
                .collect(),
            control_packets: sim.control_packets(),
            sensor_arrivals: sim.sensor_arrivals(),
            actuator_arrivals: sim.actuator_arrivals(),
            diverged: sim.watch.diverged,
        };
        Summary::from_parts(sc, &sim.metrics, &counts)
    }

    /// The summary of a run from its metrics and counts (the reference
    /// simulation and the launcher, from what it received over DDS).
    pub fn from_parts(sc: &Scenario, m: &Metrics, c: &RunCounts) -> Summary {
        let steps = c.steps;
        let counts = &c.triggers;
        let rate = |n: u64, d: u64| if d == 0 { 0.0 } else { n as f64 / d as f64 };
        let per_agent: Vec<AgentSummary> = (0..sc.dims.agents())
            .map(|i| AgentSummary {
                agent: i,
                name: ftc_params::agent_name(i),
                trigger_law: sc.trigger[i].law.name().to_string(),
                transmissions: counts[i].0,
                transmission_rate: rate(counts[i].0, steps),
                stalls: counts[i].1,
                rms_tracking_error: m.agents[i].track.rms(),
                max_tracking_error: m.agents[i].track.max(),
                rms_tracking_error_settled: m.agents[i].settled.rms(),
                max_tracking_error_settled: m.agents[i].settled.max(),
            })
            .collect();
        let pool = |peaks: &mut dyn Iterator<Item = &Peak>| -> (Option<f64>, Option<f64>) {
            let mut all = Peak::default();
            for a in peaks.skip(1) {
                all.sumsq += a.sumsq;
                all.count += a.count;
                if a.count > 0 && (a.max > all.max || a.max.is_nan()) {
                    all.max = a.max;
                }
            }
            (all.rms(), all.max())
        };
        let (rms_all, max_all) = pool(&mut m.agents.iter().map(|a| &a.track));
        let (rms_set, max_set) = pool(&mut m.agents.iter().map(|a| &a.settled));
        let links = c.links.clone();
        let follower_tx: u64 = counts[1..].iter().map(|c| c.0).sum();
        let follower_steps = steps * sc.dims.followers as u64;
        Summary {
            scenario: sc.name.clone(),
            steps,
            agents: sc.dims.agents(),
            followers: sc.dims.followers,
            settle_step: sc.settle_step,
            fault_settle_steps: FAULT_SETTLE_STEPS,
            tau_bar: sc.network.tau_bar,
            seed: sc.network.seed,
            options: Options {
                feedforward: sc.control.feedforward,
                prediction: sc.control.prediction,
                delay_compensation: sc.control.delay_compensation,
                ftc: sc.control.ftc,
                packet_inputs: sc.control.packet_inputs.name().into(),
            },
            coupling: sc.coupling,
            coupling_mode: match sc.coupling_mode {
                CouplingMode::Auto => "auto".into(),
                CouplingMode::Fixed(_) => "fixed".into(),
            },
            spectral_radii: RadiiOut {
                observer: sc.radii.observer,
                controller: sc.radii.controller,
                consensus: sc.radii.consensus,
                consensus_at_c_1: sc.radii.consensus_c1,
                network: sc.radii.network,
                network_pair: [sc.radii.network_pair.sensor, sc.radii.network_pair.actuator],
                network_random: crate::certify::network_random(sc),
            },
            diverged: c.diverged.is_some(),
            diverged_at_step: c.diverged,
            overall: Overall {
                follower_transmissions: follower_tx,
                follower_steps,
                transmission_rate: rate(follower_tx, follower_steps),
                leader_transmissions: counts[0].0,
                control_packets: c.control_packets,
                control_rate: rate(c.control_packets, follower_steps),
                rms_tracking_error: rms_all,
                max_tracking_error: max_all,
                rms_tracking_error_settled: rms_set,
                max_tracking_error_settled: max_set,
                dropped_packets: links.iter().map(|l| l.dropped).sum(),
                duplicated_packets: links.iter().map(|l| l.duplicated).sum(),
                stalls: counts.iter().map(|c| c.1).sum(),
                sensor_arrivals: c.sensor_arrivals.clone(),
                actuator_arrivals: c.actuator_arrivals.clone(),
            },
            per_agent,
            faults: sc
                .faults
                .iter()
                .zip(&m.faults)
                .map(|(f, a)| FaultSummary {
                    name: f.name.clone(),
                    agent: a.agent,
                    kind: a.kind.name().to_string(),
                    component: a.component,
                    shape: f.shape.name().to_string(),
                    onset: a.onset,
                    end: a.end,
                    rms_error: a.all.peak.rms(),
                    max_error: a.all.peak.max(),
                    rms_error_settled: a.settled.peak.rms(),
                    max_error_settled: a.settled.peak.max(),
                    final_error: (a.all.peak.count > 0).then_some(a.all.last),
                })
                .collect(),
            links,
        }
    }

    /// A short human-readable table.
    pub fn table(&self) -> String {
        let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
        let mut s = String::new();
        let r = &self.spectral_radii;
        // Not computed (network_certificate: false): said so, not "NaN".
        let network = if r.network.is_finite() {
            format!(
                "networked loop {:.4} at (tau_s, tau_a) = ({}, {}), under the random network {:.4}",
                r.network, r.network_pair[0], r.network_pair[1], r.network_random
            )
        } else {
            "networked loop not certified (network_certificate: false)".to_string()
        };
        s += &format!(
            "scenario {}: {} steps, {} followers, c = {} ({}), radii: observer {:.4}, A-BK {:.4}, consensus {:.4} (c = 1: {:.4}), {network}\n",
            self.scenario,
            self.steps,
            self.followers,
            self.coupling,
            self.coupling_mode,
            r.observer,
            r.controller,
            r.consensus,
            r.consensus_at_c_1,
        );
        s += "agent        law         tx   rate    rms err  max err  max err k>=settle  stalls\n";
        for a in &self.per_agent {
            s += &format!(
                "{:<12} {:<10} {:>4} {:>6.1}%  {:>8} {:>8} {:>8}           {}\n",
                a.name,
                a.trigger_law,
                a.transmissions,
                100.0 * a.transmission_rate,
                f(a.rms_tracking_error),
                f(a.max_tracking_error),
                f(a.max_tracking_error_settled),
                a.stalls
            );
        }
        let o = &self.overall;
        s += &format!(
            "followers: {} transmissions in {} follower-steps ({:.1}%), {} control packets, {} dropped; tracking error rms {} max {}, after k >= {}: max {}\n",
            o.follower_transmissions,
            o.follower_steps,
            100.0 * o.transmission_rate,
            o.control_packets,
            o.dropped_packets,
            f(o.rms_tracking_error),
            f(o.max_tracking_error),
            self.settle_step,
            f(o.max_tracking_error_settled)
        );
        for fs in &self.faults {
            s += &format!(
                "fault {} ({} {} on {}, from k = {}): estimate error rms {}, after {} steps max {}, final {}\n",
                fs.name,
                fs.shape,
                fs.kind,
                ftc_params::agent_name(fs.agent),
                fs.onset,
                f(fs.rms_error),
                self.fault_settle_steps,
                f(fs.max_error_settled),
                f(fs.final_error)
            );
        }
        if o.stalls > 0 {
            s += &format!(
                "warning: {} trigger stall(s): an agent stayed silent with ||e|| above eps (see docs/model.md, 'Why the paper law stalls')\n",
                o.stalls
            );
        }
        s
    }
}
