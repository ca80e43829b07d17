//! `ftc scenario`: a scenario file generated from a base file and a
//! topology family of N followers.
//!
//! The base file gives the system (`system.*`), the gains (`gains.*`: K,
//! Lbar, coupling) and the trigger, network and control sections, and
//! everything else the `/**` section sets, as defaults; the generator
//! replaces `topology.*`, `initial.*` and `faults.*` (and `name`,
//! `description`, and `steps` if asked). The output is a ROS 2 parameter
//! file like `params/*.yaml`, validated by loading it back the way `ftc
//! check` does before it is written. Same arguments, same bytes.
//!
//! Families (followers 1..=N, undirected, weight 1):
//! - `ring`: i ~ i + 1 (mod N). With N < 3 there is no ring: N = 2 is the
//!   path 1 ~ 2, N = 1 a single follower (documented choice).
//! - `ring-chords`: the ring plus chords i ~ i + s (mod N) from every
//!   follower i with (i - 1) divisible by `--chord-every` (default 1),
//!   s = `--chord-step` (default N / 2), 2 <= s <= N - 2; needs N >= 4.
//! - `star`: follower 1 (the hub) ~ every other follower.
//! - `grid`: a near-square grid (ceil(sqrt N) columns, filled row by row,
//!   the last row possibly short), 4-neighbour.
//! - `random-geometric`: N points uniform in the unit square from the seed;
//!   i ~ j when their distance is at most r. r is `--radius` or by default
//!   sqrt(2 ln N / (pi N)), raised if needed to the smallest radius that
//!   connects the points (the longest edge of their Euclidean minimum
//!   spanning tree), so the graph is always connected.
//! - `complete`: every pair.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use ftc_params::rng::{stream_seed, Rng};
use ftc_params::{
    agent_name, parse_overrides, CouplingMode, ParamFile, ParamMap, ParamValue, Scenario,
};

pub use ftc_params::TOPOLOGY_FAMILIES as FAMILIES;

#[derive(Args, Debug, Clone)]
pub struct ScenarioGenArgs {
    /// The base scenario file: its system.*, gains.* and trigger, network
    /// and control sections are kept; topology, initial states and faults
    /// are generated.
    pub base: PathBuf,
    /// Number of followers N (>= 1).
    #[arg(long, short = 'N')]
    pub followers: usize,
    /// Topology family.
    #[arg(long, short = 't', value_name = "FAMILY", value_parser = FAMILIES)]
    pub topology: String,
    /// Which followers the leader pins (weight 1): every:K (followers 1,
    /// 1 + K, ...), first:K (followers 1..=K) or all.
    #[arg(long, default_value = "first:1")]
    pub pinning: String,
    /// Seed of the initial states, the faults and the random-geometric points.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of random faults (actuator or sensor, step or sine, on random
    /// agents, onsets in the run); 0 = none.
    #[arg(long, default_value_t = 0)]
    pub faults: usize,
    /// Steps of the run (default: the base file's).
    #[arg(long)]
    pub steps: Option<u64>,
    /// The scenario's name (default: <base name>_<family>_<N>).
    #[arg(long)]
    pub name: Option<String>,
    /// Followers' initial states are uniform in [-S, S] per state.
    #[arg(long, default_value_t = 2.0, value_name = "S")]
    pub spread: f64,
    /// ring-chords: the chord i ~ i + s (default N / 2).
    #[arg(long)]
    pub chord_step: Option<usize>,
    /// ring-chords: a chord from every K-th follower (1, 1 + K, ...).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub chord_every: usize,
    /// random-geometric: the starting radius (raised until connected).
    #[arg(long)]
    pub radius: Option<f64>,
    /// Write the c that `gains.coupling: auto` chose as a number: later
    /// loads skip the search (minutes at 100 followers).
    #[arg(long)]
    pub fix_coupling: bool,
    /// Set any parameter of the generated file: -p name:=value (repeatable).
    #[arg(short = 'p', long = "param", value_name = "NAME:=VALUE")]
    pub params: Vec<String>,
    /// Output file (default: stdout).
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    pub output: Option<PathBuf>,
}

/// A topology family with its options.
#[derive(Debug, Clone, PartialEq)]
pub enum Family {
    Ring,
    RingChords { step: Option<usize>, every: usize },
    Star,
    Grid,
    RandomGeometric { radius: Option<f64> },
    Complete,
}

impl Family {
    pub fn name(&self) -> &'static str {
        match self {
            Family::Ring => "ring",
            Family::RingChords { .. } => "ring-chords",
            Family::Star => "star",
            Family::Grid => "grid",
            Family::RandomGeometric { .. } => "random-geometric",
            Family::Complete => "complete",
        }
    }
}

/// Which followers the leader pins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pinning {
    Every(usize),
    First(usize),
    All,
}

impl Pinning {
    pub fn parse(s: &str) -> Result<Pinning, String> {
        let bad = || format!("--pinning '{s}' is not every:K, first:K (K >= 1) or all");
        if s == "all" {
            return Ok(Pinning::All);
        }
        let (kind, k) = s.split_once(':').ok_or_else(bad)?;
        let k: usize = k.parse().map_err(|_| bad())?;
        if k == 0 {
            return Err(bad());
        }
        match kind {
            "every" => Ok(Pinning::Every(k)),
            "first" => Ok(Pinning::First(k)),
            _ => Err(bad()),
        }
    }

