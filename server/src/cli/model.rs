//! `fame model`: a summary of the robot model (the project's, or a URDF of the robot).

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};

use fame::model::{Geometry, JointTables, urdf};

use super::print_report;

pub fn run(path: Option<PathBuf>, meshes: Option<PathBuf>, json: bool) -> Result<()> {
    let options = urdf::LoadOptions { mesh_dir: meshes, ..Default::default() };
    let model = match &path {
        Some(p) => urdf::from_urdf_file(p, &options).with_context(|| format!("loading {}", p.display()))?,
        None => urdf::h12_with(&options)?,
    };
    let tables = JointTables::h12();
    let tables_ok = tables.check_against(&model);
    let mesh_visuals =
        model.bodies.iter().flat_map(|b| &b.visuals).filter(|v| matches!(v.geometry, Geometry::Mesh { .. })).count();
    let hands: Vec<_> = ["left_hand_point", "right_hand_point"]
        .iter()
        .filter_map(|h| {
            model
                .frame(h)
                .ok()
                .map(|f| (h.to_string(), model.bodies[f.body].name.clone(), f.placement.translation.vector))
        })
        .collect();
    let value = serde_json::json!({
        "name": model.name,
        "bodies": model.bodies.len(),
        "joints": model.joints.iter().map(|j| serde_json::json!({
            "name": j.name, "lower_rad": j.limits.lower_rad, "upper_rad": j.limits.upper_rad,
            "effort_nm": j.limits.effort_nm, "velocity_radps": j.limits.velocity_radps,
        })).collect::<Vec<_>>(),
        "frames": model.frames.iter().map(|f| &f.name).collect::<Vec<_>>(),
        "total_mass_kg": model.total_mass_kg(),
        "mesh_visuals": mesh_visuals,
        "hand_points": hands.iter().map(|(h, b, p)| serde_json::json!({"frame": h, "body": b, "offset_m": [p.x, p.y, p.z]})).collect::<Vec<_>>(),
        "matches_h12_tables": tables_ok.is_ok(),
    });
    print_report(json, &value, |out| {
        writeln!(
            out,
            "model `{}`: {} bodies, {} joints, {} frames, {:.3} kg",
            model.name,
            model.bodies.len(),
            model.nq(),
            model.frames.len(),
            model.total_mass_kg()
        )?;
        writeln!(out, "{:>3}  {:28} {:>8} {:>8} {:>8} {:>8}", "#", "joint", "lower", "upper", "effort", "vel")?;
        for (i, j) in model.joints.iter().enumerate() {
            let l = &j.limits;
            writeln!(
                out,
                "{i:>3}  {:28} {:>8.3} {:>8.3} {:>8.1} {:>8.1}",
                j.name, l.lower_rad, l.upper_rad, l.effort_nm, l.velocity_radps
            )?;
        }
        for (h, b, p) in &hands {
            writeln!(out, "{h}: on {b} at ({:.6}, {:.6}, {:.6}) m", p.x, p.y, p.z)?;
        }
        writeln!(out, "visuals from meshes: {mesh_visuals}")?;
        match tables_ok {
            Ok(()) => writeln!(out, "joint order and presets agree with the H12 tables")?,
            Err(e) => writeln!(out, "does not match the H12 tables: {e}")?,
        }
        Ok(())
    })
}
