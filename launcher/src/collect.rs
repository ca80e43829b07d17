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

    /// The resume arguments of every node of one process (`nodes`: role and
    /// agent of each, in order): as [`Collector::resume_args`], except that
    /// an agent and its observer in the same process resume together
    /// ([`ftc_sim::collect::Rows::process_resume`]): the observer gets the
    /// agent's outputs it had not used yet, which died with the process.
    pub fn process_resume_args(
        &self,
        nodes: &[(ftc_rosnode::Role, Option<usize>)],
        closed: Option<u64>,
    ) -> Vec<Vec<String>> {
        use ftc_rosnode::resume::encode;
        use ftc_rosnode::Role;
        // Per agent whose agent and observer are both here: the two
        // resumes' arguments, computed once for the pair.
        type Pair = Option<(Vec<String>, Vec<String>)>;
        let mut together: BTreeMap<usize, Pair> = BTreeMap::new();
        nodes
            .iter()
            .map(|&(role, agent)| {
                let other = match role {
                    Role::Agent => Role::Observer,
                    Role::Observer => Role::Agent,
                    _ => return self.resume_args(role, agent, closed),
                };
                match agent {
                    Some(i) if nodes.contains(&(other, agent)) => together
                        .entry(i)
                        .or_insert_with(|| {
                            self.rows
                                .process_resume(i)
                                .map(|(a, o)| (encode(&a), encode(&o)))
                        })
                        .as_ref()
                        .map(|(a, o)| match role {
                            Role::Agent => a.clone(),
                            _ => o.clone(),
                        })
                        .unwrap_or_default(),
                    _ => self.resume_args(role, agent, closed),
                }
            })
            .collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::machine::Machine;
    use ftc_params::view::{EstimateRow, OutputRow, StateRow, TriggerRow};
    use ftc_params::{Model, ParamMap};
    use ftc_rosnode::Role;
    use nalgebra::Dyn;
    use observer_node::machine::{ObserverIn, ObserverMachine, ObserverOut, Resume};
    use std::sync::Arc;

    /// An agent's output of step k, made up (`salt` varies it).
    fn output(sc: &Scenario, k: u64, salt: f64) -> OutputRow {
        let d = sc.dims;
        OutputRow {
            step: k,
            y: (0..d.p)
                .map(|j| (k as f64 * 0.29 + j as f64 + salt).sin())
                .collect(),
            u: (0..d.m)
                .map(|j| (k as f64 * 0.13 - j as f64 * salt).cos())
                .collect(),
            control_stamp: -1,
            control_index: -1,
            control_sequence: vec![],
        }
    }

    fn observer(
        sc: &Scenario,
        resume: Option<&observer_node::machine::Resume>,
    ) -> ObserverMachine<Dyn> {
        ObserverMachine::new(sc, Model::new(sc, Dyn(sc.dims.n)), 1, true, resume)
    }

    /// Estimate and trigger rows of what the observer sent.
    fn rows(o: &mut ObserverMachine<Dyn>) -> Vec<(EstimateRow, TriggerRow)> {
        let mut est = Vec::new();
        let mut out = Vec::new();
        while let Some(m) = o.poll_output() {
            match m {
                ObserverOut::Estimate(e) => est.push(e),
                ObserverOut::Trigger(t) => out.push((est.pop().unwrap(), t)),
                _ => {}
            }
        }
        out
    }

    fn decoded<T: serde::de::DeserializeOwned>(args: &[String]) -> Option<T> {
        let mut argv = vec!["--ros-args".to_string()];
        argv.extend(args.iter().cloned());
        let ros = ftc_rosnode::RosArgs::parse(argv).unwrap();
        let params: ParamMap = ros.params.into_iter().collect();
        ftc_rosnode::resume::decode(&params).unwrap()
    }

    /// `--group agent`: the process of follower 1 dies after the collector
    /// has its agent's rows of step 10 but its observer's only up to step
    /// 8 (the estimates of 9 and 10 were on their way). The agent resumes
    /// after 10 and sends its outputs from 11 on; the observer resumes
    /// after 8 with the outputs of 9 and 10 queued, and its rows of 9, 10
    /// and 11 are those of an observer that never died. Resumed one node at
    /// a time (as with `--group node`, where the live agent's history
    /// resends them), the observer would get nothing for 9 and 10.
    #[test]
    fn an_agent_and_its_observer_killed_between_their_rows_resume_without_a_gap() {
        let mut sc = ftc_params::testing::shipped("paper.yaml");
        sc.steps = 20;
        let d = sc.dims;
        let mut full = observer(&sc, None);
        for k in 0..=11 {
            full.handle(ObserverIn::Output(output(&sc, k, 0.3)), 0);
        }
        let want = rows(&mut full);
        assert_eq!(want.len(), 12);
        let mut c = Collector::new(&sc, Csv::Discard, ftc_sim::collect::LAUNCH_AHEAD);
        for k in 0..=10 {
            let x = vec![k as f64; d.n];
            let (f_a, f_s) = (vec![0.0; d.qa], vec![0.0; d.qs]);
            c.rows.state(
                1,
                StateRow {
                    step: k,
                    x,
                    f_a,
                    f_s,
                },
            );
            c.rows.output(1, output(&sc, k, 0.3));
        }
        for (e, t) in &want[..=8] {
            c.rows.estimate(1, e.clone());
            c.rows.trigger(1, *t);
        }
        let process = [
            (Role::Agent, Some(1)),
            (Role::Observer, Some(1)),
            (Role::Controller, Some(1)),
        ];
        let args = c.process_resume_args(&process, Some(9));
        assert_eq!(args.len(), 3);
        let a: agent_node::machine::Resume = decoded(&args[0]).unwrap();
        assert_eq!(a.step, 10);
        let r: observer_node::machine::Resume = decoded(&args[1]).unwrap();
        assert_eq!((r.step, r.queued.len()), (8, 2));
        let ctl: controller_node::machine::Resume = decoded(&args[2]).unwrap();
        assert_eq!(ctl.step, 9);
        let mut resumed = observer(&sc, Some(&r));
        resumed.handle(ObserverIn::Wakeup, 0);
        resumed.handle(ObserverIn::Output(output(&sc, 11, 0.3)), 0);
        assert_eq!(rows(&mut resumed), want[9..]);
        // One node at a time: nothing queued, the observer skips 9 and 10.
        let alone: observer_node::machine::Resume =
            decoded(&c.resume_args(Role::Observer, Some(1), Some(9))).unwrap();
        assert!(alone.queued.is_empty());
        let mut gap = observer(&sc, Some(&alone));
        gap.handle(ObserverIn::Output(output(&sc, 11, 0.3)), 0);
        let got = rows(&mut gap);
        assert_eq!(got.iter().map(|(e, _)| e.step).collect::<Vec<_>>(), [11]);
        // Separate processes (`--group node`): each node on its own.
        let apart = c.process_resume_args(&process[1..2], Some(9));
        assert_eq!(apart[0], c.resume_args(Role::Observer, Some(1), Some(9)));
        // Either without a completed step: both start afresh.
        let mut fresh = Collector::new(&sc, Csv::Discard, ftc_sim::collect::LAUNCH_AHEAD);
        fresh.rows.output(1, output(&sc, 0, 0.3));
        let (f_a, f_s) = (vec![0.0; d.qa], vec![0.0; d.qs]);
        let x = vec![0.0; d.n];
        fresh.rows.state(
            1,
            StateRow {
                step: 0,
                x,
                f_a,
                f_s,
            },
        );
        assert!(!fresh.resume_args(Role::Agent, Some(1), None).is_empty());
        let both = fresh.process_resume_args(&process[..2], None);
        assert!(both.iter().all(|a| a.is_empty()), "{both:?}");
    }

    // Every place a `--group agent` process can die between its agent's
    // and its observer's rows, on several systems.

    fn outs(o: &mut ObserverMachine<Dyn>) -> Vec<ObserverOut> {
        std::iter::from_fn(|| o.poll_output())
            .filter(|m| matches!(m, ObserverOut::Estimate(_) | ObserverOut::Trigger(_)))
            .collect()
    }

    fn file(c: &mut Collector, i: usize, m: &ObserverOut) {
        match m {
            ObserverOut::Estimate(e) => c.rows.estimate(i, e.clone()),
            ObserverOut::Trigger(t) => c.rows.trigger(i, *t),
            _ => {}
        }
    }

    /// For each system, agent and cut (the collector has the observer's
    /// rows up to `so`, its agent's up to `sa >= so`, the rows of each
    /// step in any order): the resumed observer's estimate and trigger
    /// rows from `so + 1` on equal those of an observer that never died,
    /// and it needs no output the new agent does not send (those after
    /// `sa`).
    #[test]
    fn every_cut_between_an_agents_and_its_observers_rows_resumes_exactly() {
        let mut cases = 0;
        for (file_name, salt) in [
            ("paper.yaml", 0.1),
            ("general.yaml", 0.7),
            ("paper_tuned.yaml", 1.3),
        ] {
            let mut sc = ftc_params::testing::shipped(file_name);
            sc.steps = 40;
            let d = sc.dims;
            let model = Arc::new(Model::new(&sc, Dyn(d.n)));
            for i in [1, d.agents() - 1] {
                let mut full = ObserverMachine::new(&sc, model.clone(), i, true, None);
                let mut want = Vec::new();
                for k in 0..30 {
                    full.handle(ObserverIn::Output(output(&sc, k, salt)), 0);
                    want.push(outs(&mut full));
                }
                for so in [0u64, 3, 11, 17] {
                    for ahead in 0..=4u64 {
                        let sa = so + ahead;
                        let mut c =
                            Collector::new(&sc, Csv::Discard, ftc_sim::collect::LAUNCH_AHEAD);
                        for k in 0..=sa {
                            let st = StateRow {
                                step: k,
                                x: vec![0.5; d.n],
                                f_a: vec![0.0; d.qa],
                                f_s: vec![0.0; d.qs],
                            };
                            // Observer's rows first for even steps.
                            if k <= so && k % 2 == 0 {
                                want[k as usize].iter().for_each(|m| file(&mut c, i, m));
                            }
                            c.rows.output(i, output(&sc, k, salt));
                            c.rows.state(i, st);
                            if k <= so && k % 2 == 1 {
                                want[k as usize].iter().for_each(|m| file(&mut c, i, m));
                            }
                        }
                        let process = [(Role::Agent, Some(i)), (Role::Observer, Some(i))];
                        let args = c.process_resume_args(&process, None);
                        let r: Resume = decoded(&args[1]).unwrap();
                        assert_eq!((r.step, r.queued.len() as u64), (so, ahead));
                        let mut o = ObserverMachine::new(&sc, model.clone(), i, true, Some(&r));
                        o.handle(ObserverIn::Wakeup, 0);
                        let mut got = outs(&mut o);
                        for k in sa + 1..30 {
                            o.handle(ObserverIn::Output(output(&sc, k, salt)), 0);
                            got.extend(outs(&mut o));
                        }
                        let expect: Vec<_> = want[so as usize + 1..].concat();
                        assert_eq!(got, expect, "{file_name} agent {i} so {so} sa {sa}");
                        cases += 1;
                    }
                }
            }
        }
        assert_eq!(cases, 3 * 2 * 4 * 5);
    }
}