    /// g_i per follower (0-based), 1 or 0.
    pub fn gains(&self, n: usize) -> Result<Vec<f64>, String> {
        match *self {
            Pinning::All => Ok(vec![1.0; n]),
            Pinning::Every(k) => Ok((0..n).map(|i| if i % k == 0 { 1.0 } else { 0.0 }).collect()),
            Pinning::First(k) if k > n => Err(format!(
                "--pinning first:{k} pins more followers than there are ({n})"
            )),
            Pinning::First(k) => Ok((0..n).map(|i| if i < k { 1.0 } else { 0.0 }).collect()),
        }
    }
}

impl std::fmt::Display for Pinning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Pinning::Every(k) => write!(f, "every:{k}"),
            Pinning::First(k) => write!(f, "first:{k}"),
            Pinning::All => write!(f, "all"),
        }
    }
}

/// An undirected graph on followers 0..n (0-based), edges i < j.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    pub n: usize,
    pub edges: std::collections::BTreeSet<(usize, usize)>,
    /// What was built, for the header (e.g. the radius used).
    pub note: String,
}

impl Graph {
    fn new(n: usize) -> Graph {
        Graph {
            n,
            edges: Default::default(),
            note: String::new(),
        }
    }

    fn link(&mut self, i: usize, j: usize) {
        if i != j {
            self.edges.insert((i.min(j), i.max(j)));
        }
    }

    /// The flat, row-major adjacency (weights 1).
    pub fn adjacency(&self) -> Vec<f64> {
        let mut a = vec![0.0; self.n * self.n];
        for &(i, j) in &self.edges {
            a[i * self.n + j] = 1.0;
            a[j * self.n + i] = 1.0;
        }
        a
    }

    pub fn degrees(&self) -> Vec<usize> {
        let mut d = vec![0; self.n];
        for &(i, j) in &self.edges {
            d[i] += 1;
            d[j] += 1;
        }
        d
    }

    pub fn connected(&self) -> bool {
        let adj = nalgebra::DMatrix::from_row_slice(self.n, self.n, &self.adjacency());
        let mut pin = vec![0.0; self.n];
        if let Some(p) = pin.first_mut() {
            *p = 1.0;
        }
        ftc_params::linalg::unreachable_followers(&adj, &pin).is_empty()
    }
}

/// Stream tags of the seed (so that, e.g., more faults leave the initial
/// states as they were).
const STREAM_INITIAL: u64 = 1;
const STREAM_FAULTS: u64 = 2;
const STREAM_POINTS: u64 = 3;

fn below(rng: &mut Rng, n: usize) -> usize {
    ((rng.uniform() * n as f64) as usize).min(n - 1)
}

fn round_to(x: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    let r = (x * s).round() / s;
    if r == 0.0 {
        0.0 // no -0.0 in the file
    } else {
        r
    }
}

/// The graph of a family on n followers.
pub fn topology(family: &Family, n: usize, seed: u64) -> Result<Graph, String> {
    if n == 0 {
        return Err("--followers must be >= 1".into());
    }
    let mut g = Graph::new(n);
    match family {
        Family::Ring => {
            for i in 0..n {
                g.link(i, (i + 1) % n);
            }
            if n < 3 {
                g.note = format!("a ring needs 3 followers: with {n}, the path");
            }
        }
        Family::RingChords { step, every } => {
            if n < 4 {
                return Err(format!(
                    "ring-chords needs at least 4 followers (a chord i ~ i + s with 2 <= s <= N - 2); with {n} use ring or complete"
                ));
            }
            let s = step.unwrap_or(n / 2);
            if s < 2 || s > n - 2 {
                return Err(format!(
                    "--chord-step {s} is outside 2..={} (1 and N - 1 are ring edges)",
                    n - 2
                ));
            }
            if *every == 0 {
                return Err("--chord-every must be >= 1".into());
            }
            for i in 0..n {
                g.link(i, (i + 1) % n);
            }
            for i in (0..n).step_by(*every) {
                g.link(i, (i + s) % n);
            }
            g.note = format!("chords i ~ i + {s} from every {every}-th follower");
        }
        Family::Star => {
            for j in 1..n {
                g.link(0, j);
            }
            g.note = "hub follower_1".into();
        }
        Family::Grid => {
            let cols = (1..=n).find(|c| c * c >= n).unwrap_or(n);
            let rows = n.div_ceil(cols);
            for i in 0..n {
                if (i + 1) % cols != 0 && i + 1 < n {
                    g.link(i, i + 1);
                }
                if i + cols < n {
                    g.link(i, i + cols);
                }
            }
            g.note = format!("{rows} rows x {cols} columns, filled row by row");
        }
        Family::RandomGeometric { radius } => random_geometric(&mut g, *radius, seed)?,
        Family::Complete => {
            for i in 0..n {
                for j in i + 1..n {
                    g.link(i, j);
                }
            }
        }
    }
    debug_assert!(g.connected());
    Ok(g)
}

