//! The training curve (`curve.png`), drawn from the metrics log.

use std::path::Path;

use super::metrics::{IterationMetrics, is_distillation};

/// Mean reward and episode length per iteration (and the curriculum and the distillation's
/// figures where the run has them), as a PNG.
pub fn plot_curve(metrics: &Path, png: &Path) -> Result<(), String> {
    use plotters::prelude::*;
    crate::plots::ensure_font()?;
    let text = std::fs::read_to_string(metrics).map_err(|e| e.to_string())?;
    let rows: Vec<IterationMetrics> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    if rows.is_empty() {
        return Err("no metrics yet".into());
    }
    let last = rows.last().map_or(1, |r| r.iteration) as f64;
    type Series = Box<dyn Fn(&IterationMetrics) -> f64>;
    let mut series: Vec<(&str, Series)> = vec![
        ("mean reward per step", Box::new(|r| r.mean_reward)),
        ("mean episode length (steps)", Box::new(|r| r.mean_episode_length.unwrap_or(f64::NAN))),
    ];
    // Runs with the pose curriculum also show its ratio.
    if rows.iter().any(|r| r.curriculum_ratio > 0.0) {
        series.push(("curriculum ratio", Box::new(|r| r.curriculum_ratio)));
    }
    // Distillation: the student's gap to the expert on its own states, and β.
    if is_distillation(&rows) {
        series.push((
            "student's gap to the expert (log10 MSE)",
            Box::new(|r| r.distill.as_ref().map_or(f64::NAN, |d| d.student_gap.max(1e-6).log10())),
        ));
        series.push(("β (expert's share)", Box::new(|r| r.distill.as_ref().map_or(f64::NAN, |d| d.beta))));
    }
    let root = BitMapBackend::new(png, (500 * series.len() as u32, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((1, series.len()));
    for (panel, (label, pick)) in panels.iter().zip(series) {
        let values: Vec<(f64, f64)> =
            rows.iter().map(|r| (r.iteration as f64, pick(r))).filter(|(_, v)| v.is_finite()).collect();
        let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, v)| (a.min(*v), b.max(*v)));
        let (lo, hi) = if lo.is_finite() && hi > lo { (lo, hi) } else { (0.0, 1.0) };
        let mut chart = ChartBuilder::on(panel)
            .caption(label, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..last.max(1.0), lo..hi + 1e-9)
            .map_err(|e| e.to_string())?;
        chart.configure_mesh().x_desc("iteration").label_style(("sans-serif", 13)).draw().map_err(|e| e.to_string())?;
        chart.draw_series(LineSeries::new(values, BLUE.stroke_width(2))).map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}
