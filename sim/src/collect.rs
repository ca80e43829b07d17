//! The collector's row assembly (what `ftc launch` makes of the rows the
//! nodes publish), with no transport: rows are filed by step and agent as
//! they come, in any order; the first row of a cell wins (a copy is
//! dropped, a different one is refused and counted); complete steps feed
//! the divergence watch; the end gives the same `trajectory.csv` and
//! `summary.json` as [`crate::run`]. The launcher turns the messages into
//! these rows (`launcher/src/collect.rs`).

use agent_node::machine::{OutputRow, StateRow};
use observer_node::machine::{EstimateRow, TriggerRow};

use crate::divergence::{Event, Watch};
use crate::summary::{LinkSummary, Metrics, RunCounts};
use crate::{ArrivalCounts, Row, Summary};
use ftc_params::{Dims, Scenario};

/// Every number finite (the nodes refuse NaN and inf, so a row with one is
/// not theirs).
fn finite(vs: &[&[f64]]) -> bool {
    vs.iter().all(|v| v.iter().all(|x| x.is_finite()))
}

/// The four rows of one agent at one step.
#[derive(Debug, Default, Clone)]
pub struct Cell {
    pub state: Option<StateRow>,
    pub output: Option<OutputRow>,
    pub estimate: Option<EstimateRow>,
    pub trigger: Option<TriggerRow>,
}

impl Cell {
    /// The row of agent `agent` at step `step`, if all four are in.
    pub fn row(&self, step: u64, agent: usize) -> Option<Row<'_>> {
        let (Some(s), Some(o), Some(e), Some(t)) =
            (&self.state, &self.output, &self.estimate, &self.trigger)
        else {
            return None;
        };
        Some(Row {
            step,
            agent,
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

    fn complete(&self) -> bool {
        self.state.is_some()
            && self.output.is_some()
            && self.estimate.is_some()
            && self.trigger.is_some()
    }
}

/// What the relay and the receivers said at the end of a run (from its
/// statistics and the nodes' last /diagnostics).
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    pub links: Vec<LinkSummary>,
    /// The controllers' arrivals (the sensor channel).
    pub sensor_arrivals: ArrivalCounts,
    /// The agents' arrivals (the actuator channel).
    pub actuator_arrivals: ArrivalCounts,
}

/// Rows by step and agent.
pub struct Rows {
    agents: usize,
    steps: u64,
    dims: Dims,
    cells: Vec<Cell>,
    complete: usize,
    /// Complete rows per step, and how many leading steps are complete.
    per_step: Vec<u32>,
    prefix: u64,
    /// Rows refused: wrong lengths, not finite, steps outside the run, a
    /// second row for a filled cell that differs from the first.
    rejected: u64,
    /// Steps already seen by the divergence watch, and the step that
    /// diverged (the outputs end with it).
    watched: u64,
    diverged: Option<u64>,
}

impl Rows {
    pub fn new(sc: &Scenario) -> Rows {
        let agents = sc.dims.agents();
        Rows {
            agents,
            steps: sc.steps,
            dims: sc.dims,
            cells: vec![Cell::default(); agents * sc.steps as usize],
            complete: 0,
            per_step: vec![0; sc.steps as usize],
            prefix: 0,
            rejected: 0,
            watched: 0,
            diverged: None,
        }
    }

    fn cell_mut(&mut self, step: u64, agent: usize) -> Option<&mut Cell> {
        if step >= self.steps || agent >= self.agents {
            return None;
        }
        self.cells.get_mut(step as usize * self.agents + agent)
    }