/// Links the followers at points drawn uniformly in the unit square from
/// `seed` that are within the radius (by default the connectivity radius
/// sqrt(2 ln n / (pi n)), raised to connect them if it does not).
fn random_geometric(g: &mut Graph, radius: Option<f64>, seed: u64) -> Result<(), String> {
    let n = g.n;
    if let Some(r) = radius {
        if !(r.is_finite() && r > 0.0) {
            return Err(format!("--radius {r} must be a number > 0"));
        }
    }
    let mut rng = Rng::new(stream_seed(seed, &[STREAM_POINTS]));
    let pts: Vec<(f64, f64)> = (0..n).map(|_| (rng.uniform(), rng.uniform())).collect();
    let d2 = |i: usize, j: usize| {
        let (dx, dy) = (pts[i].0 - pts[j].0, pts[i].1 - pts[j].1);
        dx * dx + dy * dy
    };
    let r0 = radius.unwrap_or_else(|| {
        let nf = n.max(2) as f64;
        (2.0 * nf.ln() / (std::f64::consts::PI * nf)).sqrt()
    });
    let bottleneck2 = connecting_radius2(n, &d2);
    let r2 = (r0 * r0).max(bottleneck2);
    for i in 0..n {
        for j in i + 1..n {
            if d2(i, j) <= r2 {
                g.link(i, j);
            }
        }
    }
    g.note = format!(
        "points uniform in the unit square from seed {seed}, radius {:.4}{}",
        r2.sqrt(),
        if r2 > r0 * r0 {
            format!(" (raised from {r0:.4} to connect them)")
        } else {
            String::new()
        }
    );
    Ok(())
}

/// The square of the smallest radius that connects the points: the longest
/// edge of their minimum spanning tree (Prim), from squared distances.
fn connecting_radius2(n: usize, d2: &impl Fn(usize, usize) -> f64) -> f64 {
    let mut bottleneck2: f64 = 0.0;
    let mut best = vec![f64::INFINITY; n];
    let mut done = vec![false; n];
    best[0] = 0.0;
    for _ in 0..n {
        let mut k = usize::MAX;
        for i in 0..n {
            if !done[i] && (k == usize::MAX || best[i] < best[k]) {
                k = i;
            }
        }
        done[k] = true;
        bottleneck2 = bottleneck2.max(best[k]);
        for i in 0..n {
            if !done[i] {
                best[i] = best[i].min(d2(k, i));
            }
        }
    }
    bottleneck2
}

/// Faults on random agents (the leader included), onsets in
/// [steps / 10, steps / 2], written into `map` as `faults.*` entries;
/// `widths` are (q_a, q_s).
fn draw_faults(map: &mut ParamMap, spec: &Spec, steps: u64, widths: (usize, usize)) {
    let (qa, qs) = widths;
    let nf = spec.followers;
    let mut rng = Rng::new(stream_seed(spec.seed, &[STREAM_FAULTS]));
    let width = spec.faults.to_string().len();
    for f in 1..=spec.faults {
        let agent = below(&mut rng, nf + 1);
        let actuator = rng.uniform() < 0.5;
        let (kind, comps) = if actuator {
            ("actuator", qa)
        } else {
            ("sensor", qs)
        };
        let component = below(&mut rng, comps);
        let sine = rng.uniform() < 0.5;
        let (lo, hi) = (steps / 10, (steps / 2).max(steps / 10 + 1));
        let onset = lo + below(&mut rng, (hi - lo) as usize) as u64;
        let amplitude = round_to(0.5 + rng.uniform(), 3);
        let sign = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
        let key = format!("faults.fault{f:0width$}_{}_{kind}", agent_name(agent));
        let put = |map: &mut ParamMap, k: &str, v: ParamValue| {
            map.insert(format!("{key}.{k}"), v);
        };
        put(map, "agent", ParamValue::Integer(agent as i64));
        put(map, "kind", ParamValue::String(kind.into()));
        put(map, "component", ParamValue::Integer(component as i64));
        put(map, "onset", ParamValue::Integer(onset as i64));
        if sine {
            let freq = round_to(0.05 + 0.25 * rng.uniform(), 3);
            put(map, "shape", ParamValue::String("sine".into()));
            put(map, "amplitude", ParamValue::Double(amplitude));
            put(map, "frequency", ParamValue::Double(freq));
        } else {
            put(map, "shape", ParamValue::String("step".into()));
            put(map, "amplitude", ParamValue::Double(sign * amplitude));
        }
    }
}

/// What to generate (the pure part of `ftc scenario`).
#[derive(Debug, Clone)]
pub struct Spec {
    pub followers: usize,
    pub family: Family,
    pub pinning: Pinning,
    pub seed: u64,
    pub faults: usize,
    pub steps: Option<u64>,
    pub name: Option<String>,
    pub spread: f64,
    pub fix_coupling: bool,
    /// `-p` overrides, applied last.
    pub overrides: ParamMap,
}

impl Spec {
    pub fn from_args(a: &ScenarioGenArgs) -> Result<Spec, String> {
        let family = match a.topology.as_str() {
            "ring" => Family::Ring,
            "ring-chords" => Family::RingChords {
                step: a.chord_step,
                every: a.chord_every,
            },
            "star" => Family::Star,
            "grid" => Family::Grid,
            "random-geometric" => Family::RandomGeometric { radius: a.radius },
            "complete" => Family::Complete,
            other => {
                return Err(format!(
                    "--topology '{other}' is not one of {}",
                    FAMILIES.join(", ")
                ))
            }
        };
        Ok(Spec {
            followers: a.followers,
            family,
            pinning: Pinning::parse(&a.pinning)?,
            seed: a.seed,
            faults: a.faults,
            steps: a.steps,
            name: a.name.clone(),
            spread: a.spread,
            fix_coupling: a.fix_coupling,
            overrides: parse_overrides(a.params.iter().map(|s| s.as_str()))
                .map_err(|e| e.to_string())?,
        })
    }
}

