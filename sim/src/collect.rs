//! The collector's row assembly (what `ftc launch` makes of the rows the
//! nodes publish), with no transport: rows are filed by step and agent as
//! they come, in any order; the first row of a cell wins (a copy is
//! dropped, a different one is refused and counted); complete steps feed
//! the divergence watch; the end gives the same `trajectory.csv` and
//! `summary.json` as [`crate::run`]. The launcher turns the messages into
//! these rows (`launcher/src/collect.rs`).
//!
//! Memory is bounded in the number of steps: the cells live in a window of
//! steps. A step the divergence watch has seen is streamed out at once
//! (its trajectory.csv lines to the [`Csv`] sink, its rows into the
//! metrics and trigger counts) and kept [`KEEP_WRITTEN`] steps more (a copy
//! of one of its rows is still known for a copy), then dropped; what a
//! respawned node resumes from is carried past the drop. A row for a step
//! already dropped, or `ahead` steps or more past the first step not
//! written, has no cell: it is refused and counted ([`Rows::outside`]).

use std::collections::VecDeque;
use std::io::{self, Write};

use agent_node::machine::{OutputRow, StateRow};
use observer_node::machine::{EstimateRow, TriggerRow};

use crate::divergence::{Event, Watch};
use crate::summary::{LinkSummary, Metrics, RunCounts};
use crate::{ArrivalCounts, Row, Summary};
use ftc_params::{Dims, Scenario};

/// How many written steps the window keeps: the per-step writers' keep-last
/// depth (the most a reader matching late can be sent again).
pub const KEEP_WRITTEN: u64 = ftc_params::validate::STEP_HISTORY_DEPTH as u64;

