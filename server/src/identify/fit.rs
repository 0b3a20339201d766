//! The least-squares fit of each arm joint's armature, damping and friction from a recorded
//! excitation, with the links' inertias known (the robot model).
//!
//! Per joint, the motor's measured torque is what the links need plus what the joint loses:
//!
//! `tau = ID(q, dq, ddq, torso) + armature ddq + damping dq + friction tanh(dq / v_s)`,
//!
//! where `ID` is the arm chain's Newton-Euler inverse dynamics on the moving torso (the
//! estimator's own, the torso's motion from the IMU on it) without any rotor inertia. Given the
//! recording, `tau - ID` is linear in the three unknowns, one small least-squares problem per
//! joint.
//!
//! The signals are first low-passed with a zero-phase filter (a second-order Butterworth run
//! forward and back: no delay between any two of them), the accelerations are the filtered
//! rates' differences, and the friction column is the smooth sign of the filtered rate filtered
//! once more, as the torque it is matched against was. Which sample's torque goes with which
//! motion is found too (the simulator reports the torque that moved the robot into the sample,
//! a real motor driver its latest reading): the fit is made with the torque 0 to `max_lag`
//! samples later than the motion, and the lag with the smallest residual wins.

use nalgebra::{Matrix3, Vector3};

use crate::dynamics::{KinematicChain, RootMotion};
use crate::estimator::dynamic::torso_motion_from_imu;
use crate::model::joint_model::FRICTION_SMOOTHING_RADPS;
use crate::model::{JointDynamics, JointModel, JointTables, RobotModel};
use crate::robot::RobotState;

/// Tuning of the fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitConfig {
    /// Cut-off of the zero-phase low-pass, Hz: well above the excitation (2.2 Hz), as the
    /// friction's turn at every reversal and the inverse dynamics' nonlinearity have content above
    /// it (measured on the simulated robot with a real H1_2's noise: the worst friction error is 5.4 %
    /// at 6 Hz, 4.9 % at 10 Hz, 9.9 % at 4 Hz).
    pub cutoff_hz: f64,
    /// Samples left out at each end (the filter's start-up), s.
    pub trim_s: f64,
    /// Largest lag of the torque behind the motion tried, samples.
    pub max_lag_samples: usize,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig { cutoff_hz: 10.0, trim_s: 1.0, max_lag_samples: 3 }
    }
}

/// One joint's identified figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct JointFit {
    /// Motor index of the joint.
    pub motor: usize,
    /// The joint's name.
    pub name: String,
    /// The rotor's reflected inertia, kg m^2.
    pub armature_kgm2: f64,
    /// Viscous damping, N m s/rad.
    pub damping_nms: f64,
    /// Coulomb friction, N m.
    pub friction_nm: f64,
    /// Standard errors of the three (samples taken as independent, so a lower bound), same units.
    pub standard_error: [f64; 3],
    /// RMS of `tau - ID` before the fit (what a lossless, rotorless model leaves) and of what the
    /// fitted losses leave, N m.
    pub rms_before_nm: f64,
    /// RMS of what the fitted losses leave of `tau - ID`, N m.
    pub rms_after_nm: f64,
    /// Parameters the fit would have made negative, held at zero (named).
    pub held_at_zero: Vec<&'static str>,
}

impl JointFit {
    /// The fit as a joint model entry (armature at least 1e-4 kg m^2, which the simulator's
    /// explicit PD needs).
    pub fn dynamics(&self) -> JointDynamics {
        JointDynamics {
            // The simulator's explicit PD needs some rotor inertia.
            armature_kgm2: self.armature_kgm2.max(1e-4),
            damping_nms: self.damping_nms,
            friction_nm: self.friction_nm,
        }
    }
}

/// The fit of every arm joint.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Identification {
    /// Samples the torque lags the motion by.
    pub lag_samples: usize,
    /// The recording's sample interval (the median), s.
    pub sample_interval_s: f64,
    /// Samples that entered each joint's fit.
    pub samples: usize,
    /// Each arm joint's fit: the left arm, then the right, each from the shoulder out.
    pub joints: Vec<JointFit>,
}

