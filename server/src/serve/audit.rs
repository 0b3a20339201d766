//! The server's security log: every event an operator needs to see who tried what — a refused
//! `Origin` or `Host`, a wrong or throttled token, a full server, a seat taken or passed, a
//! connection dropped and why, a recording started or stopped — as `tracing` events on stderr,
//! human-readable by default or one JSON object a line (`fame serve --log-format json`).
//!
//! Each kind of event is throttled on its own: at most [`EVENTS_PER_WINDOW`] lines of a kind per
//! [`WINDOW`], and the first line after a quiet spell says how many were left out
//! (`suppressed`), so a flood of bad handshakes cannot flood the log or the disk.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Lines of one kind written per [`WINDOW`] at most.
pub const EVENTS_PER_WINDOW: u32 = 20;
/// The throttle's window.
pub const WINDOW: Duration = Duration::from_secs(10);

/// The target every security event is logged under (a log collector can filter on it).
pub const TARGET: &str = "fame::security";

/// How the log is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// One line a message, for a terminal.
    #[default]
    Text,
    /// One JSON object a line (`timestamp`, `level`, `target`, `event`, the fields), for collection.
    Json,
}

impl std::str::FromStr for LogFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<LogFormat, String> {
        match s {
            "text" => Ok(LogFormat::Text),
            "json" => Ok(LogFormat::Json),
            other => Err(format!("unknown log format `{other}` (text, json)")),
        }
    }
}

/// Installs the process's log writer on stderr: this project's events at `info` and above
/// (`FAME_LOG`, an `EnvFilter` directive, overrides it). A second call leaves the first in place.
pub fn init(format: LogFormat) {
    use tracing_subscriber::prelude::*;
    // Only this crate's events by default: the DDS and Rerun crates log a great deal at `info`.
    let filter = tracing_subscriber::filter::Targets::new()
        .with_target("fame", tracing::Level::INFO)
        .with_default(tracing::level_filters::LevelFilter::WARN);
    let filter = match std::env::var("FAME_LOG") {
        Ok(directive) => directive.parse().unwrap_or(filter),
        Err(_) => filter,
    };
    let layer = tracing_subscriber::fmt::layer().with_writer(std::io::stderr);
    let subscriber = tracing_subscriber::registry().with(filter);
    // `set_global_default`, not `init`: no bridge from the `log` crate (the DDS stack's chatter).
    let _ = match format {
        LogFormat::Text => tracing::subscriber::set_global_default(subscriber.with(layer.with_ansi(false))),
        LogFormat::Json => {
            tracing::subscriber::set_global_default(subscriber.with(layer.json().flatten_event(true).with_ansi(false)))
        }
    };
}

/// Counts of one kind of event in the current window.
#[derive(Debug)]
struct Window {
    started: Instant,
    logged: u32,
    suppressed: u64,
}

/// The per-kind throttle behind [`security_event!`](crate::security_event).
#[derive(Debug, Default)]
pub struct Throttle {
    kinds: Mutex<HashMap<&'static str, Window>>,
}

impl Throttle {
    /// Whether an event of `kind` at `now` is written; `Some(n)`: yes, and `n` of its kind were
    /// left out since the last one written.
    pub fn admit(&self, kind: &'static str, now: Instant) -> Option<u64> {
        let mut kinds = self.kinds.lock().unwrap_or_else(|e| e.into_inner());
        let window = kinds.entry(kind).or_insert(Window { started: now, logged: 0, suppressed: 0 });
        if now.duration_since(window.started) >= WINDOW {
            window.started = now;
            window.logged = 0;
        }
        if window.logged < EVENTS_PER_WINDOW {
            window.logged += 1;
            Some(std::mem::take(&mut window.suppressed))
        } else {
            window.suppressed += 1;
            None
        }
    }
}

/// The process's throttle.
pub fn throttle() -> &'static Throttle {
    static THROTTLE: std::sync::OnceLock<Throttle> = std::sync::OnceLock::new();
    THROTTLE.get_or_init(Throttle::default)
}

/// Logs a security event of a kind (a string literal, the `event` field) at a level (`INFO`,
/// `WARN`), throttled per kind: `security_event!(WARN, "origin_refused", peer = %ip, "why")`.
#[macro_export]
macro_rules! security_event {
    ($level:ident, $kind:literal, $($rest:tt)+) => {
        if let Some(suppressed) = $crate::serve::audit::throttle().admit($kind, std::time::Instant::now()) {
            tracing::event!(
                target: "fame::security",
                tracing::Level::$level,
                event = $kind,
                suppressed,
                $($rest)+
            );
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flood of one kind writes [`EVENTS_PER_WINDOW`] lines a window; the first line of the next
    /// window counts what was left out; another kind is not held back by the flood.
    #[test]
    fn a_flood_is_throttled_per_kind_and_counted() {
        let throttle = Throttle::default();
        let t0 = Instant::now();
        let written = (0..1000).filter(|_| throttle.admit("token_refused", t0).is_some()).count();
        assert_eq!(written, EVENTS_PER_WINDOW as usize);
        assert_eq!(throttle.admit("origin_refused", t0), Some(0));
        assert_eq!(throttle.admit("token_refused", t0 + WINDOW / 2), None);
        assert_eq!(throttle.admit("token_refused", t0 + WINDOW), Some(981));
        assert_eq!(throttle.admit("token_refused", t0 + WINDOW), Some(0));
    }

    #[test]
    fn formats_parse() {
        assert_eq!("json".parse::<LogFormat>(), Ok(LogFormat::Json));
        assert!("xml".parse::<LogFormat>().unwrap_err().contains("text, json"));
    }
}
