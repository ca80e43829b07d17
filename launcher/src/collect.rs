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
use ftc_sim::collect::{Csv, Rows, RunReport};
use ftc_sim::divergence::{Event, Watch};
use ftc_sim::summary::LinkSummary;
use ftc_sim::{ArrivalCounts, Summary};

/// The rows, the relay's last statistics, each node's last diagnostics.
pub struct Collector {
    pub rows: Rows,
    pub links: Option<LinkStatsArray>,
    pub diagnostics: BTreeMap<String, DiagnosticStatus>,
    /// What came in, per topic (state, output, estimate, trigger).
    pub intake: [Intake; 4],
    /// Realtime: the wall-clock time of step 0 and the period, ns.
    clock: Option<(u64, u64)>,
    agents: usize,
}

/// One topic's rows as the collector files them: how many, how many
/// times a writer's steps jumped (a sample it never got), how far behind
/// the wall clock (realtime), in steps: the largest, and a histogram of
/// powers of two (0, 1, 2-3, 4-7, ... 1024 and more).
#[derive(Debug, Clone, Default)]
pub struct Intake {
    pub rows: u64,
    pub gaps: u64,
    pub skipped: u64,
    pub max_lag: u64,
    pub lag_histogram: [u64; 12],
    /// Writers whose first row filed was not step 0, and the latest such
    /// first step (a reader that matched its writer late).
    pub late_first: u64,
    pub max_first: u64,
    /// Per agent, the last step filed.
    last: BTreeMap<usize, u64>,
}

impl Intake {
    fn file(&mut self, agent: usize, step: u64, now_step: Option<u64>) {
        self.rows += 1;
        let last = self.last.entry(agent).or_insert(u64::MAX);
        if *last == u64::MAX && step > 0 {
            self.late_first += 1;
            self.max_first = self.max_first.max(step);
        }
        let next = last.wrapping_add(1);
        if step > next {
            self.gaps += 1;
            self.skipped += step - next;
        }
        if *last == u64::MAX || step > *last {
            *last = step;
        }
        if let Some(now) = now_step {
            let lag = now.saturating_sub(step);
            self.max_lag = self.max_lag.max(lag);
            let b = (u64::BITS - lag.leading_zeros()) as usize;
            self.lag_histogram[b.min(11)] += 1;
        }
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "rows": self.rows,
            "gaps": self.gaps,
            "skipped_steps": self.skipped,
            "max_lag_steps": self.max_lag,
            "late_first_rows": self.late_first,
            "max_first_step": self.max_first,
            "lag_histogram": self.lag_histogram,
        })
    }
}

/// One method per row topic: the message as its row, its intake counted
/// under the topic's index, then filed in the window.
macro_rules! filed_as_rows {
    ($($name:ident: $msg:ty => $topic:expr),* $(,)?) => {
        $(
            pub fn $name(&mut self, agent: usize, m: $msg) {
                let r = m.into_row();
                self.file($topic, agent, r.step);
                self.rows.$name(agent, r);
            }
        )*
    };
}

impl Collector {
    /// Rows taken up to `ahead` steps past the first step not written
    /// (lockstep [`ftc_sim::collect::LAUNCH_AHEAD`]); trajectory.csv's text to `csv` as steps
    /// are written.
    pub fn new(sc: &Scenario, csv: Csv, ahead: u64) -> Collector {
        Collector {
            rows: Rows::streaming(sc, ahead, csv),
            links: None,
            diagnostics: BTreeMap::new(),
            intake: Default::default(),
            clock: None,
            agents: sc.dims.agents(),
        }
    }

    /// What came in, in one line: per topic the rows, the samples never
    /// received (steps skipped), the largest lag; the rows refused for a
    /// step outside the window.
    pub fn intake_note(&self) -> String {
        let per: Vec<String> = ["state", "output", "estimate", "trigger"]
            .iter()
            .zip(&self.intake)
            .map(|(t, i)| {
                format!(
                    "{t} {} rows, {} steps skipped in {} gaps ({} writers first \
                     seen after step 0, the latest at {}), lag <= {} steps",
                    i.rows, i.skipped, i.gaps, i.late_first, i.max_first, i.max_lag
                )
            })
            .collect();
        // The agents from whose writers a topic got nothing at all.
        let silent: Vec<String> = ["state", "output", "estimate", "trigger"]
            .iter()
            .zip(&self.intake)
            .filter_map(|(t, i)| {
                let none: Vec<String> = (0..self.agents)
                    .filter(|a| !i.last.contains_key(a))
                    .map(|a| a.to_string())
                    .collect();
                (!none.is_empty()).then(|| format!("{t} from agents [{}]", none.join(",")))
            })
            .collect();
        let silent = if silent.is_empty() {
            String::new()
        } else {
            format!("; nothing received: {}", silent.join(", "))
        };
        format!(
            "{}; {} rows outside the window{silent}",
            per.join(", "),
            self.rows.outside()
        )
    }

    /// Realtime: step 0's wall-clock time and the period, for the lag.
    pub fn set_clock(&mut self, t0_ns: u64, period_ns: u64) {
        self.clock = Some((t0_ns, period_ns.max(1)));
    }

    fn file(&mut self, topic: usize, agent: usize, step: u64) {
        let now = self.clock.and_then(|(t0, p)| {
            let t = ftc_rosnode::time::wall_ns();
            (t >= t0).then(|| (t - t0) / p)
        });
        self.intake[topic].file(agent, step, now);
    }

    /// Steps 0..n are complete (every agent's row): n.
    pub fn complete_steps(&self) -> u64 {
        self.rows.complete_steps()
    }

    filed_as_rows! {
        state: AgentState => 0,
        output: AgentOutput => 1,
        estimate: Estimate => 2,
        trigger: TriggerStatus => 3,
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