impl Identification {
    /// `prior` with the identified joints replaced (the others keep the prior's figures).
    pub fn joint_model(&self, prior: &JointModel, name: &str) -> JointModel {
        let mut model = JointModel { name: name.to_string(), joints: prior.joints.clone() };
        for fit in &self.joints {
            model.joints[fit.motor] = fit.dynamics();
        }
        model
    }
}

/// Why a recording could not be fitted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    /// The recording leaves too few usable samples to fit; the number of samples.
    #[error("the recording leaves {0} usable samples: too short to fit (the excitation is 40 s)")]
    TooShort(usize),
    /// The low-pass cut-off (Hz, first) is not between 0 and 0.9 of the Nyquist frequency (Hz,
    /// second).
    #[error("the filter's cut-off {0} Hz is not between 0 and 0.9 of the sampling's Nyquist frequency ({1:.0} Hz)")]
    BadCutoff(f64, f64),
    /// The median sample interval (s) is not positive, finite and under 0.1 s.
    #[error("the recording's sample interval is not usable ({0} s)")]
    BadInterval(f64),
    /// Index of a sample with a NaN or infinite value.
    #[error("sample {0} holds a value that is not finite")]
    NotFinite(usize),
    /// The named joint moved too little for its three parameters to be told apart.
    #[error("joint `{0}` did not move enough to tell its parameters apart")]
    NotExcited(String),
}

/// A second-order Butterworth low-pass run forward and back (zero phase), its start and end
/// held at the first and last value.
pub fn zero_phase_low_pass(x: &[f64], cutoff_hz: f64, sample_interval_s: f64) -> Vec<f64> {
    let k = (std::f64::consts::PI * cutoff_hz * sample_interval_s).tan();
    let norm = 1.0 / (1.0 + std::f64::consts::SQRT_2 * k + k * k);
    let b0 = k * k * norm;
    let (b1, b2) = (2.0 * b0, b0);
    let a1 = 2.0 * (k * k - 1.0) * norm;
    let a2 = (1.0 - std::f64::consts::SQRT_2 * k + k * k) * norm;
    let pass = |input: &mut dyn Iterator<Item = f64>, first: f64| -> Vec<f64> {
        let (mut x1, mut x2, mut y1, mut y2) = (first, first, first, first);
        input
            .map(|x0| {
                let y0 = b0 * x0 + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
                (x2, x1, y2, y1) = (x1, x0, y1, y0);
                y0
            })
            .collect()
    };
    let Some(&first) = x.first() else { return Vec::new() };
    let forward = pass(&mut x.iter().copied(), first);
    let last = *forward.last().expect("not empty");
    let mut back = pass(&mut forward.iter().rev().copied(), last);
    back.reverse();
    back
}

