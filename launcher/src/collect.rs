//! What `ftc launch` receives over DDS, assembled into the same
//! `trajectory.csv` and `summary.json` the reference simulation writes.

use std::collections::BTreeMap;

use ftc_msgs::diagnostic_msgs::DiagnosticStatus;
use ftc_msgs::ftc_msgs::{AgentOutput, AgentState, Estimate, LinkStatsArray, TriggerStatus};
use ftc_params::Scenario;
use ftc_rosnode::diag::value_of;
use ftc_sim::divergence::{Event, Watch};
use ftc_sim::summary::{LinkSummary, Metrics, RunCounts};
use ftc_sim::{ArrivalCounts, Row, Summary};

/// Every number finite (the nodes refuse NaN and inf, so a row with one is
/// not theirs).
fn finite(vs: &[&[f64]]) -> bool {
    vs.iter().all(|v| v.iter().all(|x| x.is_finite()))
}

#[derive(Default, Clone)]
struct Cell {
    state: Option<AgentState>,
    output: Option<AgentOutput>,
    estimate: Option<Estimate>,
    trigger: Option<TriggerStatus>,
}

impl Cell {
    fn complete(&self) -> bool {
        self.state.is_some()
            && self.output.is_some()
            && self.estimate.is_some()
            && self.trigger.is_some()
    }
}

/// Rows by step and agent, the relay's last statistics, each node's last
/// diagnostics.
pub struct Collector {
    agents: usize,
    steps: u64,
    cells: Vec<Cell>,
    complete: usize,
    /// Complete rows per step, and how many leading steps are complete.
    per_step: Vec<u32>,
    prefix: u64,
    dims: ftc_params::Dims,
    /// Messages refused: wrong lengths, steps outside the run, a second
    /// message for a filled cell that differs from the first.
    pub rejected: u64,
    pub links: Option<LinkStatsArray>,
    pub diagnostics: BTreeMap<String, DiagnosticStatus>,
    /// Steps already seen by the divergence watch, and the step that
    /// diverged (the outputs end with it).
    watched: u64,
    pub diverged: Option<u64>,
}

impl Collector {
    pub fn new(sc: &Scenario) -> Collector {
        let agents = sc.dims.agents();
        Collector {
            agents,
            steps: sc.steps,
            cells: vec![Cell::default(); agents * sc.steps as usize],
            complete: 0,
            per_step: vec![0; sc.steps as usize],
            prefix: 0,
            dims: sc.dims,
            rejected: 0,
            links: None,
            diagnostics: BTreeMap::new(),
            watched: 0,
            diverged: None,
        }
    }

    fn cell(&mut self, step: u64, agent: usize) -> Option<&mut Cell> {
        if step >= self.steps || agent >= self.agents {
            return None;
        }
        self.cells.get_mut(step as usize * self.agents + agent)
    }

    /// Files one message into its cell. The first message of a cell wins
    /// (a copy is dropped; a different one is refused and counted), so a
    /// late or forged message cannot overwrite a row.
    fn update<T: PartialEq>(
        &mut self,
        step: u64,
        agent: usize,
        ok: bool,
        m: T,
        slot: impl FnOnce(&mut Cell) -> &mut Option<T>,
    ) {
        let Some(c) = (if ok { self.cell(step, agent) } else { None }) else {
            self.rejected += 1;
            return;
        };
        let was = c.complete();
        let s = slot(c);
        match s {
            Some(old) => {
                if *old != m {
                    self.rejected += 1;
                }
                return;
            }
            None => *s = Some(m),
        }
        if !was && c.complete() {
            self.complete += 1;
            self.per_step[step as usize] += 1;
            while self.prefix < self.steps
                && self.per_step[self.prefix as usize] as usize == self.agents
            {
                self.prefix += 1;
            }
        }
    }

    /// Steps 0..n are complete (every agent's row): n.
    pub fn complete_steps(&self) -> u64 {
        self.prefix
    }

    pub fn state(&mut self, agent: usize, m: AgentState) {
        let d = self.dims;
        let ok = m.x.len() == d.n
            && m.f_a.len() == d.qa
            && m.f_s.len() == d.qs
            && finite(&[&m.x, &m.f_a, &m.f_s]);
        self.update(m.step, agent, ok, m, |c| &mut c.state);
    }
    pub fn output(&mut self, agent: usize, m: AgentOutput) {
        let d = self.dims;
        let ok = m.y.len() == d.p && m.u.len() == d.m && finite(&[&m.y, &m.u]);
        self.update(m.step, agent, ok, m, |c| &mut c.output);
    }
    pub fn estimate(&mut self, agent: usize, m: Estimate) {
        let d = self.dims;
        let ok = m.x_hat.len() == d.n
            && m.f_a_hat.len() == d.qa
            && m.f_s_hat.len() == d.qs
            && m.residual.len() == d.p
            && finite(&[&m.x_hat, &m.f_a_hat, &m.f_s_hat, &m.residual]);
        self.update(m.step, agent, ok, m, |c| &mut c.estimate);
    }
    pub fn trigger(&mut self, agent: usize, m: TriggerStatus) {
        let ok = m.err_norm.is_finite() && m.sigma.is_finite();
        self.update(m.step, agent, ok, m, |c| &mut c.trigger);
    }

