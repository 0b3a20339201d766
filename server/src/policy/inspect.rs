//! What `fame bundle check` shows a user before a bundle goes near a robot: the observation it
//! will build, entry by entry (the action it would command: `control::dry_run`).

use super::manifest::{HistoryOrder, HistoryStart, Manifest, Term};

/// One line per number of an observation step (o_t, then z_t where it rides in the step): its
/// index, the term, the entry and its factor; then how the steps are stacked.
pub fn observation_layout(m: &Manifest) -> Vec<String> {
    let joints: Vec<&str> = m.joints.iter().map(String::as_str).collect();
    let actions: Vec<&str> = m.action.joints.iter().map(String::as_str).collect();
    let mut lines = Vec::new();
    let mut index = 0;
    let imu = match m.observation.imu {
        super::manifest::ImuSource::Torso => "torso IMU",
        super::manifest::ImuSource::Pelvis => "pelvis (from the torso IMU)",
    };
    for t in &m.observation.terms {
        let entries: Vec<String> = match t.term {
            Term::Command => vec!["vx (m/s)".into(), "vy (m/s)".into(), "yaw rate (rad/s)".into()],
            Term::BaseHeightCommand => vec!["h_cmd (m)".into()],
            Term::AngularVelocity => ["x", "y", "z"].map(|a| format!("{imu} ω_{a} (rad/s)")).into(),
            Term::ProjectedGravity => ["x", "y", "z"].map(|a| format!("gravity in the {imu} frame, {a}")).into(),
            Term::JointPosition => joints.iter().map(|j| format!("{j} q − q0 (rad)")).collect(),
            Term::JointVelocity => joints.iter().map(|j| format!("{j} q̇ (rad/s)")).collect(),
            Term::LastAction => actions.iter().map(|j| format!("{j} last action")).collect(),
        };
        for (k, what) in entries.iter().enumerate() {
            lines.push(format!("  {index:4}  {:<20} {what:<44} x {}", t.term.label(), t.scale.at(k)));
            index += 1;
        }
    }
    if let (Some(e), true) = (&m.encoder, m.observation.latent_in_step) {
        for k in 0..e.latent_size {
            lines.push(format!("  {index:4}  {:<20} z_{k} (the encoder's latent)", "latent"));
            index += 1;
        }
    }
    let order = match m.observation.history_order {
        HistoryOrder::NewestFirst => "newest first",
        HistoryOrder::NewestLast => "newest last",
    };
    let start = match m.observation.history_start {
        HistoryStart::FirstStep => "the first step fills the history after a reset",
        HistoryStart::Zeros => "the history starts at zeros after a reset",
    };
    let clip = m.observation.clip.map_or("not clipped".to_string(), |c| format!("each entry clipped to ±{c}"));
    lines.push(format!(
        "  actor input {} = {} steps x {index} ({order}; {start}; {clip}){}",
        m.actor_input_size(),
        m.observation.history_length,
        match (&m.encoder, m.observation.latent_in_step) {
            (Some(e), false) => format!(" + {} latents x {}", e.latent_history, e.latent_size),
            _ => String::new(),
        }
    ));
    lines
}