/// Fits every joint of both arms (torso to hand) from `samples` (uniformly spaced sensor
/// samples of the excitation).
pub fn fit(
    samples: &[RobotState],
    model: &RobotModel,
    tables: &JointTables,
    config: &FitConfig,
) -> Result<Identification, FitError> {
    let n = samples.len();
    if n < 200 {
        return Err(FitError::TooShort(n));
    }
    if let Some(bad) = samples.iter().position(|s| {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let imu = s.imu.gyroscope_radps.iter().chain(&s.imu.accelerometer_mps2).copied().collect::<Vec<_>>();
        !(s.time_s.is_finite() && finite(&s.q_rad) && finite(&s.tau_measured_nm) && finite(&imu))
    }) {
        return Err(FitError::NotFinite(bad));
    }
    let mut intervals: Vec<f64> = samples.windows(2).map(|w| w[1].time_s - w[0].time_s).collect();
    intervals.sort_by(f64::total_cmp);
    let dt = intervals[intervals.len() / 2];
    if !(dt.is_finite() && dt > 0.0 && dt < 0.1) {
        return Err(FitError::BadInterval(dt));
    }
    let nyquist_hz = 0.5 / dt;
    if !(config.cutoff_hz > 0.0 && config.cutoff_hz < 0.9 * nyquist_hz) {
        return Err(FitError::BadCutoff(config.cutoff_hz, nyquist_hz));
    }
    let filter = |x: Vec<f64>| zero_phase_low_pass(&x, config.cutoff_hz, dt);
    let series = |pick: &dyn Fn(&RobotState) -> f64| filter(samples.iter().map(pick).collect());
    let f = &tables.frames;
    let imu_frame = model.frame(&f.imu).expect("the tables' IMU frame is in the model");
    let torso_from_imu = imu_frame.placement;
    let gyroscope: Vec<Vec<f64>> = (0..3).map(|a| series(&|s| s.imu.gyroscope_radps[a])).collect();
    let accelerometer: Vec<Vec<f64>> = (0..3).map(|a| series(&|s| s.imu.accelerometer_mps2[a])).collect();
    let imu_at = |k: usize, series: &[Vec<f64>]| Vector3::new(series[0][k], series[1][k], series[2][k]);
    let omega: Vec<Vector3<f64>> = (0..n).map(|k| torso_from_imu.rotation * imu_at(k, &gyroscope)).collect();

    let trim = ((config.trim_s / dt).round() as usize).max(2);
    let last = n.saturating_sub(trim + config.max_lag_samples + 1);
    if last <= trim + 50 {
        return Err(FitError::TooShort(n));
    }
    // A lost sample (a state message that never came) is a jump the filter spreads over about
    // two periods of its cut-off: the rows that near an interval off the median by more than
    // half are left out.
    let gap = |k: usize| ((samples[k + 1].time_s - samples[k].time_s) - dt).abs() > 0.5 * dt;
    let reach = (2.0 / (config.cutoff_hz * dt)).ceil() as usize + config.max_lag_samples + 2;
    let mut near_gap = vec![false; n];
    for k in (0..n - 1).filter(|&k| gap(k)) {
        for flag in &mut near_gap[k.saturating_sub(reach)..(k + reach + 1).min(n)] {
            *flag = true;
        }
    }
    let rows: Vec<usize> = (trim..last).filter(|&k| !near_gap[k]).collect();
    if rows.len() < 50 {
        return Err(FitError::TooShort(rows.len()));
    }
    let mut best: Option<(usize, f64, Vec<JointFit>)> = None;
    let mut columns: Vec<JointColumns> = Vec::new();
    for hand in [&f.left_hand, &f.right_hand] {
        let chain = KinematicChain::new(model, &f.torso, hand).expect("the arm chains are in the model");
        let m = chain.len();
        let q: Vec<Vec<f64>> = chain.joints.iter().map(|&j| series(&|s| s.q_rad[j])).collect();
        // The rates from the encoders' angles (a motor driver's own rate is noisier, and its
        // noise in the friction's smooth sign would bias the fit), as the simulator integrates
        // them: the rate at a sample is the angle's step into it.
        let dq: Vec<Vec<f64>> = q
            .iter()
            .map(|angles| {
                let mut rates: Vec<f64> = angles.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
                rates.insert(0, rates.first().copied().unwrap_or(0.0));
                rates
            })
            .collect();
        let tau: Vec<Vec<f64>> = chain.joints.iter().map(|&j| series(&|s| s.tau_measured_nm[j])).collect();
        let friction: Vec<Vec<f64>> =
            dq.iter().map(|v| filter(v.iter().map(|x| (x / FRICTION_SMOOTHING_RADPS).tanh()).collect())).collect();
        let mut data = chain.data();
        let zeros = vec![0.0; m];
        let mut inverse_dynamics: Vec<Vec<f64>> = vec![Vec::with_capacity(n); m];
        let mut acceleration: Vec<Vec<f64>> = vec![Vec::with_capacity(n); m];
        let (mut qk, mut dqk, mut ddqk) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        for k in 0..n - 1 {
            for i in 0..m {
                qk[i] = q[i][k];
                dqk[i] = dq[i][k];
                ddqk[i] = (dq[i][k + 1] - dq[i][k]) / dt;
            }
            let alpha = (omega[k + 1] - omega[k]) / dt;
            let root: RootMotion = torso_motion_from_imu(&torso_from_imu, omega[k], &imu_at(k, &accelerometer), alpha);
            chain.forward(&mut data, &qk);
            chain.inverse_dynamics(&mut data, &dqk, &ddqk, &root, &zeros);
            for i in 0..m {
                inverse_dynamics[i].push(data.inverse_dynamics_torques[i]);
                acceleration[i].push(ddqk[i]);
            }
        }
        for i in 0..m {
            let rows: Vec<[f64; 3]> = (0..n - 1).map(|k| [acceleration[i][k], dq[i][k], friction[i][k]]).collect();
            columns.push(JointColumns {
                motor: chain.joints[i],
                rows,
                inverse_dynamics_nm: inverse_dynamics[i].clone(),
                tau_nm: tau[i].clone(),
            });
        }
    }
    for lag in 0..=config.max_lag_samples {
        let mut total = 0.0;
        let mut fits = Vec::new();
        for c in &columns {
            let name = &tables.joints[c.motor].name;
            let ys: Vec<f64> = rows.iter().map(|&k| c.tau_nm[k + lag] - c.inverse_dynamics_nm[k]).collect();
            let xs: Vec<[f64; 3]> = rows.iter().map(|&k| c.rows[k]).collect();
            let fit = fit_joint(c.motor, name, &xs, &ys)?;
            total += fit.rms_after_nm.powi(2);
            fits.push(fit);
        }
        if best.as_ref().is_none_or(|(_, b, _)| total < *b) {
            best = Some((lag, total, fits));
        }
    }
    let (lag_samples, _, joints) = best.expect("at least one lag");
    Ok(Identification { lag_samples, sample_interval_s: dt, samples: rows.len(), joints })
}