    /// Files one row into its cell (see the module's rules).
    fn update<T: PartialEq>(
        &mut self,
        step: u64,
        agent: usize,
        ok: bool,
        m: T,
        slot: impl FnOnce(&mut Cell) -> &mut Option<T>,
    ) {
        let Some(c) = (if ok { self.cell_mut(step, agent) } else { None }) else {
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

    pub fn state(&mut self, agent: usize, m: StateRow) {
        let d = self.dims;
        let ok = m.x.len() == d.n
            && m.f_a.len() == d.qa
            && m.f_s.len() == d.qs
            && finite(&[&m.x, &m.f_a, &m.f_s]);
        self.update(m.step, agent, ok, m, |c| &mut c.state);
    }

    pub fn output(&mut self, agent: usize, m: OutputRow) {
        let d = self.dims;
        let ok = m.y.len() == d.p && m.u.len() == d.m && finite(&[&m.y, &m.u]);
        self.update(m.step, agent, ok, m, |c| &mut c.output);
    }

    pub fn estimate(&mut self, agent: usize, m: EstimateRow) {
        let d = self.dims;
        let ok = m.x_hat.len() == d.n
            && m.f_a_hat.len() == d.qa
            && m.f_s_hat.len() == d.qs
            && m.residual.len() == d.p
            && finite(&[&m.x_hat, &m.f_a_hat, &m.f_s_hat, &m.residual]);
        self.update(m.step, agent, ok, m, |c| &mut c.estimate);
    }

    pub fn trigger(&mut self, agent: usize, m: TriggerRow) {
        let ok = m.err_norm.is_finite() && m.sigma.is_finite();
        self.update(m.step, agent, ok, m, |c| &mut c.trigger);
    }

    /// A message refused before it became a row (by the transport).
    pub fn reject(&mut self) {
        self.rejected += 1;
    }

    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    pub fn diverged(&self) -> Option<u64> {
        self.diverged
    }

    /// Steps 0..n are complete (every agent's row): n.
    pub fn complete_steps(&self) -> u64 {
        self.prefix
    }

    /// Whether any row has come in (an agent or observer has run a step).
    pub fn any_row(&self) -> bool {
        self.cells.iter().any(|c| {
            c.state.is_some() || c.output.is_some() || c.estimate.is_some() || c.trigger.is_some()
        })
    }

    /// Rows still missing.
    pub fn missing(&self) -> usize {
        self.cells.len() - self.complete
    }

    /// Agent `agent`'s rows of step `k`.
    pub fn at(&self, k: u64, agent: usize) -> &Cell {
        &self.cells[k as usize * self.agents + agent]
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
        self.at(k, i).row(k, i)
    }

    /// Agent i's state, input and fault of its last step with both rows:
    /// what a respawned agent continues from.
    pub fn agent_resume(&self, i: usize) -> Option<agent_node::machine::Resume> {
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

    /// Observer i's last estimate and trigger, and its last packet: what a
    /// respawned observer continues from.
    pub fn observer_resume(&self, i: usize) -> Option<observer_node::machine::Resume> {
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
    pub fn finish(&self, sc: &Scenario, report: RunReport) -> (String, Summary) {
        let d = sc.dims;
        let mut csv = crate::output::trajectory_header(&d);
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
                crate::output::format_row(&mut csv, &row);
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
        let control_packets = report
            .links
            .iter()
            .filter(|l| l.channel == "actuator")
            .map(|l| l.sent)
            .sum();
        let counts = RunCounts {
            steps: steps_seen,
            triggers,
            links: report.links,
            control_packets,
            sensor_arrivals: report.sensor_arrivals,
            actuator_arrivals: report.actuator_arrivals,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::CsvRecorder;
    use crate::Recorder;
    use ftc_params::rng::Rng;

    /// The rows of a run as the nodes would publish them.
    struct Published {
        csv: CsvRecorder,
        rows: Vec<(usize, Cell)>,
        p: usize,
    }

    impl Recorder for Published {
        fn row(&mut self, r: &Row<'_>) {
            self.csv.row(r);
            let cell = Cell {
                state: Some(StateRow {
                    step: r.step,
                    x: r.x.to_vec(),
                    f_a: r.f_a.to_vec(),
                    f_s: r.f_s.to_vec(),
                }),
                output: Some(OutputRow {
                    step: r.step,
                    y: r.y.to_vec(),
                    u: r.u.to_vec(),
                    control_stamp: -1,
                    control_index: -1,
                    control_sequence: vec![],
                }),
                estimate: Some(EstimateRow {
                    step: r.step,
                    x_hat: r.x_hat.to_vec(),
                    f_a_hat: r.f_a_hat.to_vec(),
                    f_s_hat: r.f_s_hat.to_vec(),
                    residual: vec![0.0; self.p],
                }),
                trigger: Some(TriggerRow {
                    step: r.step,
                    fired: r.triggered,
                    err_norm: r.err_norm,
                    threshold: 0.0,
                    sigma: r.sigma,
                    silent_steps: 0,
                    stall: false,
                }),
            };
            self.rows.push((r.agent, cell));
        }
        fn stall(&mut self, step: u64, agent: usize, silent: u64, err: f64) {
            self.csv.stall(step, agent, silent, err);
        }
    }

    fn shuffle<T>(v: &mut [T], rng: &mut Rng) {
        for i in (1..v.len()).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }

    /// Any order, copies and garbage in; the same trajectory.csv and
    /// summary.json as the run out.
    #[test]
    fn rows_in_any_order_give_the_runs_trajectory_and_summary() {
        let mut stalls = 0;
        for (file, seed) in [
            ("paper.yaml", 1),
            ("general.yaml", 2),
            ("paper_tuned.yaml", 3),
            ("paper_as_printed.yaml", 4),
        ] {
            let mut sc = ftc_params::testing::shipped(file);
            sc.steps = sc.steps.min(300);
            let mut rec = Published {
                csv: CsvRecorder::new(&sc.dims),
                rows: Vec::new(),
                p: sc.dims.p,
            };
            let summary = crate::run(&sc, &mut rec);
            assert!(rec
                .rows
                .iter()
                .any(|(_, c)| c.trigger.as_ref().unwrap().fired));
            // The trigger row of a step where a stall starts says so.
            stalls += rec.csv.stalls.len();
            for &(step, agent, _, _) in &rec.csv.stalls {
                let (_, c) = rec
                    .rows
                    .iter_mut()
                    .find(|(i, c)| *i == agent && c.state.as_ref().unwrap().step == step)
                    .unwrap();
                c.trigger.as_mut().unwrap().stall = true;
            }
            // Each of the four rows of a cell on its own, shuffled, every
            // tenth sent twice.
            let mut msgs: Vec<(usize, Cell)> = Vec::new();
            for (i, c) in &rec.rows {
                let one = |f: &dyn Fn(&mut Cell)| {
                    let mut d = Cell::default();
                    f(&mut d);
                    (*i, d)
                };
                msgs.push(one(&|d| d.state = c.state.clone()));
                msgs.push(one(&|d| d.output = c.output.clone()));
                msgs.push(one(&|d| d.estimate = c.estimate.clone()));
                msgs.push(one(&|d| d.trigger = c.trigger));
            }
            let copies: Vec<_> = msgs.iter().step_by(10).cloned().collect();
            msgs.extend(copies);
            let mut rng = Rng::new(seed);
            shuffle(&mut msgs, &mut rng);
            let mut rows = Rows::new(&sc);
            let d = sc.dims;
            // Garbage: a forged state for a filled cell, wrong lengths, NaN,
            // a step past the end, an unknown agent.
            let forged = |step| StateRow {
                step,
                x: vec![9.0; d.n],
                f_a: vec![0.0; d.qa],
                f_s: vec![0.0; d.qs],
            };
            let fill = |rows: &mut Rows, (i, c): (usize, Cell)| {
                if let Some(m) = c.state {
                    rows.state(i, m);
                }
                if let Some(m) = c.output {
                    rows.output(i, m);
                }
                if let Some(m) = c.estimate {
                    rows.estimate(i, m);
                }
                if let Some(m) = c.trigger {
                    rows.trigger(i, m);
                }
            };
            let half = msgs.len() / 2;
            let mut it = msgs.into_iter();
            for m in it.by_ref().take(half) {
                fill(&mut rows, m);
            }
            assert!(rows.missing() > 0);
            let mut bad = forged(0);
            bad.x.push(1.0);
            rows.state(1, bad);
            let mut nan = forged(1);
            nan.x[0] = f64::NAN;
            rows.state(1, nan);
            rows.state(1, forged(sc.steps));
            rows.state(d.agents(), forged(0));
            for m in it {
                fill(&mut rows, m);
            }
            rows.state(1, forged(3));
            assert_eq!(rows.rejected(), 5, "{file}");
            assert_eq!(rows.missing(), 0);
            assert_eq!(rows.complete_steps(), sc.steps);
            let mut watch = crate::divergence::Watch::new(&sc);
            rows.watch(&mut watch);
            let report = RunReport {
                links: summary.links.clone(),
                sensor_arrivals: summary.overall.sensor_arrivals.clone(),
                actuator_arrivals: summary.overall.actuator_arrivals.clone(),
            };
            let (csv, got) = rows.finish(&sc, report);
            assert_eq!(csv, rec.csv.trajectory, "{file}");
            assert_eq!(
                serde_json::to_string(&got).unwrap(),
                serde_json::to_string(&summary).unwrap(),
                "{file}"
            );
        }
        assert!(stalls > 3, "{stalls} stalls");
    }

    #[test]
    fn late_nodes_first_missing_and_resume_name_what_is_there() {
        let mut sc = ftc_params::testing::shipped("paper.yaml");
        sc.steps = 10;
        let d = sc.dims;
        let mut rows = Rows::new(&sc);
        assert_eq!(rows.first_missing(), Some((0, 0, "state")));
        assert!(!rows.any_row());
        assert!(rows.agent_resume(1).is_none());
        rows.state(
            1,
            StateRow {
                step: 4,
                x: vec![1.0; d.n],
                f_a: vec![0.5; d.qa],
                f_s: vec![0.0; d.qs],
            },
        );
        assert!(
            rows.agent_resume(1).is_none(),
            "the output of step 4 is missing"
        );
        rows.output(
            1,
            OutputRow {
                step: 4,
                y: vec![0.0; d.p],
                u: vec![2.0; d.m],
                control_stamp: -1,
                control_index: -1,
                control_sequence: vec![],
            },
        );
        let r = rows.agent_resume(1).unwrap();
        assert_eq!((r.step, r.u[0], r.f_a[0]), (4, 2.0, 0.5));
        let late = rows.late_nodes(4);
        assert!(
            late.contains(&"/follower_1/observer".to_string()),
            "{late:?}"
        );
        assert!(!late.contains(&"/follower_1/agent".to_string()), "{late:?}");
        assert!(late.contains(&"/leader/agent".to_string()), "{late:?}");
        assert_eq!(rows.complete_steps(), 0);
    }
}