/// A generated scenario: the file's text and what loading it gave.
pub struct Generated {
    pub text: String,
    pub scenario: Scenario,
    pub graph: Graph,
}

/// Generates the file from a parsed base file (`origin` names it). The
/// text is validated by parsing and loading it as `ftc check` does; an
/// error is the message to print (exit code 2).
pub fn generate(
    base: &ParamFile,
    origin: &str,
    spec: &Spec,
    command: &str,
) -> Result<Generated, String> {
    let nf = spec.followers;
    if nf == 0 {
        return Err("--followers must be >= 1".into());
    }
    if !(spec.spread.is_finite() && spec.spread >= 0.0) {
        return Err(format!("--spread {} must be a number >= 0", spec.spread));
    }
    if spec.steps == Some(0) {
        return Err("--steps must be >= 1".into());
    }
    let graph = topology(&spec.family, nf, spec.seed)?;
    let pinning = spec.pinning.gains(nf)?;

    // The base: loaded (allowing an unstable loop: only the generated one
    // must be stable) for its dimensions, steps and leader state.
    let global = base.global();
    let mut unchecked = global.clone();
    unchecked.insert("allow_unstable".into(), ParamValue::Bool(true));
    let b = Scenario::from_map(&unchecked)
        .map_err(|e| format!("the base scenario {origin} is invalid: {e}"))?;
    let (n, qa, qs) = (b.dims.n, b.dims.qa, b.dims.qs);

    let mut map: ParamMap = global
        .into_iter()
        .filter(|(k, _)| {
            !(k.starts_with("topology.")
                || k.starts_with("initial.")
                || k.starts_with("faults.")
                || k == "description")
        })
        .collect();
    let steps = spec.steps.unwrap_or(b.steps);
    map.insert("steps".into(), ParamValue::Integer(steps as i64));
    if let Some(ParamValue::Integer(s)) = map.get("settle_step") {
        if *s as u64 >= steps {
            map.remove("settle_step");
        }
    }
    let family = spec.family.name();
    let name = spec
        .name
        .clone()
        .unwrap_or_else(|| format!("{}_{}_{nf}", b.name, family.replace('-', "_")));
    map.insert("name".into(), ParamValue::String(name));
    map.insert(
        "description".into(),
        ParamValue::String(format!(
            "generated by ftc scenario from {origin}: {family} of {nf} followers, seed {}, {} faults",
            spec.seed, spec.faults
        )),
    );
    map.insert("topology.followers".into(), ParamValue::Integer(nf as i64));
    map.insert(
        "topology.adjacency".into(),
        ParamValue::DoubleArray(graph.adjacency()),
    );
    map.insert(
        "topology.pinning".into(),
        ParamValue::DoubleArray(pinning.clone()),
    );

    // Initial states: the leader's from the base, the followers' drawn.
    let mut rng = Rng::new(stream_seed(spec.seed, &[STREAM_INITIAL]));
    let mut x0: Vec<f64> = b.x0[0].iter().copied().collect();
    for _ in 0..nf * n {
        x0.push(round_to(spec.spread * (2.0 * rng.uniform() - 1.0), 4));
    }
    map.insert("initial.x".into(), ParamValue::DoubleArray(x0));

    draw_faults(&mut map, spec, steps, (qa, qs));
    for (k, v) in &spec.overrides {
        map.insert(k.clone(), v.clone());
    }

    let (text, sc) = validate(&map, spec, command, origin, &graph, &pinning)?;
    if spec.fix_coupling && sc.coupling_mode == CouplingMode::Auto {
        map.insert("gains.coupling".into(), ParamValue::Double(sc.coupling));
        let (text, scenario) = validate(&map, spec, command, origin, &graph, &pinning)?;
        return Ok(Generated {
            text,
            scenario,
            graph,
        });
    }
    Ok(Generated {
        text,
        scenario: sc,
        graph,
    })
}

