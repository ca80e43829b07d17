//! Fig. 4: the injected faults and the observers' estimates of them.

use ftc_params::FaultKind;
use plotters::style::BLACK;

use super::data::RunData;
use super::figure::{agent_color, fig_no, line, x_span, xy, Figure, Panel, ESTIMATE_RED};
use super::layout::grid_for;

/// Fig. 4: each injected fault component and its estimate.
pub fn fig04_faults(run: &RunData) -> Figure {
    let file = "fig04_faults".to_string();
    let mut panels = Vec::new();
    for a in 0..run.agents {
        for (kind, truth, est, q, sym) in [
            (FaultKind::Actuator, "f_a", "f_a_hat", run.dims.qa, "f_a"),
            (FaultKind::Sensor, "f_s", "f_s_hat", run.dims.qs, "f_s"),
        ] {
            let kind = kind.name();
            for j in 0..q {
                let t = run.series(a, truth, j);
                if !t.iter().any(|v| *v != 0.0) {
                    continue;
                }
                let e = run.series(a, est, j);
                let faults: Vec<String> = run
                    .summary
                    .faults
                    .iter()
                    .filter(|f| f.agent == a && f.kind == kind && f.component == j)
                    .map(|f| match f.end {
                        Some(end) => format!("{} from k = {} to {end}", f.shape, f.onset),
                        None => format!("{} from k = {}", f.shape, f.onset),
                    })
                    .collect();
                let what = if faults.is_empty() {
                    String::new()
                } else {
                    format!(": {}", faults.join(", "))
                };
                panels.push(Panel {
                    title: format!("{}, {kind} fault {sym},{j}{what}", run.name(a)),
                    x_label: "step k".into(),
                    y_label: format!("{sym},{j}"),
                    series: vec![
                        line(
                            Some(format!("true {sym},{j}")),
                            BLACK,
                            2,
                            false,
                            xy(&run.steps, t),
                        ),
                        line(
                            Some(format!("estimate of {sym},{j}")),
                            ESTIMATE_RED,
                            2,
                            true,
                            xy(&run.steps, e),
                        ),
                    ],
                    x_range: Some(x_span(run)),
                    ..Panel::default()
                });
            }
        }
    }
    if panels.is_empty() {
        let mut series = Vec::new();
        for a in 0..run.agents {
            for j in 0..run.dims.qa {
                series.push(line(
                    Some(format!("{} f_a,{j} hat", run.name(a))),
                    agent_color(a),
                    1,
                    true,
                    xy(&run.steps, run.series(a, "f_a_hat", j)),
                ));
            }
        }
        panels.push(Panel {
            title: "no fault injected in this run: the actuator-fault estimates".into(),
            x_label: "step k".into(),
            y_label: "f_a hat".into(),
            series,
            x_range: Some(x_span(run)),
            ..Panel::default()
        });
    }
    let n = panels.len();
    Figure {
        title: format!("{}injected faults (solid) and their estimates (dashed), {}", fig_no(&file), run.summary.scenario),
        file,
        subtitle: run.subtitle(),
        caption: "Every injected fault component (solid) and the observer's estimate of it (dashed), per agent.".into(),
        panels,
        grid: grid_for(n),
        shared_legend: false,
    }
}
