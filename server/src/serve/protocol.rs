//! The WebSocket protocol between the server and its browsers: JSON text messages, each an
//! object with a `type`. Clients send [`ClientMessage`]s; the server answers each with an `ack`
//! (with the warnings of any value it had to clamp) or an `error`, streams `state` frames at
//! 50 Hz, and broadcasts `event`s (probe progress and results, controller fallbacks).
//!
//! Parsing here checks the shape and finiteness of a message; the robot session checks the
//! values against the robot (limits, known names) because only it knows the current state.

use serde::{Deserialize, Serialize};

/// Largest client message accepted, bytes (the largest legitimate one, a 15-joint pose, is < 1 kB).
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 16 * 1024;

/// One hand (`left` or `right` on the wire).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    /// The left hand.
    Left,
    /// The right hand.
    Right,
}

impl Hand {
    /// The hand's index in per-hand arrays: 0 for the left, 1 for the right.
    pub fn index(self) -> usize {
        match self {
            Hand::Left => 0,
            Hand::Right => 1,
        }
    }
}

/// Which hands a load or a probe acts on (`left`, `right` or `both` on the wire).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Hands {
    /// The left hand only.
    Left,
    /// The right hand only.
    Right,
    /// Both hands.
    Both,
}

/// What a browser may ask for. Angles in rad, positions in m (world frame), forces in N (world
/// frame), masses in kg, heights in m.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    /// Move a hand point to a world position (server-side IK on that arm).
    HandTarget {
        /// Which hand.
        hand: Hand,
        /// Target position of the hand point, world frame, m.
        position: [f64; 3],
    },
    /// Set one upper-body joint's target by name.
    Joint {
        /// Name of the upper-body joint (as in the URDF).
        name: String,
        /// Joint target, rad (clamped to the joint's limits).
        value: f64,
    },
    /// Set all 15 upper-body targets (torso, left arm, right arm).
    UpperBody {
        /// The 15 upper-body targets, rad.
        q: Vec<f64>,
    },
    /// Upper-body targets from a preset: `nominal`, `C1`..`C5`.
    Preset {
        /// The preset's name.
        name: String,
    },
    /// A constant world-frame force on one hand point.
    Force {
        /// Which hand.
        hand: Hand,
        /// The force, world frame, N (clamped in magnitude).
        force: [f64; 3],
    },
    /// "Hold m kg": a downward force m g on one or both hands (the paper's RE1/RE2).
    Load {
        /// Which hands hold the mass.
        hands: Hands,
        /// The mass, kg (clamped to 0 and the session's limit).
        mass_kg: f64,
    },
    /// Forces drawn as the paper's evaluation draws them (uniform per axis, both hands).
    RandomForces {},
    /// Remove both hands' forces.
    ClearForces {},
    /// A shove: an instantaneous change of the pelvis velocity, m/s.
    Push {
        /// Change of the pelvis's linear velocity, world frame, m/s (clamped in magnitude).
        velocity: [f64; 3],
    },
    /// Make the named controller the active one (blended switch).
    Controller {
        /// The controller's name (built-in or bundle).
        name: String,
    },
    /// h_cmd, m.
    BaseHeight {
        /// Commanded base height h_cmd, m (clamped to the session's range).
        value: f64,
    },
    /// Stop the simulated time (simulation only).
    Pause {},
    /// Run on after a pause; pending steps are dropped.
    Resume {},
    /// Advance this many control ticks (20 ms each) while paused; default 1.
    Step {
        /// Ticks to advance (default 1, clamped to the session's limit).
        ticks: Option<u32>,
    },
    /// Simulated time per wall time, 0.25-4.
    Speed {
        /// Simulated seconds per wall second (clamped to 0.25-4).
        value: f64,
    },
    /// Restart from a standing pose (a preset, default the current targets' preset or nominal).
    /// Hand forces stay unless `clear_forces`.
    Reset {
        /// Preset to stand up in (default: the current upper-body targets).
        preset: Option<String>,
        /// Also remove both hands' forces (default: false).
        clear_forces: Option<bool>,
    },
    /// Feed the encoder the true hand forces instead of the estimate.
    OracleForces {
        /// Whether the encoder gets the true forces (enabling: simulation only).
        enabled: bool,
    },
    /// Which hand-force estimator feeds the controllers (`quasi_static`, `dynamic`).
    Estimator {
        /// The estimator's name.
        name: String,
    },
    /// Start (true) or stop (false) writing this session to a Rerun `.rrd` file.
    Record {
        /// Start (true) or stop (false) recording.
        enabled: bool,
    },
    /// The directional envelope of the current pose and controller, in the background.
    Probe {
        /// Which hands the probe's force acts on (default: left).
        hands: Option<Hands>,
        /// Force directions over the sphere (default 26).
        directions: Option<usize>,
        /// Largest force magnitude tried, N (default 120, clamped to 5 and the session's limit).
        max_force: Option<f64>,
    },
    /// A real robot's safety supervisor: `start` hands the motors to the controller (from
    /// `hold`), `damp` is the e-stop (latched), `rearm` goes from damping to the soft move.
    Safety {
        /// What to ask the supervisor for.
        action: SafetyAction,
    },
    /// Take the controlling seat from the viewer that holds it (handled by the connection, not
    /// the robot; every viewer gets a `control` event).
    TakeOver {},
    /// Stop the running envelope probe (at its next trial).
    ProbeCancel {},
    /// After a fall, restart standing by itself 2 s later (simulation), the pose targets and
    /// hand forces kept.
    AutoReset {
        /// Whether a fall is followed by an automatic reset (enabling: simulation only).
        enabled: bool,
    },
}