/// Writes the file and loads it back as `ftc check` does.
fn validate(
    map: &ParamMap,
    spec: &Spec,
    command: &str,
    origin: &str,
    graph: &Graph,
    pinning: &[f64],
) -> Result<(String, Scenario), String> {
    let body = emit(map);
    let parsed = ParamFile::parse(&body, "the generated scenario")
        .map_err(|e| format!("internal error: the generated file does not parse: {e}"))?;
    if parsed.global() != *map {
        return Err("internal error: the generated file does not read back as written".into());
    }
    let sc = Scenario::from_file(&parsed, &ParamMap::new()).map_err(|e| {
        let mut msg = format!("the generated scenario does not load: {e}");
        if e.param == "gains.coupling" {
            match map.get("gains.coupling") {
                Some(ParamValue::String(s)) if s == "auto" => {
                    let (lo, hi) = ls_spread(graph, pinning);
                    write!(
                        msg,
                        "\nhint: no coupling c works for this graph with the base's K: the eigenvalues of L_s = L + diag(g) span [{lo:.3}, {hi:.3}] (ratio {:.1}), and c L_s must fit K's stable range; try a sparser topology (ring, grid), more pinned followers, or generate with `-p allow_unstable:=true` and design K for it with `ftc design --network FILE`",
                        hi / lo
                    )
                    .expect("string")
                }
                Some(v) => write!(
                    msg,
                    "\nhint: the base's gains.coupling = {v} is fixed and too large for this graph; use `-p gains.coupling:=auto` (or a smaller c)"
                )
                .expect("string"),
                None => {}
            }
        }
        msg
    })?;
    let degrees = graph.degrees();
    let pinned: Vec<String> = pinning
        .iter()
        .enumerate()
        .filter(|(_, g)| **g > 0.0)
        .map(|(i, _)| (i + 1).to_string())
        .collect();
    let mut head = String::new();
    let _ = writeln!(
        head,
        "# Generated by `ftc scenario` (edit the command, not the file):"
    );
    let _ = writeln!(head, "#   {command}");
    let _ = writeln!(
        head,
        "# From {origin}: its system.*, gains.* and trigger, network, control sections."
    );
    let _ = writeln!(
        head,
        "# Topology: {} of {} followers, {} edges, degrees {}..{}{}; pinned: {} (pinning {}).",
        spec.family.name(),
        graph.n,
        graph.edges.len(),
        degrees.iter().min().unwrap_or(&0),
        degrees.iter().max().unwrap_or(&0),
        if graph.note.is_empty() {
            String::new()
        } else {
            format!(" ({})", graph.note)
        },
        if pinned.len() > 12 {
            format!("{} followers", pinned.len())
        } else {
            format!("followers {}", pinned.join(", "))
        },
        spec.pinning
    );
    let _ = writeln!(
        head,
        "# Initial states: the leader's from the base, the followers' uniform in [-{}, {}] (seed {}); {} random faults (seed {}).",
        spec.spread, spec.spread, spec.seed, spec.faults, spec.seed
    );
    let _ = writeln!(head, "# Loaded: {}", sc.coupling_note());
    if spec.fix_coupling {
        let _ = writeln!(
            head,
            "# gains.coupling: the c that `auto` chose for this graph, written as a number (--fix-coupling)."
        );
    }
    Ok((head + &body, sc))
}

/// The smallest and largest eigenvalue of L_s = L + diag(g).
fn ls_spread(graph: &Graph, pinning: &[f64]) -> (f64, f64) {
    let n = graph.n;
    let mut ls = -nalgebra::DMatrix::from_row_slice(n, n, &graph.adjacency());
    for (i, d) in graph.degrees().iter().enumerate() {
        ls[(i, i)] = *d as f64 + pinning[i];
    }
    let e = ls.symmetric_eigenvalues();
    (e.min(), e.max())
}

/// Preferred order of the keys of a mapping (by its dotted path); other
/// keys follow in name order.
fn key_order(path: &str) -> &'static [&'static str] {
    match path {
        "" => &[
            "name",
            "description",
            "steps",
            "sample_time",
            "settle_step",
            "allow_unstable",
            "system",
            "topology",
            "gains",
            "trigger",
            "network",
            "control",
            "initial",
            "faults",
        ],
        "system" => &["n", "m", "p", "qa", "qs", "A", "B", "C", "E", "F"],
        "topology" => &["followers", "adjacency", "pinning"],
        "gains" => &["K", "Lbar", "L", "H", "M2", "coupling"],
        "trigger" => &["law", "lambda", "mu", "h", "sigma0", "eps"],
        "network" => &["tau_bar", "delay", "loss", "seed"],
        "control" => &["feedforward", "prediction", "delay_compensation", "ftc"],
        "initial" => &["x", "x_hat", "f_a_hat"],
        _ if path.starts_with("faults.") => &[
            "agent",
            "kind",
            "component",
            "shape",
            "onset",
            "amplitude",
            "frequency",
        ],
        _ => &[],
    }
}

/// Entries per line of an array (a matrix's row length), by name.
fn row_length(map: &ParamMap, name: &str) -> usize {
    let int = |k: &str| match map.get(k) {
        Some(ParamValue::Integer(i)) if *i > 0 => *i as usize,
        _ => 16,
    };
    match name {
        "system.A" | "system.C" | "gains.K" | "initial.x" | "initial.x_hat" => int("system.n"),
        "system.B" => int("system.m"),
        "system.E" | "initial.f_a_hat" => int("system.qa"),
        "system.F" => int("system.qs"),
        "gains.Lbar" | "gains.L" | "gains.H" | "gains.M2" => int("system.p"),
        "topology.adjacency" | "topology.laplacian" => int("topology.followers"),
        _ => 16,
    }
}

enum Node<'a> {
    Leaf(&'a str, &'a ParamValue),
    Map(BTreeMap<String, Node<'a>>),
}

fn emit(map: &ParamMap) -> String {
    let mut root = BTreeMap::new();
    for (k, v) in map {
        let parts: Vec<&str> = k.split('.').collect();
        let mut at = &mut root;
        for p in &parts[..parts.len() - 1] {
            let e = at
                .entry(p.to_string())
                .or_insert_with(|| Node::Map(BTreeMap::new()));
            at = match e {
                Node::Map(m) => m,
                // A name that is both a value and a prefix: the read-back
                // check reports it.
                Node::Leaf(..) => return String::new(),
            };
        }
        at.insert(parts[parts.len() - 1].to_string(), Node::Leaf(k, v));
    }
    let mut out = String::from("/**:\n  ros__parameters:\n");
    emit_map(&mut out, map, "", &root, 4);
    out
}

