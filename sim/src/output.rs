//! Run outputs: `trajectory.csv` (one row per step and agent), `packets.csv`
//! (every packet handed to the relay and its fate) and `summary.json`.
//! Floats are printed in Rust's shortest round-trip form, so reading them
//! back gives the exact same f64.

use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;

use ftc_params::Dims;

use crate::{PacketEvent, Recorder, Row, Summary};

/// The trajectory.csv header for these dimensions.
pub fn trajectory_header(d: &Dims) -> String {
    let mut cols = vec!["step".to_string(), "agent".to_string()];
    let mut add = |name: &str, n: usize| {
        for i in 0..n {
            cols.push(format!("{name}_{i}"));
        }
    };
    add("x", d.n);
    add("y", d.p);
    add("u", d.m);
    add("x_hat", d.n);
    add("f_a", d.qa);
    add("f_a_hat", d.qa);
    add("f_s", d.qs);
    add("f_s_hat", d.qs);
    cols.push("triggered".into());
    cols.push("sigma".into());
    cols.push("err_norm".into());
    cols.join(",")
}

/// Appends `v` in shortest round-trip form.
#[inline]
pub fn push_f64(out: &mut String, v: f64) {
    let _ = write!(out, "{v:?}");
}

/// One trajectory row as CSV (without the newline).
pub fn format_row(out: &mut String, r: &Row<'_>) {
    let _ = write!(out, "{},{}", r.step, r.agent);
    for part in [r.x, r.y, r.u, r.x_hat, r.f_a, r.f_a_hat, r.f_s, r.f_s_hat] {
        for &v in part {
            out.push(',');
            push_f64(out, v);
        }
    }
    out.push(',');
    out.push(if r.triggered { '1' } else { '0' });
    out.push(',');
    push_f64(out, r.sigma);
    out.push(',');
    push_f64(out, r.err_norm);
}

/// Collects the CSV text of a run in memory.
pub struct CsvRecorder {
    pub trajectory: String,
    pub packets: String,
    pub stalls: Vec<(u64, usize, u64, f64)>,
    /// Divergence warnings and the end of a diverged run.
    pub divergence: Vec<crate::divergence::Event>,
}

impl CsvRecorder {
    pub fn new(d: &Dims) -> CsvRecorder {
        let mut trajectory = trajectory_header(d);
        trajectory.push('\n');
        CsvRecorder {
            trajectory,
            packets: "step,channel,from,to,delay,copy_delay\n".to_string(),
            stalls: Vec::new(),
            divergence: Vec::new(),
        }
    }

    /// Writes trajectory.csv, packets.csv and summary.json into `dir`.
    pub fn write(&self, dir: &Path, summary: &Summary) -> io::Result<()> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(dir.join("trajectory.csv"), &self.trajectory)?;
        std::fs::write(dir.join("packets.csv"), &self.packets)?;
        write_summary(dir, summary)
    }
}

/// Writes `summary.json` (pretty, with a final newline).
pub fn write_summary(dir: &Path, summary: &Summary) -> io::Result<()> {
    let mut f = io::BufWriter::new(std::fs::File::create(dir.join("summary.json"))?);
    serde_json::to_writer_pretty(&mut f, summary)?;
    f.write_all(b"\n")?;
    f.flush()
}

impl Recorder for CsvRecorder {
    fn row(&mut self, r: &Row<'_>) {
        format_row(&mut self.trajectory, r);
        self.trajectory.push('\n');
    }

    fn packet(&mut self, p: &PacketEvent) {
        let d = |x: Option<u32>| x.map_or(String::new(), |v| v.to_string());
        let _ = writeln!(
            self.packets,
            "{},{},{},{},{},{}",
            p.step,
            p.channel.name(),
            p.from,
            p.to,
            d(p.fate.first),
            d(p.fate.copy)
        );
    }

    fn stall(&mut self, step: u64, agent: usize, silent: u64, err: f64) {
        self.stalls.push((step, agent, silent, err));
    }

    fn divergence(&mut self, e: &crate::divergence::Event) {
        self.divergence.push(e.clone());
    }
}
