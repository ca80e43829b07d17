//! Fig. 3: the network's delays and losses, per sending agent.

use std::collections::BTreeSet;

use ftc_sim::summary::LinkSummary;
use netsim_node::Channel;

use super::data::{Packet, RunData};
use super::figure::{agent_color, fig_no, x_span, Figure, Panel, Series, Style, ESTIMATE_RED};
use super::layout::grid_for;

/// Fig. 3: network delay of each sender's sensor packets over time (from
/// packets.csv), or their delay histograms (from summary.json).
pub fn fig03_delays(run: &RunData) -> Figure {
    let file = "fig03_delays".to_string();
    let tau = run.summary.tau_bar.max(1) as f64;
    let (panels, caption, subtitle): (Vec<Panel>, &str, String) = match &run.packets {
        Some(packets) => (
            (0..run.agents)
                .map(|s| packets_panel(run, packets, s, tau))
                .collect(),
            "Delay of every sensor-channel packet over time, one panel per sending agent, one colour per receiver (crosses at 0: lost).",
            format!(
                "{}; colour = receiver (a follower's own controller included), offset by up to 0.12 step vertically",
                run.subtitle()
            ),
        ),
        None => (
            (0..run.agents).map(|s| histogram_panel(run, s, tau)).collect(),
            "Histogram of sensor-channel delays per link, one panel per sending agent (no packets.csv in this run).",
            format!("{}; from summary.json delay histograms", run.subtitle()),
        ),
    };
    Figure {
        title: format!(
            "{}network delay per agent, {}",
            fig_no(&file),
            run.summary.scenario
        ),
        file,
        subtitle,
        caption: caption.to_string(),
        grid: grid_for(panels.len()),
        panels,
        shared_legend: true,
    }
}

/// The sensor packets sent by agent `s`: delay over time, one colour per
/// receiver (slightly offset vertically), the lost ones as crosses at 0.
fn packets_panel(run: &RunData, packets: &[Packet], s: usize, tau: f64) -> Panel {
    let mine: Vec<&Packet> = packets
        .iter()
        .filter(|p| p.channel == Channel::Sensor && p.from == s)
        .collect();
    let receivers: BTreeSet<usize> = mine.iter().map(|p| p.to).collect();
    let nr = receivers.len();
    let mut series = Vec::new();
    let mut lost = Vec::new();
    let (mut sum, mut cnt) = (0.0, 0usize);
    for (ri, &r) in receivers.iter().enumerate() {
        let off = if nr > 1 {
            (ri as f64 - (nr - 1) as f64 / 2.0) * (0.24 / (nr - 1) as f64)
        } else {
            0.0
        };
        let mut pts = Vec::new();
        for p in mine.iter().filter(|p| p.to == r) {
            match p.delay {
                Some(d) => {
                    pts.push((p.step as f64, d as f64 + off));
                    sum += d as f64;
                    cnt += 1;
                }
                None => lost.push((p.step as f64, 0.0)),
            }
        }
        series.push(Series {
            label: Some(format!("to {}", run.name(r))),
            color: agent_color(r),
            style: Style::Points {
                size: 2,
                cross: false,
            },
            points: pts,
        });
    }
    let nlost = lost.len();
    if nlost > 0 {
        series.push(Series {
            label: Some("lost (drawn at 0)".into()),
            color: ESTIMATE_RED,
            style: Style::Points {
                size: 3,
                cross: true,
            },
            points: lost,
        });
    }
    let mean = if cnt > 0 { sum / cnt as f64 } else { f64::NAN };
    let ymax = mine
        .iter()
        .filter_map(|p| p.delay)
        .max()
        .map_or(tau, |d| (d as f64).max(tau));
    Panel {
        title: format!(
            "packets sent by {}: {} packets, mean delay {mean:.2}, {nlost} lost",
            run.name(s),
            mine.len()
        ),
        x_label: "step k".into(),
        y_label: "delay (steps)".into(),
        series,
        x_range: Some(x_span(run)),
        y_range: Some((-0.4, ymax + 0.5)),
        integer_ticks: (false, true),
        y_names: Some(
            std::iter::once("lost".to_string())
                .chain((1..=ymax as u32).map(|d| d.to_string()))
                .collect(),
        ),
    }
}

/// The sensor links of agent `s`: delivered copies per delay, one bar
/// colour per receiver.
fn histogram_panel(run: &RunData, s: usize, tau: f64) -> Panel {
    let links: Vec<&LinkSummary> = run
        .summary
        .links
        .iter()
        .filter(|l| l.channel == Channel::Sensor.name() && l.from == s)
        .collect();
    let nl = links.len().max(1);
    let w = 0.8 / nl as f64;
    let series = links
        .iter()
        .enumerate()
        .map(|(li, l)| Series {
            label: Some(format!("to {}", run.name(l.to))),
            color: agent_color(l.to),
            style: Style::Bars { width: w },
            points: l
                .delay_histogram
                .iter()
                .enumerate()
                .map(|(t, &c)| (t as f64 - 0.4 + w * (li as f64 + 0.5), c as f64))
                .collect(),
        })
        .collect();
    let delivered: u64 = links.iter().flat_map(|l| &l.delay_histogram).sum();
    let lost: u64 = links.iter().map(|l| l.dropped).sum();
    Panel {
        title: format!(
            "packets sent by {}: {delivered} delivered, {lost} lost",
            run.name(s)
        ),
        x_label: "delay (steps)".into(),
        y_label: "packets delivered".into(),
        series,
        x_range: Some((-0.6, tau + 0.6)),
        y_range: None,
        y_names: None,
        integer_ticks: (true, true),
    }
}
