//! The excitation `fame identify` moves the arms through: on every arm joint at once, a sum of
//! three sines about a centre pose, faded in and out, within a bounded joint speed and
//! acceleration and a margin from the joint limits.
//!
//! Three sines per joint, one in each of the bands 0.2-0.8, 0.9-1.5 and 1.6-2.2 Hz (each a
//! multiple of 0.1 Hz, so the whole motion repeats every 10 s), give each joint rates that are
//! sometimes slow and sometimes fast: what tells friction (the same torque at any speed) from
//! damping (torque in proportion to speed), and accelerations large enough for the rotor inertia
//! to show. Each joint of an arm has its own frequencies (the other arm's mirror joint the same
//! ones at other phases), so no two joints of an arm move in step.

use crate::model::{JointTables, RobotModel};

/// How hard the excitation drives the arms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExcitationConfig {
    /// The multi-sine's length, fades included, s.
    pub duration_s: f64,
    /// The amplitude's fade in at the start and out at the end, s.
    pub fade_s: f64,
    /// Peak joint speed, rad/s (the operator's target shaper allows 1.5).
    pub max_speed_radps: f64,
    /// Peak joint acceleration, rad/s^2.
    pub max_acceleration_radps2: f64,
    /// Largest excursion from the centre pose, rad.
    pub max_amplitude_rad: f64,
    /// Distance kept from each joint limit, rad.
    pub limit_margin_rad: f64,
    /// The sines' phases are drawn from this seed.
    pub seed: u64,
}

impl Default for ExcitationConfig {
    fn default() -> Self {
        ExcitationConfig {
            duration_s: 40.0,
            fade_s: 2.0,
            max_speed_radps: 1.5,
            max_acceleration_radps2: 15.0,
            max_amplitude_rad: 0.45,
            limit_margin_rad: 0.15,
            seed: 1,
        }
    }
}

/// One sine of a joint's excitation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sine {
    /// Amplitude, rad.
    pub amplitude_rad: f64,
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// Phase at the start, rad.
    pub phase_rad: f64,
}

/// A multi-sine trajectory of the arm joints about a centre pose (motor order, every joint).
#[derive(Clone, Debug, PartialEq)]
pub struct Excitation {
    /// The joints that move (motor indices).
    pub joints: Vec<usize>,
    /// The pose the excitation swings about, every motor.
    pub center_rad: Vec<f64>,
    /// Each moving joint's sines.
    pub sines: Vec<Vec<Sine>>,
    /// Length of the trajectory, fades included, s.
    pub duration_s: f64,
    /// Length of the amplitude's fade in at the start and out at the end, s.
    pub fade_s: f64,
}

impl Excitation {
    /// Both arms' joints about the default pose (moved inside the limits where the amplitude
    /// needs room), the sines scaled to the speed, acceleration and amplitude bounds.
    pub fn arms(model: &RobotModel, tables: &JointTables, config: &ExcitationConfig) -> Excitation {
        let mut rng = <rand::rngs::SmallRng as rand::SeedableRng>::seed_from_u64(config.seed);
        let joints: Vec<usize> = tables.groups.left_arm.iter().chain(&tables.groups.right_arm).copied().collect();
        let mut center_rad = tables.default_pose();
        let arm_length = tables.groups.left_arm.len().max(1);
        let sines = joints
            .iter()
            .enumerate()
            .map(|(i, &motor)| {
                let rung = (i % arm_length) as f64;
                let frequencies = [0.2 + 0.1 * rung, 0.9 + 0.1 * rung, 1.6 + 0.1 * rung];
                // Equal shares of the peak speed, then one scale for every bound.
                let speed_share = config.max_speed_radps / frequencies.len() as f64;
                let tau = std::f64::consts::TAU;
                let amplitude_sum: f64 = frequencies.iter().map(|f| speed_share / (tau * f)).sum();
                let acceleration_sum: f64 = frequencies.iter().map(|f| speed_share * tau * f).sum();
                let limits = &model.joints[motor].limits;
                let room = ((limits.upper_rad - limits.lower_rad) / 2.0 - config.limit_margin_rad).max(0.0);
                let allowed = config.max_amplitude_rad.min(room);
                let scale = (allowed / amplitude_sum).min(config.max_acceleration_radps2 / acceleration_sum).min(1.0);
                let reach = amplitude_sum * scale;
                let (low, high) = (
                    limits.lower_rad + config.limit_margin_rad + reach,
                    limits.upper_rad - config.limit_margin_rad - reach,
                );
                center_rad[motor] =
                    if low <= high { center_rad[motor].clamp(low, high) } else { limits.clamp(center_rad[motor]) };
                frequencies
                    .iter()
                    .map(|&frequency_hz| Sine {
                        amplitude_rad: scale * speed_share / (tau * frequency_hz),
                        frequency_hz,
                        phase_rad: rand::Rng::random_range(&mut rng, 0.0..tau),
                    })
                    .collect()
            })
            .collect();
        Excitation { joints, center_rad, sines, duration_s: config.duration_s, fade_s: config.fade_s }
    }