/// What the operator asks a real robot's safety supervisor for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyAction {
    /// Hand the motors from the hold to the controller.
    Start,
    /// The e-stop: damp every motor (latched).
    Damp,
    /// From damping, start the soft move back to the hold.
    Rearm,
}

/// A client message with the client's optional correlation id.
#[derive(Clone, Debug, PartialEq)]
pub struct Request {
    /// The client's correlation id, echoed in the reply (any JSON value).
    pub id: Option<serde_json::Value>,
    /// The message itself.
    pub message: ClientMessage,
}

/// Parses one text message; the error is what the client is told.
pub fn parse(text: &str) -> Result<Request, (Option<serde_json::Value>, String)> {
    if text.len() > MAX_CLIENT_MESSAGE_BYTES {
        return Err((None, format!("message of {} bytes exceeds {MAX_CLIENT_MESSAGE_BYTES}", text.len())));
    }
    let mut value: serde_json::Value = serde_json::from_str(text).map_err(|e| {
        let e = e.to_string();
        if e.starts_with("number out of range") {
            (None, format!("a value is not a finite number ({e})"))
        } else {
            (None, format!("malformed JSON: {e}"))
        }
    })?;
    let Some(object) = value.as_object_mut() else {
        return Err((None, "a message must be a JSON object with a `type`".to_string()));
    };
    let id = object.remove("id");
    let kind = match object.get("type") {
        Some(serde_json::Value::String(kind)) => kind.clone(),
        Some(_) => return Err((id, "`type` must be a string".to_string())),
        None => return Err((id, "a message needs a `type`".to_string())),
    };
    if let Some(path) = first_non_finite(&value, String::new()) {
        return Err((id, format!("`{kind}`: {path} is not a finite number")));
    }
    if !MESSAGE_TYPES.contains(&kind.as_str()) {
        return Err((id, format!("unknown message type `{kind}` (known: {})", MESSAGE_TYPES.join(", "))));
    }
    match serde_json::from_value::<ClientMessage>(value) {
        Ok(message) => Ok(Request { id, message }),
        Err(e) => Err((id, format!("`{kind}`: {e}"))),
    }
}

/// The `type`s of [`ClientMessage`], as they are spelled on the wire.
pub const MESSAGE_TYPES: [&str; 24] = [
    "hand_target",
    "joint",
    "upper_body",
    "preset",
    "force",
    "load",
    "random_forces",
    "clear_forces",
    "push",
    "controller",
    "base_height",
    "pause",
    "resume",
    "step",
    "speed",
    "reset",
    "oracle_forces",
    "estimator",
    "record",
    "probe",
    "safety",
    "take_over",
    "probe_cancel",
    "auto_reset",
];

/// JSON has no NaN or infinity, but a number too large for f64 parses as infinite, and `null`
/// (what JavaScript's JSON.stringify writes for NaN) in a numeric field fails to deserialize:
/// report both as "not a finite number" with where it was.
fn first_non_finite(value: &serde_json::Value, path: String) -> Option<String> {
    match value {
        serde_json::Value::Number(n) => match n.as_f64() {
            Some(v) if v.is_finite() => None,
            _ => Some(if path.is_empty() { "a value".into() } else { path }),
        },
        // Every array of the protocol holds numbers: a null in one is a NaN that JSON lost.
        serde_json::Value::Array(items) => items.iter().enumerate().find_map(|(i, v)| {
            if v.is_null() { Some(format!("{path}[{i}]")) } else { first_non_finite(v, format!("{path}[{i}]")) }
        }),
        serde_json::Value::Object(map) => map.iter().find_map(|(k, v)| {
            let here = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
            if v.is_null() && NUMERIC_FIELDS.contains(&k.as_str()) { Some(here) } else { first_non_finite(v, here) }
        }),
        _ => None,
    }
}