fn emit_map(out: &mut String, map: &ParamMap, path: &str, m: &BTreeMap<String, Node>, ind: usize) {
    let order = key_order(path);
    let mut keys: Vec<&String> = m.keys().collect();
    keys.sort_by_key(|k| {
        (
            order.iter().position(|o| o == k).unwrap_or(order.len()),
            (*k).clone(),
        )
    });
    for k in keys {
        let pad = " ".repeat(ind);
        match &m[k] {
            Node::Map(sub) => {
                let _ = writeln!(out, "{pad}{k}:");
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                emit_map(out, map, &p, sub, ind + 2);
            }
            Node::Leaf(full, v) => {
                let head = format!("{pad}{k}: ");
                let _ = writeln!(out, "{head}{}", value(v, row_length(map, full), head.len()));
            }
        }
    }
}

fn double(x: f64) -> String {
    let s = format!("{x:?}");
    // "1e-5" -> "1.0e-5": a float in every YAML schema.
    match s.find('e') {
        Some(i) if !s[..i].contains('.') => format!("{}.0{}", &s[..i], &s[i..]),
        _ => s,
    }
}

fn string(s: &str) -> String {
    let plain = !s.is_empty()
        && s.starts_with(|c: char| c.is_ascii_alphabetic())
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if plain && serde_yaml::from_str::<serde_yaml::Value>(s).ok() == Some(s.into()) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "''"))
    }
}

fn value(v: &ParamValue, row: usize, col: usize) -> String {
    let items: Vec<String> = match v {
        ParamValue::Bool(b) => return b.to_string(),
        ParamValue::Integer(i) => return i.to_string(),
        ParamValue::Double(d) => return double(*d),
        ParamValue::String(s) => return string(s),
        ParamValue::BoolArray(a) => a.iter().map(|b| b.to_string()).collect(),
        ParamValue::IntegerArray(a) => a.iter().map(|i| i.to_string()).collect(),
        ParamValue::DoubleArray(a) => a.iter().map(|d| double(*d)).collect(),
        ParamValue::StringArray(a) => a.iter().map(|s| string(s)).collect(),
    };
    let rows: Vec<String> = items.chunks(row.max(1)).map(|c| c.join(", ")).collect();
    let sep = format!(",\n{}", " ".repeat(col + 1));
    format!("[{}]", rows.join(&sep))
}

/// The command line as typed (arguments with spaces or quotes quoted).
fn command_line() -> String {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    args.insert(0, "ftc".into());
    let quoted: Vec<String> = args
        .iter()
        .map(|a| {
            if !a.is_empty()
                && a.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./:=,+@%".contains(c))
            {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', r"'\''"))
            }
        })
        .collect();
    quoted.join(" ")
}

