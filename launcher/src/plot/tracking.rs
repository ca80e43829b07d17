//! Fig. 11: the followers' tracking errors.

use plotters::style::RGBColor;

use super::data::RunData;
use super::figure::{
    agent_color, fig_no, line, onset_series, x_span, xy, Figure, Panel, Series, Style,
};

/// Fig. 11: ||x_i - x_0|| per follower, linear and log10.
pub fn fig11_tracking(run: &RunData) -> Figure {
    let file = "fig11_tracking_errors".to_string();
    let mut lin = Vec::new();
    let mut log = Vec::new();
    for a in 1..run.agents {
        let e = run.tracking_error(a);
        lin.push(line(
            Some(run.name(a)),
            agent_color(a),
            2,
            false,
            xy(&run.steps, &e),
        ));
        let l: Vec<f64> = e.iter().map(|v| v.max(1e-12).log10()).collect();
        log.push(line(
            Some(run.name(a)),
            agent_color(a),
            2,
            false,
            xy(&run.steps, &l),
        ));
    }
    let settle = Series {
        label: Some(format!("settled from k = {}", run.summary.settle_step)),
        color: RGBColor(60, 60, 200),
        style: Style::VLine,
        points: vec![(run.summary.settle_step as f64, 0.0)],
    };
    for s in [&mut lin, &mut log] {
        s.extend(onset_series(run));
        s.push(settle.clone());
    }
    let f = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.4}"));
    let o = &run.summary.overall;
    Figure {
        title: format!(
            "{}tracking errors ||x_i - x_0|| per follower, {}",
            fig_no(&file),
            run.summary.scenario
        ),
        subtitle: format!(
            "{}; rms {}, max {}, max after settling {}",
            run.subtitle(),
            f(o.rms_tracking_error),
            f(o.max_tracking_error),
            f(o.max_tracking_error_settled)
        ),
        caption: "Tracking error ||x_i - x_0|| of every follower, linear (top) and log10 (bottom)."
            .into(),
        file,
        panels: [("", lin), ("log10 ", log)]
            .into_iter()
            .map(|(scale, series)| Panel {
                title: format!("{scale}||x_i(k) - x_0(k)||"),
                x_label: "step k".into(),
                y_label: format!("{scale}||x_i - x_0||"),
                series,
                x_range: Some(x_span(run)),
                ..Panel::default()
            })
            .collect(),
        grid: (2, 1),
        shared_legend: true,
    }
}
