//! Figs. 5-10: the states and outputs of every agent, per run, and an
//! ablation's outputs beside the full scheme's.

use ftc_sim::summary::Options;

use super::data::RunData;
use super::figure::{agent_color, fig_no, line, onset_series, x_span, xy, Figure, Panel, Series};
use super::layout::{grid_for, panel_ranges};

/// One panel per component of `group` ("x" or "y"), every agent a line.
fn agent_panels(run: &RunData, group: &str, count: usize, what: &str, suffix: &str) -> Vec<Panel> {
    (0..count)
        .map(|j| {
            let mut series: Vec<Series> = (0..run.agents)
                .map(|a| {
                    line(
                        Some(run.name(a)),
                        agent_color(a),
                        if a == 0 { 3 } else { 2 },
                        false,
                        xy(&run.steps, run.series(a, group, j)),
                    )
                })
                .collect();
            // The leader on top.
            series.rotate_left(1);
            series.extend(onset_series(run));
            Panel {
                title: format!("{what} {group}_{j} of every agent{suffix}"),
                x_label: "step k".into(),
                y_label: format!("{group}_{j}"),
                series,
                x_range: Some(x_span(run)),
                ..Panel::default()
            }
        })
        .collect()
}

/// The states figure of one run: fig05 without prediction, fig06 with.
pub fn states_figure(run: &RunData) -> Figure {
    if run.summary.options.prediction {
        states_figure_named(run, "fig06_states_prediction", "states with prediction")
    } else {
        states_figure_named(
            run,
            "fig05_states_no_prediction",
            "states without prediction",
        )
    }
}

/// The states of every agent, one panel per state component.
pub fn states_figure_named(run: &RunData, file: &str, what: &str) -> Figure {
    let panels = agent_panels(run, "x", run.dims.n, "state", "");
    Figure {
        title: format!("{}{what}, {}", fig_no(file), run.summary.scenario),
        file: file.into(),
        subtitle: run.subtitle(),
        caption: format!(
            "States x of the leader (black) and every follower, {what}; {}.",
            run.options_text()
        ),
        grid: grid_for(panels.len()),
        panels,
        shared_legend: true,
    }
}

/// The file name and words of an outputs figure for a run's options.
pub fn outputs_name(o: &Options) -> (String, String) {
    match (o.prediction, o.delay_compensation, o.ftc) {
        (true, true, true) => (
            "fig10_outputs_compensated".into(),
            "compensated outputs (the full scheme)".into(),
        ),
        (false, true, false) => (
            "fig07_outputs_no_prediction_no_ftc".into(),
            "outputs without prediction and without FTC".into(),
        ),
        (true, false, true) => (
            "fig08_outputs_no_delay_comp".into(),
            "outputs without delay compensation".into(),
        ),
        (true, true, false) => (
            "fig09_outputs_no_ftc".into(),
            "outputs without fault tolerance".into(),
        ),
        _ => {
            let mut off = Vec::new();
            if !o.prediction {
                off.push("prediction");
            }
            if !o.delay_compensation {
                off.push("delay_comp");
            }
            if !o.ftc {
                off.push("ftc");
            }
            (
                format!("outputs_no_{}", off.join("_no_")),
                format!(
                    "outputs without {}",
                    off.join(", without ").replace('_', " ")
                ),
            )
        }
    }
}

/// The outputs figure of one run, named by its options (fig07..fig10).
pub fn outputs_figure(run: &RunData) -> Figure {
    let (file, what) = outputs_name(&run.summary.options);
    outputs_figure_named(run, &file, &what)
}

/// The outputs of every agent, one panel per output component.
pub fn outputs_figure_named(run: &RunData, file: &str, what: &str) -> Figure {
    let panels = agent_panels(run, "y", run.dims.p, "output", "");
    Figure {
        title: format!("{}{what}, {}", fig_no(file), run.summary.scenario),
        subtitle: run.subtitle(),
        caption: format!(
            "Outputs y = C x + F f_s of the leader (black) and every follower, {what}; {}.",
            run.options_text()
        ),
        file: file.into(),
        grid: grid_for(panels.len()),
        panels,
        shared_legend: true,
    }
}

/// An ablation's outputs (left) beside the full scheme's (right), one row
/// per output component (`ftc report`'s fig07..fig09). `tag` names the
/// ablation in the panel titles. A row shares its y scale unless one run's
/// range is more than 4 times the other's (a diverging ablation).
pub fn outputs_comparison(
    ablation: &RunData,
    full: &RunData,
    file: &str,
    what: &str,
    tag: &str,
) -> Figure {
    let left = agent_panels(ablation, "y", ablation.dims.p, "output", "");
    let right = agent_panels(full, "y", full.dims.p, "output", "");
    let mut panels = Vec::new();
    let mut shared_all = true;
    for (j, (mut l, mut r)) in left.into_iter().zip(right).enumerate() {
        l.title = format!("y_{j}, {tag}");
        r.title = format!("y_{j}, full scheme");
        let (_, a) = panel_ranges(&l);
        let (_, b) = panel_ranges(&r);
        let (sa, sb) = (a.1 - a.0, b.1 - b.0);
        if sa.max(sb) <= 4.0 * sa.min(sb) {
            let u = (a.0.min(b.0), a.1.max(b.1));
            l.y_range = Some(u);
            r.y_range = Some(u);
        } else {
            shared_all = false;
        }
        panels.push(l);
        panels.push(r);
    }
    let scales = if shared_all {
        "both columns on the same y scale"
    } else {
        "the columns differ too much for one y scale: each panel has its own"
    };
    let own = if shared_all {
        ""
    } else {
        "; each panel has its own y scale"
    };
    Figure {
        title: format!(
            "{}{what} (left) vs the full scheme (right), {}",
            fig_no(file),
            ablation.summary.scenario
        ),
        file: file.into(),
        subtitle: format!(
            "left: {}: {}; right: {}: {}{own}",
            ablation.label(),
            ablation.options_text(),
            full.label(),
            full.options_text()
        ),
        caption: format!(
            "Outputs y of every agent, {what} (left column) beside the full scheme (right column); {scales}."
        ),
        grid: (ablation.dims.p.min(full.dims.p).max(1), 2),
        panels,
        shared_legend: true,
    }
}