pub fn run(a: ScenarioGenArgs) -> ExitCode {
    let spec = match Spec::from_args(&a) {
        Ok(s) => s,
        Err(e) => return crate::fail_input(e),
    };
    let origin = a.base.display().to_string();
    let base = match ParamFile::load(&a.base) {
        Ok(f) => f,
        Err(e) => return crate::fail_input(format!("the base scenario: {e}")),
    };
    let others: Vec<&str> = base
        .sections
        .iter()
        .filter(|s| s.pattern != "/**")
        .map(|s| s.pattern.as_str())
        .collect();
    if !others.is_empty() {
        eprintln!(
            "note: the base's sections for single nodes ({}) are not carried over",
            others.join(", ")
        );
    }
    let coupling = spec
        .overrides
        .get("gains.coupling")
        .cloned()
        .or_else(|| base.global().get("gains.coupling").cloned());
    if spec.followers >= 50 && matches!(&coupling, None | Some(ParamValue::String(_))) {
        eprintln!(
            "note: gains.coupling is auto: certifying it for {} followers searches c over dense matrices and may take minutes (--fix-coupling saves later loads the search)",
            spec.followers
        );
    }
    let g = match generate(&base, &origin, &spec, &command_line()) {
        Ok(g) => g,
        Err(e) => return crate::fail_input(e),
    };
    match &a.output {
        None => {
            print!("{}", g.text);
            ExitCode::SUCCESS
        }
        Some(path) => match std::fs::write(path, &g.text) {
            Ok(()) => {
                eprintln!(
                    "wrote {}: {} ({} followers, {} edges); {}",
                    path.display(),
                    g.scenario.name,
                    g.graph.n,
                    g.graph.edges.len(),
                    g.scenario.coupling_note()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: cannot write {}: {e}", path.display());
                ExitCode::from(1)
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_file(name: &str) -> (ParamFile, String) {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(name);
        (ParamFile::load(&p).unwrap(), name.to_string())
    }

    /// A ring with chords (`step` None: the default chord).
    fn chords(step: Option<usize>, every: usize) -> Family {
        Family::RingChords { step, every }
    }

    fn spec(family: Family, n: usize) -> Spec {
        Spec {
            followers: n,
            family,
            pinning: Pinning::First(1),
            seed: 1,
            faults: 0,
            steps: None,
            name: None,
            spread: 2.0,
            fix_coupling: false,
            overrides: ParamMap::new(),
        }
    }

    fn families() -> Vec<Family> {
        vec![
            Family::Ring,
            chords(None, 1),
            Family::Star,
            Family::Grid,
            Family::RandomGeometric { radius: None },
            Family::Complete,
        ]
    }

    fn symmetric(g: &Graph) -> bool {
        let a = g.adjacency();
        (0..g.n)
            .all(|i| a[i * g.n + i] == 0.0 && (0..g.n).all(|j| a[i * g.n + j] == a[j * g.n + i]))
    }

    #[test]
    fn every_family_is_symmetric_and_connected() {
        for f in families() {
            for n in [4, 5, 9, 12, 17, 30] {
                let g = topology(&f, n, 3).unwrap();
                assert!(symmetric(&g), "{f:?} {n}");
                assert!(g.connected(), "{f:?} {n}");
            }
        }
    }

    #[test]
    fn degree_structure() {
        let d = |f: Family, n: usize| topology(&f, n, 1).unwrap().degrees();
        assert!(d(Family::Ring, 10).iter().all(|&k| k == 2));
        assert!(d(Family::Complete, 7).iter().all(|&k| k == 6));
        let star = d(Family::Star, 8);
        assert_eq!(star[0], 7);
        assert!(star[1..].iter().all(|&k| k == 1));
        // ring-chords, N even, s = N / 2: every follower has one chord.
        assert!(d(chords(None, 1), 10).iter().all(|&k| k == 3));
        // N odd, s = (N - 1) / 2: chords both ways.
        assert!(d(chords(None, 1), 11).iter().all(|&k| k == 4));
        let g = topology(&chords(Some(3), 4), 12, 1).unwrap();
        assert_eq!(g.edges.len(), 12 + 3);
        assert!(g.edges.contains(&(0, 3)) && g.edges.contains(&(4, 7)));
        // A full 4 x 3 grid: 4 corners of degree 2, 2..4 elsewhere.
        let grid = d(Family::Grid, 12);
        assert_eq!(grid.iter().filter(|&&k| k == 2).count(), 4);
        assert_eq!(grid.iter().filter(|&&k| k == 4).count(), 2);
        assert!(grid.iter().all(|&k| (2..=4).contains(&k)));
        assert_eq!(topology(&Family::Grid, 12, 1).unwrap().edges.len(), 17);
        // 8x8
        let grid = d(Family::Grid, 64);
        assert!(grid.iter().all(|&k| (2..=4).contains(&k)));
        assert_eq!(grid.iter().filter(|&&k| k == 4).count(), 36);
        // A short last row: degrees 1..4, still connected.
        let grid = d(Family::Grid, 10);
        assert!(grid.iter().all(|&k| (1..=4).contains(&k)));
    }

    #[test]
    fn random_geometric_raises_the_radius_until_connected() {
        let f = Family::RandomGeometric { radius: Some(0.01) };
        for seed in 0..20 {
            let g = topology(&f, 40, seed).unwrap();
            assert!(g.connected() && symmetric(&g), "seed {seed}");
            assert!(g.note.contains("raised"), "{}", g.note);
        }
        // The same seed, the same graph; another seed, another.
        let f = Family::RandomGeometric { radius: None };
        assert_eq!(topology(&f, 50, 5).unwrap(), topology(&f, 50, 5).unwrap());
        assert_ne!(
            topology(&f, 50, 5).unwrap().edges,
            topology(&f, 50, 6).unwrap().edges
        );
        assert!(topology(&Family::RandomGeometric { radius: Some(-1.0) }, 5, 1).is_err());
    }

    #[test]
    fn small_graphs() {
        // A ring of 1 or 2 followers is the path; ring-chords refuses.
        assert!(topology(&Family::Ring, 1, 1).unwrap().edges.is_empty());
        assert_eq!(topology(&Family::Ring, 2, 1).unwrap().edges.len(), 1);
        assert_eq!(topology(&Family::Ring, 3, 1).unwrap().edges.len(), 3);
        let e = topology(&chords(None, 1), 3, 1).unwrap_err();
        assert!(e.contains("at least 4"), "{e}");
        let e = topology(&chords(Some(1), 1), 8, 1).unwrap_err();
        assert!(e.contains("--chord-step"), "{e}");
        for f in families() {
            assert!(topology(&f, 0, 1).unwrap_err().contains(">= 1"));
        }
        let (base, origin) = repo_file("params/paper_tuned.yaml");
        for f in families() {
            for n in [1, 2] {
                let r = generate(&base, &origin, &spec(f.clone(), n), "ftc scenario");
                match (&f, r) {
                    (Family::RingChords { .. }, r) => assert!(r.is_err()),
                    (_, Ok(g)) => assert_eq!(g.scenario.dims.followers, n),
                    (_, Err(e)) => panic!("{f:?} {n}: {e}"),
                }
            }
        }
    }

    #[test]
    fn pinning() {
        assert_eq!(Pinning::parse("all").unwrap().gains(3).unwrap(), [1.0; 3]);
        assert_eq!(
            Pinning::parse("every:3").unwrap().gains(7).unwrap(),
            [1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]
        );
        assert_eq!(
            Pinning::parse("first:2").unwrap().gains(4).unwrap(),
            [1.0, 1.0, 0.0, 0.0]
        );
        assert!(Pinning::parse("first:5").unwrap().gains(4).is_err());
        for bad in ["", "some", "every:0", "first:x", "last:2", "every"] {
            assert!(Pinning::parse(bad).is_err(), "{bad}");
        }
        let (base, origin) = repo_file("params/paper_tuned.yaml");
        let mut s = spec(Family::Grid, 9);
        s.pinning = Pinning::Every(4);
        let g = generate(&base, &origin, &s, "ftc scenario").unwrap();
        assert_eq!(
            g.scenario.pinning,
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        );
    }

    #[test]
    fn every_family_loads_and_is_deterministic() {
        let (base, origin) = repo_file("params/paper_tuned.yaml");
        for f in families() {
            // The paper's K allows c L_s's eigenvalues a narrow range: a
            // star or complete graph of more than 4 followers has none.
            let n = match f {
                Family::Star | Family::Complete => 4,
                _ => 10,
            };
            let mut s = spec(f.clone(), n);
            s.faults = 3;
            let a = generate(&base, &origin, &s, "ftc scenario x").unwrap();
            let b = generate(&base, &origin, &s, "ftc scenario x").unwrap();
            assert_eq!(a.text, b.text, "{f:?}");
            // What is written loads as `ftc check` loads it.
            let back =
                Scenario::from_file(&ParamFile::parse(&a.text, "t").unwrap(), &ParamMap::new())
                    .unwrap();
            assert_eq!(back, a.scenario);
            assert_eq!(back.faults.len(), 3);
            assert!(back.faults.iter().all(|x| x.onset >= 30 && x.onset < 150));
            assert!(a.text.starts_with("# Generated by `ftc scenario`"));
            assert!(a.text.contains("\n#   ftc scenario x\n"));
            // The base's gains and sections are kept.
            assert_eq!(back.trigger[0].mu, 0.05);
            assert!(back.control.feedforward);
            assert_eq!(back.coupling_mode, CouplingMode::Auto);
            // Followers' states are in [-2, 2]; the leader's is the base's.
            assert_eq!(back.x0[0].as_slice(), [1.0, 1.0]);
            assert!(back.x0[1..].iter().flatten().all(|x| x.abs() <= 2.0));
            s.seed = 2;
            let c = generate(&base, &origin, &s, "ftc scenario x").unwrap();
            assert_ne!(a.text, c.text, "{f:?}");
            assert_ne!(c.scenario.x0, a.scenario.x0);
        }
    }

    #[test]
    fn a_fixed_coupling_too_large_is_refused_with_a_hint() {
        let (base, origin) = repo_file("params/paper_tuned.yaml");
        let mut s = spec(chords(None, 1), 10);
        s.overrides
            .insert("gains.coupling".into(), ParamValue::Double(1.0));
        let e = generate(&base, &origin, &s, "ftc scenario").err().unwrap();
        assert!(
            e.contains("does not load") && e.contains("gains.coupling"),
            "{e}"
        );
        assert!(e.contains("gains.coupling:=auto"), "{e}");
        // A star of 8 (L_s's eigenvalues 1..8 apart) was refused here with
        // "no coupling c works": every candidate's networked-loop radius had
        // come out infinite, nalgebra's Schur iteration stalling on the
        // loop's repeated eigenvalues (linalg::hqr is the fallback now). A c
        // exists, and the loop is certified with it.
        let g = generate(&base, &origin, &spec(Family::Star, 8), "ftc scenario").unwrap();
        assert!(g.scenario.coupling > 0.0 && g.scenario.coupling < 1.0);
        assert!(g.scenario.radii.network < 1.0, "{:?}", g.scenario.radii);
        // --fix-coupling writes auto's c.
        let mut s = spec(Family::Ring, 6);
        s.fix_coupling = true;
        let g = generate(&base, &origin, &s, "ftc scenario").unwrap();
        assert!(matches!(g.scenario.coupling_mode, CouplingMode::Fixed(_)));
        let auto = generate(&base, &origin, &spec(Family::Ring, 6), "ftc scenario").unwrap();
        assert_eq!(g.scenario.coupling, auto.scenario.coupling);
        assert_eq!(g.scenario.radii, auto.scenario.radii);
    }

    #[test]
    fn a_hundred_followers_on_a_ring_with_chords() {
        // c fixed (the one auto chooses: README) so that the test takes
        // seconds; the CLI test loads it with auto.
        let (base, origin) = repo_file("params/paper_tuned.yaml");
        let mut s = spec(chords(None, 1), 100);
        s.faults = 4;
        s.overrides
            .insert("gains.coupling".into(), ParamValue::Double(0.119));
        let g = generate(&base, &origin, &s, "ftc scenario").unwrap();
        assert_eq!(g.scenario.dims.followers, 100);
        assert_eq!(g.graph.edges.len(), 150);
        assert!(g.scenario.radii.network < 1.0);
    }

    #[test]
    fn a_bad_base_is_refused() {
        let f = ParamFile::parse("/**:\n  ros__parameters:\n    steps: 10\n", "t").unwrap();
        let e = generate(&f, "t", &spec(Family::Ring, 4), "x")
            .err()
            .unwrap();
        assert!(e.contains("base scenario t is invalid"), "{e}");
        let (base, origin) = repo_file("params/paper_tuned.yaml");
        let mut s = spec(Family::Ring, 4);
        s.steps = Some(0);
        assert!(generate(&base, &origin, &s, "x").is_err());
        s.steps = Some(40);
        s.spread = f64::NAN;
        assert!(generate(&base, &origin, &s, "x").is_err());
        assert!(generate(&base, &origin, &spec(Family::Ring, 0), "x").is_err());
    }

    #[test]
    fn values_read_back() {
        for x in [1e-5, 1.5e20, -0.25, 3.0, 1e300] {
            let t = format!("/**:\n  ros__parameters:\n    a: {}\n", double(x));
            let g = ParamFile::parse(&t, "t").unwrap().global();
            assert_eq!(g["a"], ParamValue::Double(x), "{t}");
        }
        for s in ["auto", "true", "1.0", "a b: c", "it's", "", "null", "-x"] {
            let t = format!("/**:\n  ros__parameters:\n    a: {}\n", string(s));
            let g = ParamFile::parse(&t, "t").unwrap().global();
            assert_eq!(g["a"], ParamValue::String(s.into()), "{t}");
        }
    }
}
