//! A run directory read back: `summary.json`, `trajectory.csv` (one
//! column per component, NaN where a row is missing) and, when there is
//! one, `packets.csv`.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use ftc_sim::summary::Summary;
use netsim_node::Channel;

use super::{input_err, PlotError};

/// One row of `packets.csv`.
#[derive(Debug, Clone, Copy)]
pub struct Packet {
    pub step: u64,
    pub channel: Channel,
    pub from: usize,
    pub to: usize,
    /// None: lost.
    pub delay: Option<u32>,
}

/// The dimensions read off the trajectory header.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Dims {
    pub n: usize,
    pub p: usize,
    pub m: usize,
    pub qa: usize,
    pub qs: usize,
}

/// A run directory, loaded.
pub struct RunData {
    pub dir: PathBuf,
    pub summary: Summary,
    pub dims: Dims,
    pub agents: usize,
    /// The steps k, ascending.
    pub steps: Vec<f64>,
    /// Column name (e.g. "x_hat_1") -> index into `values[agent]`.
    columns: HashMap<String, usize>,
    /// values[agent][column][step index]; NaN where a row is missing.
    values: Vec<Vec<Vec<f64>>>,
    pub packets: Option<Vec<Packet>>,
}

/// The column groups of trajectory.csv, in order.
const GROUPS: [&str; 8] = ["x", "y", "u", "x_hat", "f_a", "f_a_hat", "f_s", "f_s_hat"];
const SCALARS: [&str; 3] = ["triggered", "sigma", "err_norm"];

impl RunData {
    /// Loads `dir`: trajectory.csv and summary.json are required,
    /// packets.csv is optional.
    pub fn load(dir: &Path) -> Result<RunData, PlotError> {
        if !dir.is_dir() {
            return Err(input_err(dir, "not a run directory (does not exist)"));
        }
        let sp = dir.join("summary.json");
        let text = std::fs::read_to_string(&sp).map_err(|e| input_err(&sp, e))?;
        let summary: Summary = serde_json::from_str(&text)
            .map_err(|e| input_err(&sp, format!("malformed summary: {e}")))?;
        let tp = dir.join("trajectory.csv");
        let text = std::fs::read_to_string(&tp).map_err(|e| input_err(&tp, e))?;
        let mut run = parse_trajectory(&tp, &text, summary)?;
        run.dir = dir.to_path_buf();
        let pp = dir.join("packets.csv");
        if pp.is_file() {
            let text = std::fs::read_to_string(&pp).map_err(|e| input_err(&pp, e))?;
            run.packets = Some(parse_packets(&pp, &text, run.agents)?);
        }
        Ok(run)
    }

    /// Column `group_j` of `agent` over all steps (NaN if absent).
    pub fn series(&self, agent: usize, group: &str, j: usize) -> &[f64] {
        self.scalar(agent, &format!("{group}_{j}"))
    }

    /// A column by its full name.
    pub fn scalar(&self, agent: usize, name: &str) -> &[f64] {
        match self.columns.get(name) {
            Some(&c) => &self.values[agent][c],
            None => &[],
        }
    }

    pub fn name(&self, agent: usize) -> String {
        ftc_params::agent_name(agent)
    }

    /// The steps at which `agent`'s trigger fired.
    pub fn firings(&self, agent: usize) -> Vec<f64> {
        self.scalar(agent, "triggered")
            .iter()
            .zip(&self.steps)
            .filter(|(t, _)| **t >= 0.5)
            .map(|(_, k)| *k)
            .collect()
    }

    /// ||x_i(k) - x_0(k)|| over all steps.
    pub fn tracking_error(&self, agent: usize) -> Vec<f64> {
        (0..self.steps.len())
            .map(|s| {
                (0..self.dims.n)
                    .map(|j| {
                        let d = self.series(agent, "x", j)[s] - self.series(0, "x", j)[s];
                        d * d
                    })
                    .sum::<f64>()
                    .sqrt()
            })
            .collect()
    }

    /// "run paper (out/paper)".
    pub fn label(&self) -> String {
        format!("run {} ({})", self.summary.scenario, self.dir.display())
    }

