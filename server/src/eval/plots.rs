//! Figures as PNG, drawn with plotters: the force envelopes (success / failure over the sampled
//! hand forces, as the paper's figure) and the directional probe's envelope. Text needs a font
//! ([`crate::plots::ensure_font`]); without one, figures are skipped with a clear error.

use std::path::Path;

use plotters::prelude::*;

use super::TrialResult;
use crate::plots::ensure_font;

fn error<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Success (green) and failure (red) over the sampled forces for one configuration and
/// controller: left hand F_x-F_z, right hand F_x-F_z, and F_y left against right.
pub fn force_envelope(path: &Path, results: &[&TrialResult], title: &str) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1500, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(error)?;
    let (header, body) = root.split_vertically(50);
    header.draw_text(title, &("sans-serif", 24).into_font().color(&BLACK), (20, 14)).map_err(error)?;
    let panels = body.split_evenly((1, 3));
    type Pick = Box<dyn Fn(&TrialResult) -> (f64, f64)>;
    let axes: [(&str, &str, Pick); 3] = [
        (
            "left hand F_x (N)",
            "left hand F_z (N)",
            Box::new(|r: &TrialResult| (r.spec.forces_n[0][0], r.spec.forces_n[0][2])),
        ),
        (
            "right hand F_x (N)",
            "right hand F_z (N)",
            Box::new(|r: &TrialResult| (r.spec.forces_n[1][0], r.spec.forces_n[1][2])),
        ),
        (
            "left hand F_y (N)",
            "right hand F_y (N)",
            Box::new(|r: &TrialResult| (r.spec.forces_n[0][1], r.spec.forces_n[1][1])),
        ),
    ];
    for (panel, (x_label, y_label, pick)) in panels.iter().zip(axes) {
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-32.0..32.0, -32.0..32.0)
            .map_err(error)?;
        chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 14)).draw().map_err(error)?;
        for (success, color) in [(true, RGBColor(30, 160, 60)), (false, RGBColor(210, 40, 40))] {
            chart
                .draw_series(
                    results.iter().filter(|r| r.success == success).map(|r| Circle::new(pick(r), 3, color.filled())),
                )
                .map_err(error)?;
        }
    }
    root.present().map_err(error)
}

/// The directional probe: for each direction the smallest force that topples the robot, drawn as
/// a point cloud around the hand (directions that held to the probe's maximum drawn hollow).
pub fn envelope_cloud(path: &Path, points: &[([f64; 3], f64, bool)], max_n: f64, title: &str) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (900, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(error)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(20)
        .build_cartesian_3d(-max_n..max_n, -max_n..max_n, -max_n..max_n)
        .map_err(error)?;
    chart.with_projection(|mut p| {
        p.pitch = 0.35;
        p.yaw = 0.7;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().label_style(("sans-serif", 13)).draw().map_err(error)?;
    for (direction, magnitude, toppled) in points {
        let [x, y, z] = direction.map(|d| d * magnitude);
        // Plotters' 3D axes: x, y up, z; put the world's z up.
        let colour = if *toppled { RGBColor(210, 40, 40).filled() } else { RGBColor(30, 160, 60).stroke_width(1) };
        chart.draw_series(std::iter::once(Circle::new((x, z, y), 4, colour))).map_err(error)?;
    }
    root.present().map_err(error)
}
