//! The simulated robot under the control loop: one control period, the way every user of the
//! two drives them (the server's session, the evaluation, the tests).
//!
//! The controllers tick at 50 Hz, the estimators sample at the physics rate: the command of a
//! tick drives [`DECIMATION`] physics steps, and the sensors after each step go to the
//! estimators, so the next tick uses an estimate as fresh as the last physics step.

use crate::control::{ControlLoop, Sensors, Targets, TickReport};
use crate::sim::{DECIMATION, SimState, Simulator};

/// One control period: the controller ticks on the sensors now, its command goes to the motors,
/// and the physics runs [`DECIMATION`] steps with the estimators sampling after each. Returns
/// the sensors the controller saw and its report.
pub fn control_period(sim: &mut Simulator, control: &mut ControlLoop, targets: &Targets) -> (SimState, TickReport) {
    control_period_observed(sim, control, targets, &mut |_| {})
}

/// [`control_period`], handing `observe` the state after every physics step (tests that follow
/// an estimate at the sensor rate).
pub fn control_period_observed(
    sim: &mut Simulator,
    control: &mut ControlLoop,
    targets: &Targets,
    observe: &mut dyn FnMut(&SimState),
) -> (SimState, TickReport) {
    let state = sim.state();
    let report = control.tick(&Sensors::from_sim(&state), targets);
    sim.set_command(report.command.clone());
    let dt_s = sim.config().physics_dt_s;
    for _ in 0..DECIMATION {
        sim.step();
        let after = sim.state();
        control.sense(&Sensors::from_sim(&after), dt_s);
        observe(&after);
    }
    (state, report)
}
