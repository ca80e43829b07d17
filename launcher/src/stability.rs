//! `ftc stability`: the networked loop's certified radius (docs/model.md,
//! "Stability of the networked loop") against the coupling gain c and the
//! delay bound tau_bar, and what `coupling: auto` chooses for each tau_bar.

use std::process::ExitCode;

use clap::Args;
use ftc_params::netloop::{all_pairs, NetLoop, Predictor};

use crate::ScenarioArgs;

#[derive(Args)]
pub struct StabilityArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Values of c (comma-separated).
    #[arg(long, value_delimiter = ',', default_values_t = vec![0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0])]
    pub c: Vec<f64>,
    /// Values of tau_bar (comma-separated); each row takes every delay pair
    /// in 1..=tau_bar, the bound of Assumption 3.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 2, 3, 4, 5])]
    pub tau_bar: Vec<u32>,
    /// The predictor: `held` (a source's u held at its packet's value),
    /// `sequence` (packets carry the control sequence the sender holds and
    /// receivers predict with it: `control.packet_inputs: sequence`) or
    /// `known` (receivers know every neighbour's applied inputs up to
    /// k + tau_a - 1, the last one held after; an analysis only). Default:
    /// the scenario's `control.packet_inputs`.
    #[arg(long, value_parser = ["held", "known", "sequence"])]
    pub predictor: Option<String>,
    /// Markdown table.
    #[arg(long)]
    pub markdown: bool,
}

pub fn run(a: StabilityArgs) -> ExitCode {
    let sc = match a.scenario.load_unchecked() {
        Ok(s) => s,
        Err(e) => return crate::fail_input(e),
    };
    let mut nl = NetLoop::of(&sc);
    let predictor = a
        .predictor
        .clone()
        .unwrap_or_else(|| sc.control.packet_inputs.name().to_string());
    nl.predictor = match predictor.as_str() {
        "known" => Predictor::KnownInput,
        "sequence" => Predictor::SenderSequence,
        _ => Predictor::HeldInput,
    };
    let obs = sc.radii.observer;
    println!(
        "{}: networked-loop radius (worst over (tau_s, tau_a) in 1..=tau_bar, periodic transmission, observer {:.4} included), predictor {}",
        sc.name, obs, predictor
    );
    let sep = if a.markdown { " | " } else { "  " };
    let mut head = vec!["tau_bar".to_string()];
    head.extend(a.c.iter().map(|c| format!("c = {c}")));
    head.extend(["auto c".into(), "radius".into(), "largest stable c".into()]);
    let line = |cells: &[String]| {
        if a.markdown {
            format!("| {} |", cells.join(sep))
        } else {
            cells
                .iter()
                .map(|c| format!("{c:>9}"))
                .collect::<Vec<_>>()
                .join(sep)
        }
    };
    println!("{}", line(&head));
    if a.markdown {
        println!("|{}", "---|".repeat(head.len()));
    }
    for &tb in &a.tau_bar {
        nl.tau_bar = tb;
        let pairs = all_pairs(tb);
        let mut row = vec![tb.to_string()];
        for &c in &a.c {
            row.push(format!("{:.4}", nl.worst(c, &pairs).0.max(obs)));
        }
        let (c, r, _) = nl.best_coupling(&pairs);
        row.push(format!("{c}"));
        row.push(format!("{:.4}", r.max(obs)));
        row.push(
            nl.largest_stable_coupling(&pairs, 1.0)
                .map_or("none".into(), |c| format!("{c}")),
        );
        println!("{}", line(&row));
    }
    ExitCode::SUCCESS
}
