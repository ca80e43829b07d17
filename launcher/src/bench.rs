//! `ftc bench`: agent-steps per second of the reference simulation on a
//! ring of N followers (see `ftc_sim::ring`), one core, no recording.

use std::process::ExitCode;
use std::time::Instant;

use clap::Args;

#[derive(Args)]
pub struct BenchArgs {
    /// Number of followers on the ring.
    #[arg(long, default_value_t = 1000)]
    followers: usize,
    /// Steps per run.
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    /// Runs; the median is reported.
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// Write the ring scenario, validated, as JSON to this file (for the
    /// numpy baseline) and exit.
    #[arg(long)]
    write_scenario: Option<std::path::PathBuf>,
}

pub fn run(a: BenchArgs) -> ExitCode {
    if a.followers < 2 {
        eprintln!("error: --followers must be >= 2");
        return ExitCode::from(2);
    }
    let t0 = Instant::now();
    let sc = match ftc_sim::ring::ring_scenario(a.followers, a.steps) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(path) = &a.write_scenario {
        let text =
            serde_json::to_string_pretty(&ftc_sim::export::scenario_json(&sc)).expect("json");
        if let Err(e) = std::fs::write(path, text) {
            eprintln!("error: cannot write {}: {e}", path.display());
            return ExitCode::from(1);
        }
        return ExitCode::SUCCESS;
    }
    eprintln!(
        "ring of {} followers, {} steps, set-up (validation) {:.2} s; {}",
        a.followers,
        a.steps,
        t0.elapsed().as_secs_f64(),
        sc.coupling_note()
    );
    let agent_steps = (sc.dims.agents() as u64 * a.steps) as f64;
    let mut rates = Vec::new();
    let mut rate_tx = 0.0;
    for _ in 0..a.repeat.max(1) {
        let mut sim = ftc_sim::build(&sc, ftc_sim::NoRecorder);
        // Only the step loop is timed; building the agents is set-up.
        let t = Instant::now();
        sim.run_steps(a.steps);
        let dt = t.elapsed().as_secs_f64();
        let summary = sim.summary();
        rates.push(agent_steps / dt);
        rate_tx = summary.overall.transmission_rate;
    }
    rates.sort_by(|a, b| a.total_cmp(b));
    let median = rates[rates.len() / 2];
    println!(
        "runs: {}, agent-steps per run: {}, follower transmission rate: {:.1}%, best: {:.3e}",
        rates.len(),
        agent_steps,
        100.0 * rate_tx,
        rates[rates.len() - 1]
    );
    println!("agent-steps/s: {median:.0}");
    ExitCode::SUCCESS
}
