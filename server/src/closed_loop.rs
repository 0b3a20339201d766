//! A robot under the control loop: one control period, the way every user of the two drives
//! them (the server's session on either backend, the evaluation, the tests).
//!
//! The controllers tick at 50 Hz (a policy bundle at 100 or 200 Hz ticks two or four times a
//! period), the estimators sample at the sensor rate: the command of a tick goes to the motors,
//! the robot moves one control period on (in simulation [`crate::sim::DECIMATION`] physics
//! steps, on a real robot the state messages of 20 ms), or its share for a faster policy, and
//! every sensor sample on the way goes to the estimators, so the next tick uses an estimate as
//! fresh as the last sample.

use crate::control::{ControlLoop, Targets, TickReport};
use crate::robot::{Robot, RobotState};

/// One control period: the controller ticks on the sensors now, its command goes to the motors,
/// and the robot advances with the estimators sampling every sensor reading (a faster policy:
/// that, once per share of the period). Returns the state the controller last saw and its
/// report (with the first fallback of the period, if any).
///
/// One second of `com_balance` standing the simulated H12 at the nominal targets:
///
/// ```rust
/// use fame::control::{ControlLoop, Targets};
/// use fame::sim::{Physics, PhysicsEngine, SimConfig};
///
/// let mut sim = Physics::Rapier.open(SimConfig::default())?;
/// let mut control = ControlLoop::with_bundles(&[])?;
/// control.switch_to("com_balance")?;
/// let targets = Targets::nominal(fame::model::JointTables::h12());
/// for _ in 0..50 {
///     let (_state, report) = fame::closed_loop::control_period(sim.as_mut(), &mut control, &targets);
///     assert_eq!(report.controller, "com_balance");
/// }
/// assert!((sim.time_s() - 1.0).abs() < 1e-9);
/// assert!(!sim.fall_status().fallen);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn control_period(robot: &mut dyn Robot, control: &mut ControlLoop, targets: &Targets) -> (RobotState, TickReport) {
    control_period_observed(robot, control, targets, &mut |_| {})
}

/// [`control_period`], handing `observe` every sensor sample of the period (tests that follow an
/// estimate at the sensor rate).
pub fn control_period_observed(
    robot: &mut dyn Robot,
    control: &mut ControlLoop,
    targets: &Targets,
    observe: &mut dyn FnMut(&RobotState),
) -> (RobotState, TickReport) {
    // The server refuses a faster controller on a robot that cannot split its period (see
    // `Robot::splits_period`); should one get here, it ticks once a period rather than at a
    // rate the robot's samples do not follow.
    let parts = match control.ticks_per_period() {
        n if robot.splits_period(n) => n,
        _ => 1,
    };
    let mut fallback = None;
    let mut ticked = None;
    for part in 0..parts {
        // After a fallback to a 50 Hz controller, the rest of the period runs on its command.
        let tick_now = part == 0 || control.ticks_per_period() == parts;
        if tick_now {
            let state = robot.state();
            let truth = robot.simulated().map(|sim| sim.hand_forces());
            let report = control.tick_after(&state, truth, targets, crate::control::CONTROL_DT_S / parts as f64);
            robot.command(&report.command);
            fallback = fallback.or_else(|| report.fallback.clone());
            ticked = Some((state, report));
        }
        robot.advance_part(parts, &mut |sample, dt_s| {
            control.sense(sample, dt_s);
            observe(sample);
        });
    }
    let (state, mut report) = ticked.expect("one tick per period at least");
    report.fallback = fallback;
    (state, report)
}