/// How far past the first step not written `ftc launch`'s window takes
/// rows: the writers' history plus the relay's lockstep flow control (the
/// collector at most [`netsim_node::relay::COLLECTOR_WINDOW`] complete steps
/// behind the step handed over).
pub const LAUNCH_AHEAD: u64 =
    ftc_params::validate::STEP_HISTORY_DEPTH as u64 + netsim_node::relay::COLLECTOR_WINDOW;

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

    fn fired(&self) -> bool {
        self.trigger.as_ref().is_some_and(|t| t.fired)
    }

    fn stall(&self) -> bool {
        self.trigger.as_ref().is_some_and(|t| t.stall)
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

/// Where the trajectory.csv text goes as steps are written.
pub enum Csv {
    /// Kept in memory (returned by [`Rows::finish`]): grows with the run.
    Memory(String),
    /// Streamed (e.g. a file); [`Rows::finish`] flushes it.
    Stream(Box<dyn Write>),
    /// Not kept (metrics and the summary only).
    Discard,
}

/// One step of the window: every agent's cell, how many are complete.
#[derive(Debug, Clone)]
struct Step {
    cells: Vec<Cell>,
    complete: usize,
}

/// Per agent, what the dropped steps leave for a resume: the cell of the
/// last dropped step, of the last dropped step that fired, and whether a
/// dropped step after that one stalled.
#[derive(Debug, Clone, Default)]
struct Carry {
    last: Option<(u64, Cell)>,
    fired: Option<(u64, Cell)>,
    stall_since_fire: bool,
}

/// Rows by step and agent, in a window of steps.
pub struct Rows {
    agents: usize,
    steps: u64,
    dims: Dims,
    /// Rows are taken for steps below `written + ahead`; written steps
    /// are dropped `keep` steps later.
    ahead: u64,
    keep: u64,
    /// The window: steps lo..lo + win.len().
    lo: u64,
    win: VecDeque<Step>,
    /// The most steps the window has held.
    most: usize,
    /// Complete cells, dropped ones included.
    complete: usize,
    /// How many leading steps are complete.
    prefix: u64,
    /// Rows refused: wrong lengths, not finite, steps outside the run, a
    /// second row for a filled cell that differs from the first, steps
    /// outside the window.
    rejected: u64,
    /// Of those, rows for a step outside the window.
    outside: u64,
    any_row: bool,
    /// Steps already seen by the divergence watch, and the step that
    /// diverged (the outputs end with it).
    watched: u64,
    diverged: Option<u64>,
    /// Steps 0..written are in the csv, the metrics and the counts.
    written: u64,
    csv: Csv,
    csv_error: Option<io::Error>,
    line: String,
    metrics: Metrics,
    /// Per agent: transmissions, stalls.
    triggers: Vec<(u64, u64)>,
    carry: Vec<Carry>,
    /// The first step not complete has been written as far as it goes.
    finished: bool,
}

impl Rows {
    /// A window as long as the run that drops nothing, the csv in memory
    /// (every row of a run, in any order).
    pub fn new(sc: &Scenario) -> Rows {
        let mut csv = crate::output::trajectory_header(&sc.dims);
        csv.push('\n');
        let mut rows = Rows::streaming(sc, sc.steps, Csv::Memory(csv));
        rows.keep = sc.steps;
        rows
    }

    /// Rows taken up to `ahead` steps past the first step not written; the
    /// trajectory.csv text (header first) to `csv` as steps are written.
    pub fn streaming(sc: &Scenario, ahead: u64, csv: Csv) -> Rows {
        let agents = sc.dims.agents();
        let mut rows = Rows {
            agents,
            steps: sc.steps,
            dims: sc.dims,
            ahead: ahead.max(1),
            keep: KEEP_WRITTEN,
            lo: 0,
            win: VecDeque::new(),
            most: 0,
            complete: 0,
            prefix: 0,
            rejected: 0,
            outside: 0,
            any_row: false,
            watched: 0,
            diverged: None,
            written: 0,
            csv,
            csv_error: None,
            line: String::new(),
            metrics: Metrics::new(sc),
            triggers: vec![(0, 0); agents],
            carry: vec![Carry::default(); agents],
            finished: false,
        };
        if let Csv::Stream(_) = rows.csv {
            let mut header = crate::output::trajectory_header(&sc.dims);
            header.push('\n');
            rows.put(&header);
        }
        rows
    }

    /// Appends text to the csv sink (the first write error is kept).
    fn put(&mut self, text: &str) {
        put(&mut self.csv, &mut self.csv_error, text);
    }

    fn step(&self, k: u64) -> Option<&Step> {
        k.checked_sub(self.lo)
            .and_then(|j| self.win.get(usize::try_from(j).ok()?))
    }

    /// Agent `agent`'s rows of step `k`, if step k is in the window.
    pub fn cell(&self, k: u64, agent: usize) -> Option<&Cell> {
        self.step(k)?.cells.get(agent)
    }

    /// The cell of (step, agent), the window extended to it; `None` for
    /// steps outside the run or the window (counted), unknown agents.
    fn cell_mut(&mut self, step: u64, agent: usize) -> Option<&mut Step> {
        if step >= self.steps || agent >= self.agents {
            return None;
        }
        if step < self.lo || step >= self.written.saturating_add(self.ahead) {
            self.outside += 1;
            return None;
        }
        let j = (step - self.lo) as usize;
        while self.win.len() <= j {
            self.win.push_back(Step {
                cells: vec![Cell::default(); self.agents],
                complete: 0,
            });
        }
        self.most = self.most.max(self.win.len());
        self.win.get_mut(j)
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
        let Some(st) = (if ok { self.cell_mut(step, agent) } else { None }) else {
            self.rejected += 1;
            return;
        };
        let c = &mut st.cells[agent];
        let was = c.complete();
        let s = slot(c);
        let differs = match s {
            Some(old) => Some(*old != m),
            None => {
                *s = Some(m);
                None
            }
        };
        let became = differs.is_none() && !was && c.complete();
        if became {
            st.complete += 1;
        }
        match differs {
            Some(true) => self.rejected += 1,
            Some(false) => {}
            None => self.any_row = true,
        }
        if became {
            self.complete += 1;
            while self.prefix < self.steps
                && self
                    .step(self.prefix)
                    .is_some_and(|s| s.complete == self.agents)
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

    /// Rows refused because their step was outside the window (already
    /// dropped, or too far ahead); counted in [`Rows::rejected`] too.
    pub fn outside(&self) -> u64 {
        self.outside
    }

    /// Steps the window holds now, and the most it has held.
    pub fn window_steps(&self) -> (usize, usize) {
        (self.win.len(), self.most)
    }

    pub fn diverged(&self) -> Option<u64> {
        self.diverged
    }

    /// Steps 0..n are complete (every agent's row): n.
    pub fn complete_steps(&self) -> u64 {
        self.prefix
    }

    /// Steps 0..n are in the csv and the metrics: n.
    pub fn written_steps(&self) -> u64 {
        self.written
    }

    /// Whether any row has come in (an agent or observer has run a step).
    pub fn any_row(&self) -> bool {
        self.any_row
    }

    /// Rows still missing.
    pub fn missing(&self) -> usize {
        self.agents * self.steps as usize - self.complete
    }

    /// Applies the divergence watch (the rule of `ftc sim`, in its order:
    /// step by step, leader first) to the complete steps it has not seen,
    /// and writes each step it has seen.
    pub fn watch(&mut self, w: &mut Watch) -> Vec<Event> {
        let mut events = Vec::new();
        while self.watched < self.prefix && self.diverged.is_none() {
            let k = self.watched;
            let leader = self
                .cell(k, 0)
                .and_then(|c| c.state.as_ref())
                .map(|s| s.x.clone());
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
            self.write_complete();
        }
        events
    }

    /// The row of agent i at step k, if complete.
    fn row(&self, k: u64, i: usize) -> Option<Row<'_>> {
        self.cell(k, i)?.row(k, i)
    }

    /// The step the outputs end before (a diverged run ends with the step
    /// that diverged).
    fn last(&self) -> u64 {
        self.diverged
            .map_or(self.steps, |d| (d + 1).min(self.steps))
    }

    /// Writes step `written` if it is complete and within the outputs, then
    /// drops the steps more than `keep` ([`KEEP_WRITTEN`]) behind.
    fn write_complete(&mut self) {
        let k = self.written;
        if k >= self.prefix || k >= self.last() {
            return;
        }
        self.write_rows(k);
        self.written = k + 1;
        while self.lo + self.keep < self.written {
            let Some(st) = self.win.pop_front() else {
                break;
            };
            for (c, cell) in self.carry.iter_mut().zip(st.cells) {
                if cell.fired() {
                    c.fired = Some((self.lo, cell.clone()));
                    c.stall_since_fire = false;
                } else if cell.stall() {
                    c.stall_since_fire = true;
                }
                c.last = Some((self.lo, cell));
            }
            self.lo += 1;
        }
    }

    /// Writes the rows of step k from the leader on, up to the first one
    /// not complete (all of them for a complete step): csv, metrics,
    /// trigger counts.
    fn write_rows(&mut self, k: u64) {
        let Rows {
            lo,
            win,
            csv,
            csv_error,
            line,
            metrics,
            triggers,
            ..
        } = self;
        let Some(st) = k.checked_sub(*lo).and_then(|j| win.get(j as usize)) else {
            return;
        };
        let Some(leader) = st.cells[0].state.as_ref() else {
            return;
        };
        for (i, (c, tr)) in st.cells.iter().zip(triggers.iter_mut()).enumerate() {
            let Some(row) = c.row(k, i) else {
                break;
            };
            line.clear();
            crate::output::format_row(line, &row);
            line.push('\n');
            put(csv, csv_error, line);
            let track = if i == 0 {
                0.0
            } else {
                distance(row.x, &leader.x)
            };
            metrics.observe(k, i, track, row.f_a, row.f_s, row.f_a_hat, row.f_s_hat);
            if row.triggered {
                tr.0 += 1;
            }
            if c.stall() {
                tr.1 += 1;
            }
        }
    }

    /// Agent i's cells from step `to` down to the oldest in the window,
    /// newest first.
    fn back(&self, i: usize, to: u64) -> impl Iterator<Item = (u64, &Cell)> {
        let n = self.win.len() as u64;
        let top = if to < self.lo {
            0
        } else {
            (to - self.lo).saturating_add(1).min(n)
        };
        (0..top)
            .rev()
            .map(move |j| (self.lo + j, &self.win[j as usize].cells[i]))
    }

    /// Agent i's state, input and fault of its last step with both rows:
    /// what a respawned agent continues from.
    pub fn agent_resume(&self, i: usize) -> Option<agent_node::machine::Resume> {
        let carried = self.carry.get(i)?.last.as_ref().map(|(k, c)| (*k, c));
        let (s, c) = self
            .back(i, u64::MAX)
            .chain(carried)
            .find(|(_, c)| c.state.is_some() && c.output.is_some())?;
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
        let carry = self.carry.get(i)?;
        let carried = carry.last.as_ref().map(|(k, c)| (*k, c));
        let (s, c) = self
            .back(i, u64::MAX)
            .chain(carried)
            .find(|(_, c)| c.estimate.is_some() && c.trigger.is_some() && c.output.is_some())?;
        let fired = carry.fired.as_ref().map(|(k, c)| (*k, c));
        let (kt, ct) = self.back(i, s).chain(fired).find(|(_, c)| c.fired())?;
        let (e, t, o) = (
            c.estimate.as_ref()?,
            c.trigger.as_ref()?,
            c.output.as_ref()?,
        );
        let (et, ot) = (ct.estimate.as_ref()?, ct.output.as_ref()?);
        // A stall after the fire: in the window, or in the dropped steps
        // after a dropped fire.
        let in_stall = self
            .back(i, s)
            .take_while(|(k, _)| *k > kt)
            .any(|(_, c)| c.stall())
            || (kt < self.lo && carry.stall_since_fire);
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
            queued: Default::default(),
        })
    }

    /// Agent i's agent and observer resumed together, when one process held
    /// both (`--group agent`) and died: the agent after its last step with
    /// both rows, the observer after its own (which may be a step or two
    /// behind, its estimate not yet in when the process died) with the
    /// agent's outputs in between queued, since the new agent will not send
    /// them again. None if either had completed no step: both start afresh.
    pub fn process_resume(
        &self,
        i: usize,
    ) -> Option<(agent_node::machine::Resume, observer_node::machine::Resume)> {
        let a = self.agent_resume(i)?;
        let mut o = self.observer_resume(i)?;
        // Steps after the observer's are not complete: in the window.
        for k in o.step + 1..=a.step {
            let Some(out) = self.cell(k, i).and_then(|c| c.output.as_ref()) else {
                break;
            };
            o.queued.push(out);
        }
        Some((a, o))
    }

    /// Which agents' nodes have not delivered their rows of step k.
    pub fn late_nodes(&self, k: u64) -> Vec<String> {
        let mut out = Vec::new();
        // A step not in the window yet has nothing; one dropped, everything.
        let empty = Cell::default();
        let ahead = k < self.steps && k >= self.lo + self.win.len() as u64;
        for i in 0..self.agents {
            let Some(c) = self.cell(k, i).or(ahead.then_some(&empty)) else {
                continue;
            };
            let ns = ftc_params::agent_namespace(i);
            if c.state.is_none() || c.output.is_none() {
                out.push(format!("{ns}/agent"));
            }
            if c.estimate.is_none() || c.trigger.is_none() {
                out.push(format!("{ns}/observer"));
            }
        }
        if out.is_empty() {
            out.push("/netsim or a controller".to_string());
        }
        out
    }

    /// The first missing (step, agent, what).
    pub fn first_missing(&self) -> Option<(u64, usize, &'static str)> {
        let in_window = self.win.iter().enumerate().find_map(|(j, st)| {
            let (i, c) = st.cells.iter().enumerate().find(|(_, c)| !c.complete())?;
            let what = if c.state.is_none() {
                "state"
            } else if c.output.is_none() {
                "output"
            } else if c.estimate.is_none() {
                "estimate"
            } else {
                "trigger"
            };
            Some((self.lo + j as u64, i, what))
        });
        // Steps before the window are complete, steps after it empty.
        let after = self.lo + self.win.len() as u64;
        in_window.or((after < self.steps).then_some((after, 0, "state")))
    }

    /// Writes what is left (the complete steps not written yet, then the
    /// first step not complete as far as it goes), flushes the csv; the
    /// csv text if kept in memory, and the summary.
    pub fn finish(&mut self, sc: &Scenario, report: RunReport) -> (String, Summary) {
        while self.written < self.prefix.min(self.last()) {
            self.write_complete();
        }
        if !self.finished && self.written < self.last() {
            self.write_rows(self.written);
        }
        self.finished = true;
        if let Csv::Stream(w) = &mut self.csv {
            if let Err(e) = w.flush() {
                self.csv_error.get_or_insert(e);
            }
        }
        let control_packets = report
            .links
            .iter()
            .filter(|l| l.channel == "actuator")
            .map(|l| l.sent)
            .sum();
        let counts = RunCounts {
            steps: self.written,
            triggers: self.triggers.clone(),
            links: report.links,
            control_packets,
            sensor_arrivals: report.sensor_arrivals,
            actuator_arrivals: report.actuator_arrivals,
            diverged: self.diverged,
        };
        let csv = match &mut self.csv {
            Csv::Memory(s) => std::mem::take(s),
            _ => String::new(),
        };
        (csv, Summary::from_parts(sc, &self.metrics, &counts))
    }

    /// The first error writing the csv, if any.
    pub fn csv_error(&self) -> Option<&io::Error> {
        self.csv_error.as_ref()
    }
}