const NUMERIC_FIELDS: [&str; 6] = ["value", "mass_kg", "position", "force", "velocity", "max_force"];

/// The server's reply to one request.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Ack {
    /// Values clamped to their limits, or targets not reached, in words.
    pub warnings: Vec<String>,
    /// Command sequence number: the first state frame with `command_seq` >= this reflects it.
    pub seq: u64,
}

/// Serialises a reply to `id`.
pub fn ack_message(id: &Option<serde_json::Value>, ack: &Ack) -> String {
    serde_json::json!({ "type": "ack", "id": id, "seq": ack.seq, "warnings": ack.warnings }).to_string()
}

/// Serialises an `error` reply to `id` with `message`.
pub fn error_message(id: &Option<serde_json::Value>, message: &str) -> String {
    serde_json::json!({ "type": "error", "id": id, "message": message }).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_known_messages_and_keeps_the_id() {
        let r = parse(r#"{"type":"force","hand":"left","force":[1,2,-3],"id":7}"#).unwrap();
        assert_eq!(r.id, Some(serde_json::json!(7)));
        assert_eq!(r.message, ClientMessage::Force { hand: Hand::Left, force: [1.0, 2.0, -3.0] });
        let r = parse(r#"{"type":"step"}"#).unwrap();
        assert_eq!(r.message, ClientMessage::Step { ticks: None });
    }

    #[test]
    fn every_message_type_parses() {
        let samples = [
            r#"{"type":"hand_target","hand":"right","position":[0.3,-0.2,1.0]}"#,
            r#"{"type":"joint","name":"torso_joint","value":0.1}"#,
            r#"{"type":"upper_body","q":[0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]}"#,
            r#"{"type":"preset","name":"C1"}"#,
            r#"{"type":"force","hand":"left","force":[0,0,-10]}"#,
            r#"{"type":"load","hands":"both","mass_kg":2}"#,
            r#"{"type":"random_forces"}"#,
            r#"{"type":"clear_forces"}"#,
            r#"{"type":"push","velocity":[0.5,0,0]}"#,
            r#"{"type":"controller","name":"com_balance"}"#,
            r#"{"type":"base_height","value":0.9}"#,
            r#"{"type":"pause"}"#,
            r#"{"type":"resume"}"#,
            r#"{"type":"step","ticks":3}"#,
            r#"{"type":"speed","value":2}"#,
            r#"{"type":"reset","preset":"C2","clear_forces":true}"#,
            r#"{"type":"oracle_forces","enabled":true}"#,
            r#"{"type":"estimator","name":"quasi_static"}"#,
            r#"{"type":"record","enabled":true}"#,
            r#"{"type":"probe","hands":"both","directions":8,"max_force":80}"#,
            r#"{"type":"safety","action":"rearm"}"#,
            r#"{"type":"take_over"}"#,
            r#"{"type":"probe_cancel"}"#,
            r#"{"type":"auto_reset","enabled":true}"#,
        ];
        assert_eq!(samples.len(), MESSAGE_TYPES.len());
        for (sample, kind) in samples.iter().zip(MESSAGE_TYPES) {
            assert!(sample.contains(&format!(r#""type":"{kind}""#)));
            parse(sample).unwrap_or_else(|e| panic!("{sample}: {e:?}"));
        }
    }

    #[test]
    fn rejects_bad_input_with_reasons() {
        let why = |t: &str| parse(t).unwrap_err().1;
        assert!(why("{not json").starts_with("malformed JSON"));
        assert!(why("[1,2]").contains("JSON object"));
        assert!(why(r#"{"type":"fly"}"#).starts_with("unknown message type `fly` (known: hand_target,"));
        assert!(why(r#"{"type":"speed","value":1e999}"#).contains("not a finite number"));
        assert!(why(r#"{"type":"force","hand":"left","force":[1,null,0]}"#).contains("force[1]"));
        assert!(why(r#"{"type":"base_height","value":null}"#).contains("not a finite"));
        assert!(why(r#"{"type":"force","hand":"middle","force":[0,0,0]}"#).contains("unknown variant"));
        assert!(why(r#"{"type":"force","hand":"left","force":[0,0]}"#).contains("force"));
        assert!(why(r#"{"type":"pause","extra":1}"#).contains("unknown field"));
        assert!(why(&format!(r#"{{"type":"pause","pad":"{}"}}"#, "x".repeat(20000))).contains("exceeds"));
        let (id, _) = parse(r#"{"type":"speed","value":"fast","id":"a"}"#).unwrap_err();
        assert_eq!(id, Some(serde_json::json!("a")));
    }
}
