//! The quantities of balance the UI draws in 3D: the centre of mass and its ground projection,
//! the support polygon of the feet in contact, the centre of pressure (from the simulator's
//! foot contacts) and the capture point (the COM's ground point plus its velocity over the
//! linear inverted pendulum's ω0 = √(g / z): where the robot would have to step to stop).

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use crate::model::{RobotModel, STANDARD_GRAVITY_MPS2};
use crate::robot::RobotView;

/// The balance quantities of one state frame, on the ground plane unless said otherwise (world
/// frame, m).
#[derive(Clone, Debug, Serialize)]
pub struct BalanceFrame {
    /// The whole-body centre of mass, world frame, m.
    pub com_m: [f32; 3],
    /// Where the robot would step to stop (needs a second frame for the COM's velocity).
    pub capture_point_m: Option<[f32; 2]>,
    /// The support polygon of the feet in contact (both on a real robot: it has no contact
    /// sensing), counter-clockwise, on the ground.
    pub support_polygon_m: Vec<[f32; 2]>,
    /// The centre of pressure of the ground reaction (simulation only).
    pub cop_m: Option<[f32; 2]>,
    /// The COM's ground point's distance inside the support polygon (negative: outside), m.
    pub com_margin_m: Option<f32>,
}

/// Balance from a view of the robot: `feet_down` says which feet touch (none known: both),
/// `com_before` the COM at an earlier time, for its velocity.
pub fn balance_of(
    model: &RobotModel,
    feet_bodies: [usize; 2],
    view: &RobotView,
    time_s: f64,
    com_before: Option<(f64, Vector3<f64>)>,
) -> (BalanceFrame, Vector3<f64>) {
    let com = center_of_mass(model, &view.bodies);
    let feet: [Isometry3<f64>; 2] = feet_bodies.map(|b| view.bodies[b]);
    let truth = view.truth.as_ref();
    let down = truth.map_or([true, true], |t| t.foot_forces_world_n.map(|f| f.z > 5.0));
    let polygon = crate::statics::support_polygon(&feet, down);
    let cop = truth.and_then(|t| {
        let (mut weighted, mut total) = (Vector3::zeros(), 0.0);
        for (cop, force) in t.foot_cops_world_m.iter().zip(&t.foot_forces_world_n) {
            if let Some(p) = cop {
                weighted += p * force.z.max(0.0);
                total += force.z.max(0.0);
            }
        }
        (total > 1.0).then(|| weighted / total)
    });
    let capture = com_before.and_then(|(t0, c0)| {
        let dt = time_s - t0;
        (dt > 1e-6 && dt < 0.5 && com.z > 0.05).then(|| {
            let velocity = (com - c0) / dt;
            let omega0 = (STANDARD_GRAVITY_MPS2 / com.z).sqrt();
            [(com.x + velocity.x / omega0) as f32, (com.y + velocity.y / omega0) as f32]
        })
    });
    let margin = (polygon.len() >= 3).then(|| crate::statics::support_margin_of(&polygon, &com.xy()) as f32);
    let frame = BalanceFrame {
        com_m: [com.x as f32, com.y as f32, com.z as f32],
        capture_point_m: capture,
        support_polygon_m: polygon.iter().map(|p| [p.x as f32, p.y as f32]).collect(),
        cop_m: cop.map(|c| [c.x as f32, c.y as f32]),
        com_margin_m: margin,
    };
    (frame, com)
}

/// The mass-weighted mean of the bodies' centres of mass at the given world poses.
pub fn center_of_mass(model: &RobotModel, bodies: &[Isometry3<f64>]) -> Vector3<f64> {
    let (mut weighted, mut mass) = (Vector3::zeros(), 0.0);
    for (body, pose) in model.bodies.iter().zip(bodies) {
        let m = body.inertia.mass_kg;
        weighted += (pose * nalgebra::Point3::from(body.inertia.com_m)).coords * m;
        mass += m;
    }
    weighted / mass.max(1e-9)
}
