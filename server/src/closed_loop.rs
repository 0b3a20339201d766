//! A robot under the control loop: one control period, the way every user of the two drives
//! them (the server's session on either backend, the evaluation, the tests).
//!
//! The controllers tick at 50 Hz, the estimators sample at the sensor rate: the command of a
//! tick goes to the motors, the robot moves one control period on (in simulation
//! [`crate::sim::DECIMATION`] physics steps, on a real robot the state messages of 20 ms), and
//! every sensor sample on the way goes to the estimators, so the next tick uses an estimate as
//! fresh as the last sample.

use crate::control::{ControlLoop, Sensors, Targets, TickReport};
use crate::robot::{Robot, RobotState};

/// One control period: the controller ticks on the sensors now, its command goes to the motors,
/// and the robot advances with the estimators sampling every sensor reading. Returns the state
/// the controller saw and its report.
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
    let state = robot.state();
    let report = control.tick(&Sensors::from_state(&state), targets);
    robot.command(&report.command);
    robot.advance(&mut |sample, dt_s| {
        control.sense(&Sensors::from_state(sample), dt_s);
        observe(sample);
    });
    (state, report)
}