/// Appends text to a csv sink, keeping the first write error.
fn put(csv: &mut Csv, error: &mut Option<io::Error>, text: &str) {
    match csv {
        Csv::Memory(s) => s.push_str(text),
        Csv::Stream(w) if error.is_none() => {
            if let Err(e) = w.write_all(text.as_bytes()) {
                *error = Some(e);
            }
        }
        _ => {}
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

    /// A shipped scenario run for `steps` steps, with its rows as published.
    fn published_run(file: &str, steps: u64) -> (ftc_params::Scenario, Published, crate::Summary) {
        let mut sc = ftc_params::testing::shipped(file);
        sc.steps = steps;
        let mut rec = Published {
            csv: CsvRecorder::new(&sc.dims),
            rows: Vec::new(),
            p: sc.dims.p,
        };
        let summary = crate::run(&sc, &mut rec);
        (sc, rec, summary)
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
            let half = msgs.len() / 2;
            let mut it = msgs.into_iter();
            for m in it.by_ref().take(half) {
                file_cell(&mut rows, m);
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
                file_cell(&mut rows, m);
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
    /// A csv sink the test can read back.
    #[derive(Clone, Default)]
    struct Shared(std::rc::Rc<std::cell::RefCell<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            self.0.borrow_mut().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    /// Each of the four rows of a cell on its own.
    fn split(rows: &[(usize, Cell)]) -> Vec<(usize, Cell)> {
        let mut msgs = Vec::new();
        for (i, c) in rows {
            let mut one = |f: &dyn Fn(&mut Cell)| {
                let mut d = Cell::default();
                f(&mut d);
                msgs.push((*i, d));
            };
            one(&|d| d.state = c.state.clone());
            one(&|d| d.output = c.output.clone());
            one(&|d| d.estimate = c.estimate.clone());
            one(&|d| d.trigger = c.trigger);
        }
        msgs
    }

    fn file_cell(rows: &mut Rows, (i, c): (usize, Cell)) {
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
    }

    fn step_of(c: &Cell) -> u64 {
        c.state
            .as_ref()
            .map(|m| m.step)
            .or(c.output.as_ref().map(|m| m.step))
            .or(c.estimate.as_ref().map(|m| m.step))
            .or(c.trigger.as_ref().map(|m| m.step))
            .unwrap()
    }

    /// The launcher's window over a long run: rows out of order over 40
    /// steps, one agent's estimates 30 steps late (within the window's 96
    /// steps ahead), copies;
    /// the divergence watch every 50 rows as the launcher's loop does. The
    /// streamed csv and the summary are the run's byte for byte, the window
    /// never holds more than its bound, a row of a dropped step or too far
    /// ahead is refused and counted, the resumes are those of a window as
    /// long as the run (the carry past the drop).
    #[test]
    fn the_window_streams_the_run_in_bounded_memory() {
        let (sc, mut rec, summary) = published_run("paper_tuned.yaml", 3000);
        // Agent 1 silent from step 1000 to 2400, with a stall at 1500: its
        // last fire and the stall after it are dropped long before the end.
        // (The run's rows otherwise: the csv is the run's, the summary that
        // of the whole run in memory.)
        for (i, c) in rec.rows.iter_mut() {
            let k = step_of(c);
            let t = c.trigger.as_mut().unwrap();
            if *i == 1 && (1000..2400).contains(&k) {
                t.fired = false;
                t.stall = k == 1500;
            }
        }
        let mut rec_csv = CsvRecorder::new(&sc.dims);
        for (i, c) in &rec.rows {
            rec_csv.row(&c.row(step_of(c), *i).unwrap());
        }
        let mut msgs = split(&rec.rows);
        let mut rng = Rng::new(7);
        // Shuffled over two blocks of 20 steps; agent 2's estimates 30 steps late.
        msgs.sort_by_key(|(i, c)| {
            let k = step_of(c);
            let late = if *i == 2 && c.estimate.is_some() {
                30
            } else {
                0
            };
            (k + late) / 20
        });
        let mut start = 0;
        while start < msgs.len() {
            let block = step_of(&msgs[start].1) / 20;
            let end = msgs[start..]
                .iter()
                .position(|(_, c)| step_of(c) / 20 > block + 1)
                .map_or(msgs.len(), |p| start + p);
            shuffle(&mut msgs[start..end], &mut rng);
            start = end;
        }
        let copies: Vec<_> = msgs.iter().step_by(10).cloned().collect();
        let sink = Shared::default();
        let mut rows = Rows::streaming(&sc, LAUNCH_AHEAD, Csv::Stream(Box::new(sink.clone())));
        let mut whole = Rows::new(&sc);
        let mut watch = crate::divergence::Watch::new(&sc);
        let mut whole_watch = crate::divergence::Watch::new(&sc);
        let bound = (KEEP_WRITTEN + LAUNCH_AHEAD) as usize;
        let mut resumes = 0;
        for (n, m) in msgs.into_iter().enumerate() {
            file_cell(&mut whole, m.clone());
            file_cell(&mut rows, m);
            if n % 10 == 5 {
                // A copy of a row some steps back (mostly still in the window).
                file_cell(&mut rows, copies[(n / 10).saturating_sub(3)].clone());
            }
            if n % 50 == 0 {
                rows.watch(&mut watch);
                whole.watch(&mut whole_watch);
                assert!(rows.window_steps().0 <= bound, "{:?}", rows.window_steps());
            }
            if n % 997 == 0 {
                for i in 0..sc.dims.agents() {
                    assert_eq!(rows.agent_resume(i), whole.agent_resume(i), "{n} {i}");
                    assert_eq!(rows.observer_resume(i), whole.observer_resume(i), "{n} {i}");
                }
                resumes += 1;
            }
        }
        assert_eq!(
            (rows.rejected(), rows.outside()),
            (0, 0),
            "copies are not refused"
        );
        assert_eq!(rows.missing(), 0);
        rows.watch(&mut watch);
        // The resume of agent 1 comes from the carry: its last fire (before
        // step 1000) and the stall at 1500 are long dropped.
        let r = rows.observer_resume(1).unwrap();
        assert!(
            r.last_fire < 1000 && r.in_stall,
            "{} {}",
            r.last_fire,
            r.in_stall
        );
        assert_eq!(Some(r), whole.observer_resume(1));
        assert!(resumes > 10);
        let (lo, most) = (rows.lo, rows.window_steps().1);
        assert!(most <= bound, "{most} steps held");
        assert!(lo >= sc.steps - KEEP_WRITTEN, "{lo}");
        // Outside the window: a row of step 0 (dropped), a row too far ahead.
        let (a0, c0) = &rec.rows[0];
        let row0 = c0.state.clone().unwrap();
        assert_eq!(row0.step, 0);
        rows.state(*a0, row0.clone());
        whole.state(*a0, row0);
        assert_eq!((rows.rejected(), rows.outside()), (1, 1));
        assert_eq!(whole.rejected(), 0, "a copy for the whole run's window");
        let mut far = Rows::streaming(&sc, LAUNCH_AHEAD, Csv::Discard);
        let mut st = rec.rows[0].1.state.clone().unwrap();
        st.step = LAUNCH_AHEAD;
        far.state(0, st.clone());
        st.step = LAUNCH_AHEAD - 1;
        far.state(0, st);
        assert_eq!((far.rejected(), far.outside()), (1, 1));
        let report = RunReport {
            links: summary.links.clone(),
            sensor_arrivals: summary.overall.sensor_arrivals.clone(),
            actuator_arrivals: summary.overall.actuator_arrivals.clone(),
        };
        let (text, got) = rows.finish(&sc, report.clone());
        assert!(text.is_empty(), "streamed, not kept");
        assert!(rows.csv_error().is_none());
        let streamed = String::from_utf8(sink.0.borrow().clone()).unwrap();
        assert!(streamed == rec_csv.trajectory, "the streamed csv differs");
        let (csv, want) = whole.finish(&sc, report);
        assert!(csv == rec_csv.trajectory);
        assert_eq!(
            serde_json::to_string(&got).unwrap(),
            serde_json::to_string(&want).unwrap()
        );
        assert_eq!(got.overall.stalls, summary.overall.stalls + 1);
    }

    /// A run that stops short: the csv ends with the first step not
    /// complete as far as its rows go (as with the whole run in memory),
    /// and the window still takes the rows it can.
    #[test]
    fn a_run_cut_short_writes_what_a_whole_window_would() {
        let (sc, rec, summary) = published_run("paper.yaml", 400);
        let report = RunReport {
            links: summary.links.clone(),
            ..RunReport::default()
        };
        // Agent 3's estimate of step 250 never comes.
        let msgs: Vec<_> = split(&rec.rows)
            .into_iter()
            .filter(|(i, c)| !(*i == 3 && c.estimate.is_some() && step_of(c) == 250))
            .collect();
        let mut rows = Rows::streaming(&sc, LAUNCH_AHEAD, Csv::Memory(String::new()));
        let mut whole = Rows::new(&sc);
        let mut watch = crate::divergence::Watch::new(&sc);
        for m in msgs {
            file_cell(&mut whole, m.clone());
            file_cell(&mut rows, m);
            rows.watch(&mut watch);
        }
        assert_eq!(rows.complete_steps(), 250);
        assert_eq!(rows.first_missing(), Some((250, 3, "estimate")));
        assert_eq!(rows.first_missing(), whole.first_missing());
        assert_eq!(rows.late_nodes(250), whole.late_nodes(250));
        assert_eq!(rows.late_nodes(10), whole.late_nodes(10));
        // Rows past step 250 + LAUNCH_AHEAD were refused.
        let past = (sc.steps - 250 - LAUNCH_AHEAD) as usize * sc.dims.agents() * 4;
        assert_eq!(rows.outside() as usize, past);
        assert_eq!(rows.missing(), whole.missing() + past / 4);
        let (csv, got) = rows.finish(&sc, report.clone());
        let (whole_csv, want) = whole.finish(&sc, report);
        let header = crate::output::trajectory_header(&sc.dims) + "\n";
        assert!(header + &csv == whole_csv);
        assert!(whole_csv.lines().count() == 1 + 250 * sc.dims.agents() + 3);
        assert_eq!(
            serde_json::to_string(&got).unwrap(),
            serde_json::to_string(&want).unwrap()
        );
    }
}
