//! Unitree's "hg" low-level messages (H1_2, G1), field for field as in Unitree's IDL
//! (`unitree_hg::msg::dds_`), and their CRC.
//!
//! On the wire they are plain CDR (serde through rustdds; the fixed arrays carry no length
//! prefix, hence `BigArray`). The CRC is not over those bytes: the robot's firmware computes it
//! over the message as a C struct in memory (little-endian, 4-byte alignment, padding zeroed),
//! read as 32-bit words, every word but the last (the crc itself). [`LowCmd::c_layout`] and
//! [`LowState::c_layout`] write that image; a LowCmd whose crc is wrong is dropped by the robot.

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// Motor slots in a message (the H1_2 uses the first 27, in the project's motor order).
pub const MOTOR_SLOTS: usize = 35;
/// Bytes of the C images the CRC covers.
pub const LOW_CMD_C_BYTES: usize = 1004;
/// Bytes of the LowState C image the CRC covers.
pub const LOW_STATE_C_BYTES: usize = 2092;
/// DDS type names, exactly as Unitree's SDKs register them.
pub const LOW_CMD_TYPE: &str = "unitree_hg::msg::dds_::LowCmd_";
/// DDS type name of [`LowState`].
pub const LOW_STATE_TYPE: &str = "unitree_hg::msg::dds_::LowState_";
/// Topic of the commands to the robot.
pub const LOW_CMD_TOPIC: &str = "rt/lowcmd";
/// Topic of the robot's state.
pub const LOW_STATE_TOPIC: &str = "rt/lowstate";
/// `MotorCmd_::mode` of an enabled motor (0: off, no torque).
pub const MOTOR_ENABLED: u8 = 1;

/// One motor's command (`MotorCmd_`): the motor applies
/// `tau + kp (q - q_measured) + kd (dq - dq_measured)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MotorCmd {
    /// 0: off (no torque), [`MOTOR_ENABLED`]: on.
    pub mode: u8,
    /// Position target, rad.
    pub q: f32,
    /// Velocity target, rad/s.
    pub dq: f32,
    /// Feed-forward torque, N m.
    pub tau: f32,
    /// Position gain, N m/rad.
    pub kp: f32,
    /// Velocity gain, N m s/rad.
    pub kd: f32,
    /// Reserved (zero).
    pub reserve: u32,
}

/// The low-level command (`LowCmd_`, topic `rt/lowcmd`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LowCmd {
    /// Ankle (parallel mechanism) control mode: 0 pitch/roll, 1 the A/B motors; 0 here.
    pub mode_pr: u8,
    /// The robot's machine type, echoed from its LowState (the firmware ignores another).
    pub mode_machine: u8,
    /// Per motor slot, the project's motor order first.
    #[serde(with = "BigArray")]
    pub motor_cmd: [MotorCmd; MOTOR_SLOTS],
    /// Reserved words, ignored by the firmware (this project: the answered tick, the supervisor
    /// phase).
    pub reserve: [u32; 4],
    /// CRC-32 of the C image ([`LowCmd::compute_crc`]).
    pub crc: u32,
}

/// The torso IMU's reading (`IMUState_`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImuState {
    /// w, x, y, z.
    pub quaternion: [f32; 4],
    /// Angular velocity, IMU frame, rad/s.
    pub gyroscope: [f32; 3],
    /// Specific force (about +9.8 up at rest), IMU frame, m/s^2.
    pub accelerometer: [f32; 3],
    /// Orientation as roll, pitch, yaw, rad.
    pub rpy: [f32; 3],
    /// IMU temperature, °C.
    pub temperature: i16,
}

/// One motor's state (`MotorState_`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MotorState {
    /// The motor's mode (0: off, 1: on).
    pub mode: u8,
    /// Joint position, rad.
    pub q: f32,
    /// Joint velocity, rad/s.
    pub dq: f32,
    /// Joint acceleration, rad/s^2.
    pub ddq: f32,
    /// Estimated joint torque, N m.
    pub tau_est: f32,
    /// Motor temperatures (two sensors), °C.
    pub temperature: [i16; 2],
    /// Motor supply voltage, V.
    pub vol: f32,
    /// Raw sensor words.
    pub sensor: [u32; 2],
    /// Motor status and error flags.
    pub motorstate: u32,
    /// Reserved.
    pub reserve: [u32; 4],
}

/// The robot's low-level state (`LowState_`, topic `rt/lowstate`), about 500 Hz.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LowState {
    /// Firmware version words.
    pub version: [u32; 2],
    /// Ankle (parallel mechanism) control mode: 0 pitch/roll, 1 the A/B motors.
    pub mode_pr: u8,
    /// The robot's machine type (a command must echo it).
    pub mode_machine: u8,
    /// The robot's clock, ms.
    pub tick: u32,
    /// The torso IMU.
    pub imu_state: ImuState,
    /// Per motor slot, the project's motor order first.
    #[serde(with = "BigArray")]
    pub motor_state: [MotorState; MOTOR_SLOTS],
    /// The wireless remote's raw bytes.
    #[serde(with = "BigArray")]
    pub wireless_remote: [u8; 40],
    /// Reserved.
    pub reserve: [u32; 4],
    /// CRC-32 of the C image ([`LowState::compute_crc`]).
    pub crc: u32,
}

