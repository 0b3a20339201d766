//! A recorded excitation on disk: one JSON object per sensor sample (JSON lines), so that a run
//! on a real robot is kept and can be fitted again (`fame identify --from-recording FILE`).

use std::io::{BufRead, Write};
use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::robot::{ImuReading, RobotState};

/// One sample as written (motor order, SI units; the IMU's orientation as w, x, y, z).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    time_s: f64,
    q_rad: Vec<f64>,
    dq_radps: Vec<f64>,
    tau_measured_nm: Vec<f64>,
    imu_orientation_wxyz: [f64; 4],
    imu_gyroscope_radps: [f64; 3],
    imu_accelerometer_mps2: [f64; 3],
}

/// Writes `samples` to `path` as JSON lines, one sample a line (the file is created or replaced).
pub fn save(path: &Path, samples: &[RobotState]) -> Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    for s in samples {
        let o = s.imu.orientation.quaternion();
        let line = Line {
            time_s: s.time_s,
            q_rad: s.q_rad.clone(),
            dq_radps: s.dq_radps.clone(),
            tau_measured_nm: s.tau_measured_nm.clone(),
            imu_orientation_wxyz: [o.w, o.i, o.j, o.k],
            imu_gyroscope_radps: s.imu.gyroscope_radps.into(),
            imu_accelerometer_mps2: s.imu.accelerometer_mps2.into(),
        };
        serde_json::to_writer(&mut out, &line)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// The samples of a recording of `motors` joints; a line that does not parse, or of another
/// robot's size, is an error naming the line.
pub fn load(path: &Path, motors: usize) -> Result<Vec<RobotState>> {
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut samples = Vec::new();
    for (number, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("{} line {}", path.display(), number + 1);
        let l: Line = serde_json::from_str(&line).with_context(at)?;
        anyhow::ensure!(
            [l.q_rad.len(), l.dq_radps.len(), l.tau_measured_nm.len()] == [motors; 3],
            "{}: {} joints, not the H1_2's {motors}",
            at(),
            l.q_rad.len()
        );
        let [w, x, y, z] = l.imu_orientation_wxyz;
        samples.push(RobotState {
            time_s: l.time_s,
            q_rad: l.q_rad,
            dq_radps: l.dq_radps,
            tau_measured_nm: l.tau_measured_nm,
            imu: ImuReading {
                orientation: UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
                gyroscope_radps: Vector3::from(l.imu_gyroscope_radps),
                accelerometer_mps2: Vector3::from(l.imu_accelerometer_mps2),
            },
        });
    }
    Ok(samples)
}