    /// The fade's weight and its rate at `t_s`: a smooth step (zero slope at both ends) up over
    /// the first `fade_s` and down over the last.
    fn window(&self, t_s: f64) -> (f64, f64) {
        let fade = self.fade_s.max(1e-9);
        let smooth = |x: f64| {
            let x = x.clamp(0.0, 1.0);
            (x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) / fade)
        };
        if t_s <= 0.0 || t_s >= self.duration_s {
            (0.0, 0.0)
        } else if t_s < fade {
            smooth(t_s / fade)
        } else if t_s > self.duration_s - fade {
            let (w, dw) = smooth((self.duration_s - t_s) / fade);
            (w, -dw)
        } else {
            (1.0, 0.0)
        }
    }

    /// Joint targets and rates at `t_s` from the start (every motor: the rest hold the centre).
    pub fn at(&self, t_s: f64) -> (Vec<f64>, Vec<f64>) {
        let mut q = self.center_rad.clone();
        let mut dq = vec![0.0; q.len()];
        let (w, dw) = self.window(t_s);
        for (&motor, sines) in self.joints.iter().zip(&self.sines) {
            let (mut s, mut ds) = (0.0, 0.0);
            for sine in sines {
                let omega = std::f64::consts::TAU * sine.frequency_hz;
                let angle = omega * t_s + sine.phase_rad;
                s += sine.amplitude_rad * angle.sin();
                ds += sine.amplitude_rad * omega * angle.cos();
            }
            q[motor] += w * s;
            dq[motor] = w * ds + dw * s;
        }
        (q, dq)
    }

    /// The largest joint speed and acceleration of the trajectory, sampled every millisecond.
    pub fn peaks(&self) -> (f64, f64) {
        let dt = 1e-3;
        let (mut speed, mut acceleration) = (0.0f64, 0.0f64);
        let mut previous = self.at(0.0).1;
        let mut t = dt;
        while t <= self.duration_s {
            let dq = self.at(t).1;
            for (&motor, _) in self.joints.iter().zip(&self.sines) {
                speed = speed.max(dq[motor].abs());
                acceleration = acceleration.max(((dq[motor] - previous[motor]) / dt).abs());
            }
            previous = dq;
            t += dt;
        }
        (speed, acceleration)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bounded speed and acceleration, inside the limits, still at both ends.
    #[test]
    fn the_excitation_stays_within_its_bounds() {
        let model = crate::model::urdf::h12();
        let tables = JointTables::h12();
        let config = ExcitationConfig::default();
        let excitation = Excitation::arms(model, tables, &config);
        assert_eq!(excitation.joints.len(), 14);
        let (speed, acceleration) = excitation.peaks();
        assert!(speed <= config.max_speed_radps * 1.05 && speed > 0.5 * config.max_speed_radps, "peak speed {speed}");
        assert!(acceleration <= config.max_acceleration_radps2 * 1.15, "peak acceleration {acceleration}");
        let mut t = 0.0;
        while t <= excitation.duration_s {
            let q = excitation.at(t).0;
            for &motor in &excitation.joints {
                let limits = &model.joints[motor].limits;
                assert!(
                    q[motor] >= limits.lower_rad + 0.1 && q[motor] <= limits.upper_rad - 0.1,
                    "joint {motor} at {t} s"
                );
            }
            t += 0.01;
        }
        let (start, end) = (excitation.at(0.0), excitation.at(excitation.duration_s));
        assert_eq!(start.0, excitation.center_rad);
        assert_eq!(end.0, excitation.center_rad);
        assert!(start.1.iter().chain(&end.1).all(|v| *v == 0.0));
    }
}