/// One joint's series, per sample: the regressors (acceleration, rate, smooth sign), the
/// lossless inverse dynamics and the measured torque (both filtered).
struct JointColumns {
    motor: usize,
    rows: Vec<[f64; 3]>,
    inverse_dynamics_nm: Vec<f64>,
    tau_nm: Vec<f64>,
}

/// The least RMS joint acceleration (rad/s^2) and rate (rad/s) a joint's fit needs: a tenth of
/// what the excitation gives the least excited joint.
const MIN_EXCITATION: [f64; 2] = [0.3, 0.03];

const PARAMETER_NAMES: [&str; 3] = ["armature", "damping", "friction"];

/// Least squares of `y = x . (armature, damping, friction)` with the three held non-negative
/// (a negative one is dropped and the rest refitted).
fn fit_joint(motor: usize, name: &str, xs: &[[f64; 3]], ys: &[f64]) -> Result<JointFit, FitError> {
    // A joint that barely moved says nothing about its losses (encoder noise would still fit).
    let rms = |i: usize| (xs.iter().map(|x| x[i] * x[i]).sum::<f64>() / xs.len().max(1) as f64).sqrt();
    if !(rms(0) >= MIN_EXCITATION[0] && rms(1) >= MIN_EXCITATION[1]) {
        return Err(FitError::NotExcited(name.to_string()));
    }
    let mut free = [true; 3];
    loop {
        let mut normal = Matrix3::zeros();
        let mut rhs = Vector3::zeros();
        for (x, y) in xs.iter().zip(ys) {
            let x = Vector3::new(x[0], x[1], x[2]).component_mul(&Vector3::from(free.map(f64::from)));
            normal += x * x.transpose();
            rhs += x * *y;
        }
        for (i, &f) in free.iter().enumerate() {
            if !f {
                normal[(i, i)] = 1.0;
            }
        }
        let Some(inverse) = normal.try_inverse() else { return Err(FitError::NotExcited(name.to_string())) };
        // A column too small against the others to be told apart.
        if inverse.diagonal().iter().any(|v| !v.is_finite()) || normal.determinant().abs() < 1e-12 {
            return Err(FitError::NotExcited(name.to_string()));
        }
        let theta = inverse * rhs;
        if theta.iter().any(|v| !v.is_finite()) {
            return Err(FitError::NotExcited(name.to_string()));
        }
        if let Some(negative) = (0..3).find(|&i| free[i] && theta[i] < 0.0) {
            free[negative] = false;
            continue;
        }
        let residual = |theta: &Vector3<f64>| -> f64 {
            let sum: f64 = xs
                .iter()
                .zip(ys)
                .map(|(x, y)| (y - (x[0] * theta[0] + x[1] * theta[1] + x[2] * theta[2])).powi(2))
                .sum();
            (sum / ys.len() as f64).sqrt()
        };
        let rms_after = residual(&theta);
        let rms_before = residual(&Vector3::zeros());
        let dof = (ys.len() as f64 - 3.0).max(1.0);
        let variance = rms_after * rms_after * ys.len() as f64 / dof;
        let standard_error = [0, 1, 2].map(|i| if free[i] { (variance * inverse[(i, i)]).sqrt() } else { 0.0 });
        return Ok(JointFit {
            motor,
            name: name.to_string(),
            armature_kgm2: theta[0],
            damping_nms: theta[1],
            friction_nm: theta[2],
            standard_error,
            rms_before_nm: rms_before,
            rms_after_nm: rms_after,
            held_at_zero: (0..3).filter(|&i| !free[i]).map(|i| PARAMETER_NAMES[i]).collect(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The zero-phase filter passes a slow sine unchanged and in phase, and takes most of a
    /// fast one.
    #[test]
    fn the_zero_phase_filter_keeps_the_band_in_phase() {
        let dt = 0.005;
        let wave = |f: f64| (0..4000).map(|k| (std::f64::consts::TAU * f * k as f64 * dt).sin()).collect::<Vec<_>>();
        let slow = wave(1.0);
        let out = zero_phase_low_pass(&slow, 6.0, dt);
        let worst = out[500..3500].iter().zip(&slow[500..3500]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 0.002, "1 Hz through the 6 Hz filter: off by {worst}");
        let fast = zero_phase_low_pass(&wave(40.0), 6.0, dt);
        let peak = fast[500..3500].iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(peak < 0.03, "40 Hz through the 6 Hz filter: {peak} left");
    }

    /// Exact data: the three figures come back; a negative one is held at zero.
    #[test]
    fn the_joint_fit_recovers_its_three_figures() {
        let xs: Vec<[f64; 3]> = (0..2000)
            .map(|k| {
                let t = k as f64 * 0.005;
                let v = (2.0 * t).sin() + 0.3 * (7.0 * t).cos();
                let a = 2.0 * (2.0 * t).cos() - 2.1 * (7.0 * t).sin();
                [a, v, (v / FRICTION_SMOOTHING_RADPS).tanh()]
            })
            .collect();
        let ys: Vec<f64> = xs.iter().map(|x| 0.12 * x[0] + 0.8 * x[1] + 0.25 * x[2]).collect();
        let fit = fit_joint(3, "j", &xs, &ys).unwrap();
        assert!((fit.armature_kgm2 - 0.12).abs() < 1e-9 && (fit.damping_nms - 0.8).abs() < 1e-9);
        assert!((fit.friction_nm - 0.25).abs() < 1e-9 && fit.rms_after_nm < 1e-9 && fit.held_at_zero.is_empty());
        let ys: Vec<f64> = xs.iter().map(|x| 0.12 * x[0] + 0.8 * x[1] - 0.25 * x[2]).collect();
        let fit = fit_joint(3, "j", &xs, &ys).unwrap();
        assert_eq!(fit.held_at_zero, ["friction"]);
        assert_eq!(fit.friction_nm, 0.0);
        // A joint that hardly moved is refused, not fitted.
        let still: Vec<[f64; 3]> = xs.iter().map(|x| [1e-3 * x[0], 1e-3 * x[1], x[2]]).collect();
        assert_eq!(fit_joint(3, "j", &still, &ys), Err(FitError::NotExcited("j".into())));
    }
}