    /// The trigger laws of the run, e.g. "paper" or "periodic".
    pub fn trigger_laws(&self) -> String {
        let laws: BTreeSet<&str> = self
            .summary
            .per_agent
            .iter()
            .map(|a| a.trigger_law.as_str())
            .collect();
        laws.into_iter().collect::<Vec<_>>().join("/")
    }

    /// The options of the run in words.
    pub fn options_text(&self) -> String {
        let o = &self.summary.options;
        let on = |b: bool| if b { "on" } else { "off" };
        format!(
            "prediction {}, delay compensation {}, FTC {}, feed-forward {}, trigger {}",
            on(o.prediction),
            on(o.delay_compensation),
            on(o.ftc),
            on(o.feedforward),
            self.trigger_laws()
        )
    }

    /// The subtitle every figure of this run carries.
    pub fn subtitle(&self) -> String {
        format!(
            "{}: {}; seed {}, c = {}",
            self.label(),
            self.options_text(),
            self.summary.seed,
            self.summary.coupling
        )
    }

    /// Distinct fault onsets, ascending.
    pub fn onsets(&self) -> Vec<u64> {
        let s: BTreeSet<u64> = self.summary.faults.iter().map(|f| f.onset).collect();
        s.into_iter().collect()
    }
}

/// One row of trajectory.csv: step, agent, the values after them.
type Row = (u64, usize, Vec<f64>);

fn parse_trajectory(path: &Path, text: &str, summary: Summary) -> Result<RunData, PlotError> {
    let mut lines = text.lines().enumerate();
    let header = match lines.next() {
        Some((_, h)) => h,
        None => return Err(input_err(path, "empty file (no header)")),
    };
    let Header {
        names,
        columns,
        dims,
    } = parse_header(path, header)?;
    let width = names.len();
    let rows = lines
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(i, line)| parse_row(path, i + 1, line, &names))
        .collect::<Result<Vec<Row>, PlotError>>()?;
    if rows.is_empty() {
        return Err(input_err(path, "no rows after the header"));
    }
    let agents = rows.iter().map(|r| r.1).max().unwrap_or(0) + 1;
    if agents < 2 {
        return Err(input_err(path, "no follower rows (agents 1..N)"));
    }
    if summary.per_agent.len() != agents {
        return Err(input_err(
            path,
            format!(
                "{agents} agents, but summary.json describes {}",
                summary.per_agent.len()
            ),
        ));
    }
    let step_set: BTreeSet<u64> = rows.iter().map(|r| r.0).collect();
    let index: HashMap<u64, usize> = step_set.iter().enumerate().map(|(i, &k)| (k, i)).collect();
    let ns = step_set.len();
    let mut values = vec![vec![vec![f64::NAN; ns]; width - 2]; agents];
    for (k, a, vals) in rows {
        let s = index[&k];
        for (c, v) in vals.into_iter().enumerate() {
            values[a][c][s] = v;
        }
    }
    Ok(RunData {
        dir: PathBuf::new(),
        summary,
        dims,
        agents,
        steps: step_set.into_iter().map(|k| k as f64).collect(),
        columns,
        values,
        packets: None,
    })
}

/// The header of trajectory.csv.
struct Header<'t> {
    names: Vec<&'t str>,
    /// Column name -> index after `step,agent`.
    columns: HashMap<String, usize>,
    /// The dimensions the columns show.
    dims: Dims,
}

