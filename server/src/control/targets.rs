//! The arms' targets on their way to the operator's: a preset is a step of up to 1.3 rad on
//! every arm joint, and as a step it shakes the robot (the arms' accelerations push the torso, and
//! an estimator whose joint model is off reads them as hand force). Each joint's target instead
//! follows a time-optimal profile with bounded speed and acceleration to the operator's value,
//! the same on every backend (it is part of the control loop); a target that stays put is
//! followed exactly, so a trial that starts at its pose sees no difference.

/// The arms' joint speed bound, rad/s: the C1 preset's 1.3 rad in about 1.1 s.
pub const TARGET_SPEED_RADPS: f64 = 1.5;
/// The arms' joint acceleration bound, rad/s^2 (full speed after 0.25 s).
pub const TARGET_ACCELERATION_RADPS2: f64 = 6.0;

/// Per joint: where the shaped target is and how fast it moves.
#[derive(Clone, Debug)]
pub struct TargetShaper {
    /// Joint speed bound of the shaped targets, rad/s.
    pub max_speed_radps: f64,
    /// Joint acceleration bound of the shaped targets, rad/s^2.
    pub max_acceleration_radps2: f64,
    position_rad: Option<Vec<f64>>,
    velocity_radps: Vec<f64>,
}

impl Default for TargetShaper {
    fn default() -> Self {
        TargetShaper {
            max_speed_radps: TARGET_SPEED_RADPS,
            max_acceleration_radps2: TARGET_ACCELERATION_RADPS2,
            position_rad: None,
            velocity_radps: Vec::new(),
        }
    }
}

impl TargetShaper {
    /// Start again at the next target (after a reset: the robot stands at its pose already).
    pub fn reset(&mut self) {
        self.position_rad = None;
        self.velocity_radps.clear();
    }

    /// The shaped targets `dt_s` after the last call, toward `target_rad`.
    pub fn follow(&mut self, target_rad: &[f64], dt_s: f64) -> Vec<f64> {
        let position = match &mut self.position_rad {
            Some(p) if p.len() == target_rad.len() => p,
            _ => {
                self.velocity_radps = vec![0.0; target_rad.len()];
                return self.position_rad.insert(target_rad.to_vec()).clone();
            }
        };
        let (v_max, a_max) = (self.max_speed_radps, self.max_acceleration_radps2);
        for ((x, v), &goal) in position.iter_mut().zip(&mut self.velocity_radps).zip(target_rad) {
            let error = goal - *x;
            if error == 0.0 && *v == 0.0 {
                continue;
            }
            // The speed that still stops at the goal with the acceleration bound, capped.
            let wanted = error.signum() * v_max.min((2.0 * a_max * error.abs()).sqrt());
            *v += (wanted - *v).clamp(-a_max * dt_s, a_max * dt_s);
            let step = *v * dt_s;
            // Arriving within this step: land on the goal and stop.
            if step.abs() >= error.abs() && step * error >= 0.0 {
                *x = goal;
                *v = 0.0;
            } else {
                *x += step;
            }
        }
        position.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The C1 step (1.3 rad) is covered within the bounds and lands exactly; a held target
    /// passes through untouched.
    #[test]
    fn a_step_becomes_a_bounded_move_and_a_held_target_is_exact() {
        let mut shaper = TargetShaper::default();
        assert_eq!(shaper.follow(&[0.3, -0.2], 0.02), vec![0.3, -0.2]);
        assert_eq!(shaper.follow(&[0.3, -0.2], 0.02), vec![0.3, -0.2]);
        let (mut t, mut previous, mut previous_speed) = (0.0, vec![0.3, -0.2], 0.0f64);
        let goal = [0.3 - 1.3, -0.2];
        loop {
            let x = shaper.follow(&goal, 0.02);
            t += 0.02;
            let speed = (x[0] - previous[0]).abs() / 0.02;
            assert!(speed <= TARGET_SPEED_RADPS + 1e-9, "{speed} rad/s");
            // (The landing step covers what is left, less than a step at the last speed.)
            if x[0] != goal[0] {
                assert!((speed - previous_speed).abs() / 0.02 <= TARGET_ACCELERATION_RADPS2 + 1e-6);
            }
            assert_eq!(x[1], -0.2);
            (previous, previous_speed) = (x.clone(), speed);
            if x[0] == goal[0] {
                break;
            }
            assert!(t < 2.0, "still moving after {t} s");
        }
        assert!((1.0..1.3).contains(&t), "the 1.3 rad move took {t} s");
        shaper.reset();
        assert_eq!(shaper.follow(&[1.0, 1.0], 0.02), vec![1.0, 1.0]);
    }
}