    /// Applies the divergence watch (the rule of `ftc sim`, in its order:
    /// step by step, leader first) to the complete steps it has not seen.
    pub fn watch(&mut self, w: &mut Watch) -> Vec<Event> {
        let mut events = Vec::new();
        while self.watched < self.prefix && self.diverged.is_none() {
            let k = self.watched;
            let leader = self.at(k, 0).state.as_ref().map(|s| s.x.clone());
            for i in 0..self.agents {
                let (Some(row), Some(x0)) = (self.row(k, i), &leader) else {
                    break;
                };
                let track = if i == 0 { 0.0 } else { distance(row.x, x0) };
                if let Some(e) = w.observe(&row, track) {
                    events.push(e);
                }
            }
            self.diverged = w.diverged;
            self.watched += 1;
        }
        events
    }

    /// The row of agent i at step k, if complete.
    fn row(&self, k: u64, i: usize) -> Option<Row<'_>> {
        let c = self.at(k, i);
        let (Some(s), Some(o), Some(e), Some(t)) = (&c.state, &c.output, &c.estimate, &c.trigger)
        else {
            return None;
        };
        Some(Row {
            step: k,
            agent: i,
            x: &s.x,
            y: &o.y,
            u: &o.u,
            x_hat: &e.x_hat,
            f_a: &s.f_a,
            f_a_hat: &e.f_a_hat,
            f_s: &s.f_s,
            f_s_hat: &e.f_s_hat,
            triggered: t.fired,
            sigma: t.sigma,
            err_norm: t.err_norm,
        })
    }

    /// Whether any message of any row has come in (an agent, observer or
    /// controller has run a step).
    pub fn any_row(&self) -> bool {
        self.cells.iter().any(|c| {
            c.state.is_some() || c.output.is_some() || c.estimate.is_some() || c.trigger.is_some()
        })
    }

    /// Rows still missing.
    pub fn missing(&self) -> usize {
        self.cells.len() - self.complete
    }

    fn at(&self, k: u64, agent: usize) -> &Cell {
        &self.cells[k as usize * self.agents + agent]
    }

    /// The `-p resume.*` arguments that let a respawned node of `role` for
    /// `agent` continue exactly after the last step it completed (as far as
    /// this collector has seen), or nothing if it had completed none.
    pub fn resume_args(
        &self,
        role: ftc_rosnode::Role,
        agent: Option<usize>,
        closed: Option<u64>,
    ) -> Vec<String> {
        use ftc_rosnode::resume::encode;
        use ftc_rosnode::Role;
        match (role, agent) {
            (Role::Agent, Some(i)) => self.agent_resume(i).map(|r| encode(&r)),
            (Role::Observer, Some(i)) => self.observer_resume(i).map(|r| encode(&r)),
            (Role::Controller, _) | (Role::Netsim, _) => {
                closed.map(|step| encode(&controller_node::machine::Resume { step }))
            }
            _ => None,
        }
        .unwrap_or_default()
    }

    /// Agent i's state, input and fault of its last step with both rows.
    fn agent_resume(&self, i: usize) -> Option<agent_node::machine::Resume> {
        let s = (0..self.steps)
            .rev()
            .find(|&k| self.at(k, i).state.is_some() && self.at(k, i).output.is_some())?;
        let c = self.at(s, i);
        let (st, out) = (c.state.as_ref()?, c.output.as_ref()?);
        Some(agent_node::machine::Resume {
            step: s,
            x: st.x.clone(),
            f_a: st.f_a.clone(),
            u: out.u.clone(),
        })
    }

    /// Observer i's last estimate and trigger, and its last packet.
    fn observer_resume(&self, i: usize) -> Option<observer_node::machine::Resume> {
        let s = (0..self.steps).rev().find(|&k| {
            let c = self.at(k, i);
            c.estimate.is_some() && c.trigger.is_some() && c.output.is_some()
        })?;
        let kt = (0..=s)
            .rev()
            .find(|&k| self.at(k, i).trigger.as_ref().is_some_and(|t| t.fired))?;
        let c = self.at(s, i);
        let (e, t, o) = (
            c.estimate.as_ref()?,
            c.trigger.as_ref()?,
            c.output.as_ref()?,
        );
        let ct = self.at(kt, i);
        let (et, ot) = (ct.estimate.as_ref()?, ct.output.as_ref()?);
        let in_stall =
            (kt + 1..=s).any(|k| self.at(k, i).trigger.as_ref().is_some_and(|t| t.stall));
        Some(observer_node::machine::Resume {
            step: s,
            x_hat: e.x_hat.clone(),
            f_a_hat: e.f_a_hat.clone(),
            f_s_hat: e.f_s_hat.clone(),
            y: o.y.clone(),
            u: o.u.clone(),
            sigma: t.sigma,
            err_norm: t.err_norm,
            last_fire: kt,
            ref_x_hat: et.x_hat.clone(),
            ref_f_a_hat: et.f_a_hat.clone(),
            ref_u: ot.u.clone(),
            in_stall,
        })
    }

    /// Which agents' nodes have not delivered their rows of step k.
    pub fn late_nodes(&self, k: u64) -> Vec<String> {
        let mut out = Vec::new();
        for i in 0..self.agents {
            if let Some(c) = self.cells.get(k as usize * self.agents + i) {
                let ns = ftc_params::agent_namespace(i);
                if c.state.is_none() || c.output.is_none() {
                    out.push(format!("{ns}/agent"));
                }
                if c.estimate.is_none() || c.trigger.is_none() {
                    out.push(format!("{ns}/observer"));
                }
            }
        }
        if out.is_empty() {
            out.push("/netsim or a controller".to_string());
        }
        out
    }

    /// The first missing (step, agent, what).
    pub fn first_missing(&self) -> Option<(u64, usize, &'static str)> {
        self.cells
            .iter()
            .enumerate()
            .find(|(_, c)| !c.complete())
            .map(|(i, c)| {
                let what = if c.state.is_none() {
                    "state"
                } else if c.output.is_none() {
                    "output"
                } else if c.estimate.is_none() {
                    "estimate"
                } else {
                    "trigger"
                };
                ((i / self.agents) as u64, i % self.agents, what)
            })
    }

    /// The trajectory.csv text and the summary, from complete rows.
    pub fn finish(&self, sc: &Scenario) -> (String, Summary) {
        let d = sc.dims;
        let mut csv = ftc_sim::output::trajectory_header(&d);
        csv.push('\n');
        let mut metrics = Metrics::new(sc);
        let mut triggers = vec![(0u64, 0u64); self.agents];
        let mut steps_seen = 0;
        // A diverged run ends with the step that diverged.
        let last = self
            .diverged
            .map_or(self.steps, |d| (d + 1).min(self.steps));
        for k in 0..last {
            let Some(leader) = self.at(k, 0).state.as_ref() else {
                break;
            };
            let leader_x = leader.x.clone();
            let mut all = true;
            for (i, tr) in triggers.iter_mut().enumerate() {
                let Some(row) = self.row(k, i) else {
                    all = false;
                    break;
                };
                ftc_sim::output::format_row(&mut csv, &row);
                csv.push('\n');
                let track = if i == 0 {
                    0.0
                } else {
                    distance(row.x, &leader_x)
                };
                metrics.observe(k, i, track, row.f_a, row.f_s, row.f_a_hat, row.f_s_hat);
                if row.triggered {
                    tr.0 += 1;
                }
                if self.at(k, i).trigger.as_ref().is_some_and(|t| t.stall) {
                    tr.1 += 1;
                }
            }
            if !all {
                break;
            }
            steps_seen = k + 1;
        }
        let links: Vec<LinkSummary> = self
            .links
            .as_ref()
            .map(|l| {
                l.links
                    .iter()
                    .map(|s| LinkSummary {
                        channel: s.channel.clone(),
                        from: s.from_agent as usize,
                        to: s.to_agent as usize,
                        sent: s.sent,
                        dropped: s.dropped,
                        duplicated: s.duplicated,
                        reordered: s.reordered,
                        delay_histogram: s.delay_histogram.clone(),
                    })
                    .collect()
            })
            .unwrap_or_default();
        let control_packets = links
            .iter()
            .filter(|l| l.channel == "actuator")
            .map(|l| l.sent)
            .sum();
        let arrivals = |role: &str| {
            let mut a = ArrivalCounts::default();
            for (name, st) in &self.diagnostics {
                if name.ends_with(role) {
                    a.accepted += value_of(st, "arrivals_accepted").unwrap_or(0);
                    a.stale += value_of(st, "arrivals_stale").unwrap_or(0);
                    a.duplicate += value_of(st, "arrivals_duplicate").unwrap_or(0);
                    a.refused += value_of(st, "arrivals_refused").unwrap_or(0);
                }
            }
            a
        };
        let counts = RunCounts {
            steps: steps_seen,
            triggers,
            links,
            control_packets,
            sensor_arrivals: arrivals("/controller"),
            actuator_arrivals: arrivals("/agent"),
            diverged: self.diverged,
        };
        (csv, Summary::from_parts(sc, &metrics, &counts))
    }
}

/// ||a - b||, summed in index order from 0 (as the simulation's
/// `metric_distance` on padded vectors, so the bits agree).
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0, |acc, (x, y)| acc + (x - y) * (x - y))
        .sqrt()
}