impl Default for LowCmd {
    fn default() -> Self {
        LowCmd { mode_pr: 0, mode_machine: 0, motor_cmd: [MotorCmd::default(); MOTOR_SLOTS], reserve: [0; 4], crc: 0 }
    }
}

impl Default for LowState {
    fn default() -> Self {
        LowState {
            version: [0; 2],
            mode_pr: 0,
            mode_machine: 0,
            tick: 0,
            imu_state: ImuState::default(),
            motor_state: [MotorState::default(); MOTOR_SLOTS],
            wireless_remote: [0; 40],
            reserve: [0; 4],
            crc: 0,
        }
    }
}

/// Little-endian writer of a C struct image with explicit padding.
struct CImage(Vec<u8>);

impl CImage {
    fn with_capacity(n: usize) -> CImage {
        CImage(Vec::with_capacity(n))
    }
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn pad(&mut self, n: usize) {
        self.0.extend(std::iter::repeat_n(0, n));
    }
    fn i16(&mut self, v: i16) {
        self.0.extend(v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.0.extend(v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.0.extend(v.to_le_bytes());
    }
}

impl LowCmd {
    /// The message as the C struct the firmware checks (1004 bytes).
    pub fn c_layout(&self) -> Vec<u8> {
        let mut b = CImage::with_capacity(LOW_CMD_C_BYTES);
        b.u8(self.mode_pr);
        b.u8(self.mode_machine);
        b.pad(2);
        for m in &self.motor_cmd {
            b.u8(m.mode);
            b.pad(3);
            for v in [m.q, m.dq, m.tau, m.kp, m.kd] {
                b.f32(v);
            }
            b.u32(m.reserve);
        }
        self.reserve.iter().for_each(|&v| b.u32(v));
        b.u32(self.crc);
        debug_assert_eq!(b.0.len(), LOW_CMD_C_BYTES);
        b.0
    }

    /// The CRC this message should carry.
    pub fn compute_crc(&self) -> u32 {
        crc32_words(&self.c_layout())
    }

    /// Sets `crc` to the computed value.
    pub fn seal(&mut self) {
        self.crc = self.compute_crc();
    }
}

impl LowState {
    /// The message as the C struct the firmware checks (2092 bytes).
    pub fn c_layout(&self) -> Vec<u8> {
        let mut b = CImage::with_capacity(LOW_STATE_C_BYTES);
        self.version.iter().for_each(|&v| b.u32(v));
        b.u8(self.mode_pr);
        b.u8(self.mode_machine);
        b.pad(2);
        b.u32(self.tick);
        let imu = &self.imu_state;
        for v in imu.quaternion.iter().chain(&imu.gyroscope).chain(&imu.accelerometer).chain(&imu.rpy) {
            b.f32(*v);
        }
        b.i16(imu.temperature);
        b.pad(2);
        for m in &self.motor_state {
            b.u8(m.mode);
            b.pad(3);
            for v in [m.q, m.dq, m.ddq, m.tau_est] {
                b.f32(v);
            }
            m.temperature.iter().for_each(|&t| b.i16(t));
            b.f32(m.vol);
            m.sensor.iter().for_each(|&v| b.u32(v));
            b.u32(m.motorstate);
            m.reserve.iter().for_each(|&v| b.u32(v));
        }
        self.wireless_remote.iter().for_each(|&v| b.u8(v));
        self.reserve.iter().for_each(|&v| b.u32(v));
        b.u32(self.crc);
        debug_assert_eq!(b.0.len(), LOW_STATE_C_BYTES);
        b.0
    }

    /// The CRC this message should carry.
    pub fn compute_crc(&self) -> u32 {
        crc32_words(&self.c_layout())
    }

    /// Sets `crc` to the computed value.
    pub fn seal(&mut self) {
        self.crc = self.compute_crc();
    }

    /// Whether the crc matches the content.
    pub fn crc_ok(&self) -> bool {
        self.crc == self.compute_crc()
    }
}

/// Unitree's CRC-32 over a C image: polynomial 0x04C11DB7, start 0xFFFFFFFF, no final xor, fed
/// 32-bit little-endian words most significant bit first, every word but the last. Each data
/// bit is xored into the polynomial step after the shift (Unitree's `crc32_core`), which makes it
/// differ from the textbook CRC-32/MPEG-2 over the same bytes.
pub fn crc32_words(image: &[u8]) -> u32 {
    const POLYNOMIAL: u32 = 0x04c1_1db7;
    let words = image.len() / 4;
    let mut crc = 0xffff_ffffu32;
    for chunk in image.chunks_exact(4).take(words.saturating_sub(1)) {
        let data = u32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        for bit in (0..32).rev() {
            let carry = crc & 0x8000_0000 != 0;
            crc <<= 1;
            if carry {
                crc ^= POLYNOMIAL;
            }
            if data & (1 << bit) != 0 {
                crc ^= POLYNOMIAL;
            }
        }
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The golden values measured with Unitree's own CRC on all-zero messages, and the C images'
    /// sizes of Unitree's pack formats.
    #[test]
    fn crcs_of_all_zero_messages_match_unitrees() {
        assert_eq!(LowCmd::default().c_layout().len(), 1004);
        assert_eq!(LowState::default().c_layout().len(), 2092);
        assert_eq!(LowCmd::default().compute_crc(), 0xfe17_2f9f);
        assert_eq!(LowState::default().compute_crc(), 0xd64b_b04a);
    }

    /// A message with a distinct value in every field (so a field out of place changes the CRC),
    /// against Unitree's own CRC: `unitree_sdk2py.utils.crc.CRC` 1.0.1 on its pure-Python path
    /// (`_crc_py` over its own pack formats), with these values, gave 0x80db5e29 and 0xe4bbbe50.
    #[test]
    fn crcs_of_filled_messages_match_unitrees() {
        let mut cmd = LowCmd { mode_pr: 1, mode_machine: 6, reserve: [7, 8, 9, 10], ..LowCmd::default() };
        for (j, c) in cmd.motor_cmd.iter_mut().enumerate() {
            // Computed in f64 and rounded once, as Python does before packing.
            let k = j as f64;
            let f = |v: f64| v as f32;
            *c = MotorCmd {
                mode: (j % 2) as u8,
                q: f(0.01 * k),
                dq: f(-0.02 * k),
                tau: f(0.5 * k),
                kp: f(10.0 + k),
                kd: f(0.25 * k),
                reserve: 1000 + j as u32,
            };
        }
        assert_eq!(cmd.compute_crc(), 0x80db_5e29);
        let mut state = LowState {
            version: [3, 4],
            mode_pr: 1,
            mode_machine: 6,
            tick: 123_456,
            imu_state: ImuState {
                quaternion: [0.9, 0.1, -0.2, 0.3],
                gyroscope: [0.01, -0.02, 0.03],
                accelerometer: [0.1, 0.2, 9.8],
                rpy: [0.4, -0.5, 0.6],
                temperature: -12,
            },
            reserve: [11, 12, 13, 14],
            ..LowState::default()
        };
        for (j, m) in state.motor_state.iter_mut().enumerate() {
            let (k, u) = (j as f64, j as u32);
            let f = |v: f64| v as f32;
            *m = MotorState {
                mode: 1,
                q: f(0.03 * k),
                dq: f(-0.01 * k),
                ddq: 0.5,
                tau_est: f(0.2 * k),
                temperature: [30 + j as i16, -(j as i16)],
                vol: 50.5,
                sensor: [u, 2 * u],
                motorstate: 77 + u,
                reserve: [u, u + 1, u + 2, u + 3],
            };
        }
        for (k, w) in state.wireless_remote.iter_mut().enumerate() {
            *w = k as u8;
        }
        assert_eq!(state.compute_crc(), 0xe4bb_be50);
    }

    /// The crc field itself is not covered; any other field is, padding excluded.
    #[test]
    fn the_crc_covers_every_field_but_itself() {
        let base = LowCmd::default().compute_crc();
        let mut cmd = LowCmd { crc: 0x1234_5678, ..LowCmd::default() };
        assert_eq!(cmd.compute_crc(), base);
        cmd.motor_cmd[34].kd = 1.0;
        assert_ne!(cmd.compute_crc(), base);
        let mut state = LowState::default();
        state.wireless_remote[39] = 1;
        assert!(!state.crc_ok());
        state.seal();
        assert!(state.crc_ok());
    }

    /// CDR through rustdds' own encoder: fixed arrays without a length prefix. LowCmd_ is 1000
    /// bytes there (the C image's 2 bytes of padding after `mode_machine` are not in CDR, whose
    /// alignment is per primitive: the first motor's `mode` sits at offset 2).
    #[test]
    fn cdr_carries_the_fixed_arrays_without_length_prefixes() {
        let mut cmd = LowCmd::default();
        cmd.motor_cmd[26].kp = 200.0;
        cmd.seal();
        let bytes = rustdds::cdr_encoding::to_vec::<LowCmd, byteorder::LittleEndian>(&cmd).unwrap();
        assert_eq!(bytes.len(), 1000);
        let (back, _) =
            rustdds::cdr_encoding::from_bytes::<LowCmd, byteorder::LittleEndian>(&bytes).expect("round trip");
        assert_eq!(back, cmd);
        let state = rustdds::cdr_encoding::to_vec::<LowState, byteorder::LittleEndian>(&LowState::default()).unwrap();
        let (back, _) =
            rustdds::cdr_encoding::from_bytes::<LowState, byteorder::LittleEndian>(&state).expect("round trip");
        assert_eq!(back, LowState::default());
    }
}