fn parse_header<'t>(path: &Path, header: &'t str) -> Result<Header<'t>, PlotError> {
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    if names.len() < 2 || names[0] != "step" || names[1] != "agent" {
        return Err(input_err(
            path,
            "line 1: not a trajectory header (expected `step,agent,x_0,...`)",
        ));
    }
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    let mut columns = HashMap::new();
    for (c, name) in names[2..].iter().enumerate() {
        let group_ok = name
            .rsplit_once('_')
            .filter(|(g, j)| GROUPS.contains(g) && j.parse::<usize>().is_ok());
        if let Some((g, j)) = group_ok {
            let j: usize = j.parse().unwrap_or(usize::MAX);
            let cnt = counts.entry(g).or_insert(0);
            if j != *cnt {
                return Err(input_err(
                    path,
                    format!("line 1: column {name} out of order (expected {g}_{cnt})"),
                ));
            }
            *cnt += 1;
        } else if !SCALARS.contains(name) {
            return Err(input_err(path, format!("line 1: unknown column `{name}`")));
        }
        if columns.insert(name.to_string(), c).is_some() {
            return Err(input_err(
                path,
                format!("line 1: duplicate column `{name}`"),
            ));
        }
    }
    for required in ["x_0", "y_0", "triggered"] {
        if !columns.contains_key(required) {
            return Err(input_err(
                path,
                format!("line 1: missing column `{required}`"),
            ));
        }
    }
    let dim = |g: &str| counts.get(g).copied().unwrap_or(0);
    let dims = Dims {
        n: dim("x"),
        p: dim("y"),
        m: dim("u"),
        qa: dim("f_a"),
        qs: dim("f_s"),
    };
    for (g, want) in [
        ("x_hat", dims.n),
        ("f_a_hat", dims.qa),
        ("f_s_hat", dims.qs),
    ] {
        if dim(g) != want {
            return Err(input_err(
                path,
                format!("line 1: {} columns {g}_*, expected {want}", dim(g)),
            ));
        }
    }
    Ok(Header {
        names,
        columns,
        dims,
    })
}

/// Line `n` (1-based) of trajectory.csv, under the header `names`.
fn parse_row(path: &Path, n: usize, line: &str, names: &[&str]) -> Result<Row, PlotError> {
    let width = names.len();
    let fields: Vec<&str> = line.split(',').collect();
    if fields.len() != width {
        return Err(input_err(
            path,
            format!("line {n}: {} fields, expected {width}", fields.len()),
        ));
    }
    let step: u64 = fields[0]
        .trim()
        .parse()
        .map_err(|_| input_err(path, format!("line {n}: bad step `{}`", fields[0])))?;
    let agent: usize = fields[1]
        .trim()
        .parse()
        .map_err(|_| input_err(path, format!("line {n}: bad agent `{}`", fields[1])))?;
    if agent > 100_000 {
        return Err(input_err(
            path,
            format!("line {n}: agent {agent} out of range"),
        ));
    }
    let vals = fields[2..]
        .iter()
        .zip(&names[2..])
        .map(|(f, name)| {
            f.trim()
                .parse()
                .map_err(|_| input_err(path, format!("line {n}: column {name}: bad number `{f}`")))
        })
        .collect::<Result<Vec<f64>, PlotError>>()?;
    Ok((step, agent, vals))
}

fn parse_packets(path: &Path, text: &str, agents: usize) -> Result<Vec<Packet>, PlotError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim().starts_with("step,channel,from,to,delay") => {}
        _ => {
            return Err(input_err(
                path,
                "line 1: not a packets header (expected `step,channel,from,to,delay,copy_delay`)",
            ))
        }
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = |what: &str| input_err(path, format!("line {}: {what}", i + 1));
        if f.len() < 5 {
            return Err(bad(&format!("{} fields, expected 6", f.len())));
        }
        let step = f[0].parse().map_err(|_| bad("bad step"))?;
        let channel = [Channel::Sensor, Channel::Actuator]
            .into_iter()
            .find(|c| c.name() == f[1])
            .ok_or_else(|| bad(&format!("unknown channel `{}`", f[1])))?;
        let from: usize = f[2].parse().map_err(|_| bad("bad sender"))?;
        let to: usize = f[3].parse().map_err(|_| bad("bad receiver"))?;
        if from >= agents || to >= agents {
            return Err(bad("agent out of range"));
        }
        let delay = if f[4].is_empty() {
            None
        } else {
            Some(f[4].parse().map_err(|_| bad("bad delay"))?)
        };
        out.push(Packet {
            step,
            channel,
            from,
            to,
            delay,
        });
    }
    Ok(out)
}
