//! Fig. 12: the event triggers' firing instants.

use super::data::RunData;
use super::figure::{agent_color, fig_no, onset_series, x_span, Figure, Panel, Series, Style};

/// Fig. 12: the event-trigger firing instants, one raster row per agent.
pub fn fig12_triggers(run: &RunData) -> Figure {
    let file = "fig12_trigger_instants".to_string();
    let mut series = Vec::new();
    let mut names = Vec::new();
    for a in 0..run.agents {
        let fired = run.firings(a);
        let (tx, rate, stalls) = run
            .summary
            .per_agent
            .get(a)
            .map_or((fired.len() as u64, f64::NAN, 0), |p| {
                (p.transmissions, p.transmission_rate, p.stalls)
            });
        let stall = if stalls > 0 {
            format!(", {stalls} stall(s)")
        } else {
            String::new()
        };
        series.push(Series {
            label: Some(format!(
                "{}: {tx} firings, {:.1}% of steps{stall}",
                run.name(a),
                100.0 * rate
            )),
            color: agent_color(a),
            style: Style::Ticks { half: 0.38 },
            // The leader on the top row.
            points: fired
                .into_iter()
                .map(|k| (k, (run.agents - 1 - a) as f64))
                .collect(),
        });
        names.push(run.name(a));
    }
    names.reverse();
    series.extend(onset_series(run));
    let o = &run.summary.overall;
    Figure {
        title: format!("{}event-trigger firing instants per agent, {}", fig_no(&file), run.summary.scenario),
        subtitle: format!(
            "{}; followers transmit on {:.1}% of follower-steps ({} of {})",
            run.subtitle(),
            100.0 * o.transmission_rate,
            o.follower_transmissions,
            o.follower_steps
        ),
        caption: "Steps at which each agent's event trigger fired (one row per agent), with each agent's transmission rate.".into(),
        file,
        panels: vec![Panel {
            title: "a tick marks a step on which the agent transmitted".into(),
            x_label: "step k".into(),
            y_label: "agent".into(),
            series,
            x_range: Some(x_span(run)),
            y_range: Some((-0.6, run.agents as f64 - 0.4)),
            y_names: Some(names),
            integer_ticks: (true, false),
        }],
        grid: (1, 1),
        shared_legend: true,
    }
}
