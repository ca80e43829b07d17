//! What `ftc launch` receives over DDS, assembled into the same
//! `trajectory.csv` and `summary.json` the reference simulation writes:
//! the messages as rows for [`ftc_sim::collect::Rows`] (which owns the
//! rules: order, copies, refusals, the divergence watch, the end, the
//! window of steps that bounds its memory), the relay's last statistics,
//! each node's last diagnostics. Complete steps are streamed to the csv
//! sink as the divergence watch passes them.

use std::collections::BTreeMap;

use ftc_msgs::diagnostic_msgs::DiagnosticStatus;
use ftc_msgs::ftc_msgs::{AgentOutput, AgentState, Estimate, LinkStatsArray, TriggerStatus};
use ftc_params::Scenario;
use ftc_rosnode::diag::value_of;
use ftc_sim::collect::{Csv, Rows, RunReport, LAUNCH_AHEAD};
use ftc_sim::divergence::{Event, Watch};
use ftc_sim::summary::LinkSummary;
use ftc_sim::{ArrivalCounts, Summary};

/// The rows, the relay's last statistics, each node's last diagnostics.
pub struct Collector {
    pub rows: Rows,
    pub links: Option<LinkStatsArray>,
    pub diagnostics: BTreeMap<String, DiagnosticStatus>,
}

impl Collector {
    /// Rows taken up to [`LAUNCH_AHEAD`] steps past the first step not
    /// written; trajectory.csv's text to `csv` as steps are written.
    pub fn new(sc: &Scenario, csv: Csv) -> Collector {
        Collector {
            rows: Rows::streaming(sc, LAUNCH_AHEAD, csv),
            links: None,
            diagnostics: BTreeMap::new(),
        }
    }

    /// Steps 0..n are complete (every agent's row): n.
    pub fn complete_steps(&self) -> u64 {
        self.rows.complete_steps()
    }

    pub fn state(&mut self, agent: usize, m: AgentState) {
        self.rows.state(agent, m.into_row());
    }

    pub fn output(&mut self, agent: usize, m: AgentOutput) {
        self.rows.output(agent, m.into_row());
    }

    pub fn estimate(&mut self, agent: usize, m: Estimate) {
        self.rows.estimate(agent, m.into_row());
    }

    pub fn trigger(&mut self, agent: usize, m: TriggerStatus) {
        self.rows.trigger(agent, m.into_row());
    }

    /// A message refused before it became a row.
    pub fn reject(&mut self) {
        self.rows.reject();
    }

    /// Messages refused: wrong lengths, steps outside the run, a second
    /// message for a filled cell that differs from the first.
    pub fn rejected(&self) -> u64 {
        self.rows.rejected()
    }

    /// Rows refused because their step was outside the window.
    pub fn outside(&self) -> u64 {
        self.rows.outside()
    }

    /// The most steps the window has held.
    pub fn window_steps(&self) -> usize {
        self.rows.window_steps().1
    }

    /// The step that diverged (the outputs end with it).
    pub fn diverged(&self) -> Option<u64> {
        self.rows.diverged()
    }

    /// Applies the divergence watch to the complete steps it has not seen.
    pub fn watch(&mut self, w: &mut Watch) -> Vec<Event> {
        self.rows.watch(w)
    }

    /// Whether any message of any row has come in (an agent, observer or
    /// controller has run a step).
    pub fn any_row(&self) -> bool {
        self.rows.any_row()
    }

    /// Rows still missing.
    pub fn missing(&self) -> usize {
        self.rows.missing()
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
            (Role::Agent, Some(i)) => self.rows.agent_resume(i).map(|r| encode(&r)),
            (Role::Observer, Some(i)) => self.rows.observer_resume(i).map(|r| encode(&r)),
            (Role::Controller, _) | (Role::Netsim, _) => {
                closed.map(|step| encode(&controller_node::machine::Resume { step }))
            }
            _ => None,
        }
        .unwrap_or_default()
    }

    /// Which agents' nodes have not delivered their rows of step k.
    pub fn late_nodes(&self, k: u64) -> Vec<String> {
        self.rows.late_nodes(k)
    }

    /// The first missing (step, agent, what).
    pub fn first_missing(&self) -> Option<(u64, usize, &'static str)> {
        self.rows.first_missing()
    }

    /// Writes what is left of trajectory.csv and flushes it; the summary.
    pub fn finish(&mut self, sc: &Scenario) -> Result<Summary, String> {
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
        let report = RunReport {
            links,
            sensor_arrivals: arrivals("/controller"),
            actuator_arrivals: arrivals("/agent"),
        };
        let (_, summary) = self.rows.finish(sc, report);
        match self.rows.csv_error() {
            Some(e) => Err(format!("cannot write trajectory.csv: {e}")),
            None => Ok(summary),
        }
    }
}
