//! The physics and control thread: owns the [`Session`], wakes every 20 ms of wall time, applies
//! the commands that arrived, advances the simulation by the speed's worth of control ticks and
//! publishes one serialised state frame. Clients never block it: commands arrive on an unbounded
//! channel it drains without waiting, frames leave through a `watch` (each viewer reads the
//! latest; a slow viewer skips frames instead of holding the loop), events through a `broadcast`.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, oneshot, watch};

use super::protocol::{Ack, ClientMessage};
use super::session::{Effect, LoopStats, ProbeRequest, Session};
use crate::eval::probes::{self, Hands as ProbeHands};

/// Wall-clock period of the loop and of the state stream (50 Hz).
pub const PERIOD: Duration = Duration::from_millis(20);

/// A command with the channel its reply goes back on.
pub struct Envelope {
    /// The parsed client message.
    pub message: ClientMessage,
    /// Where the [`Ack`] (or the error the client is told) goes.
    pub reply: oneshot::Sender<Result<Ack, String>>,
    /// The viewer that sent it: it must still hold the controlling seat when the command is
    /// applied (a take-over may have come in between).
    pub sender: u64,
}

/// Loop timing kept for `/api/stats` and the load benchmark.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct TimingStats {
    /// Loop periods run so far.
    pub periods: u64,
    /// Periods that started more than 5 ms late.
    pub late_periods: u64,
    /// Median wall time between period starts, over the last 3000 periods, µs.
    pub period_p50_us: f64,
    /// 99th percentile of the wall time between period starts (last 3000), µs.
    pub period_p99_us: f64,
    /// Longest wall time between period starts (last 3000), µs.
    pub period_max_us: f64,
    /// Median compute time of a period (advancing the session, building and serialising the frame),
    /// over the last 3000, µs.
    pub compute_p50_us: f64,
    /// 99th percentile of a period's compute time (last 3000), µs.
    pub compute_p99_us: f64,
}

/// Recent wall periods and compute times, for percentiles.
#[derive(Clone, Default)]
struct Recent {
    periods_us: Vec<f64>,
    compute_us: Vec<f64>,
    next: usize,
    count: u64,
    late: u64,
}

const RECENT: usize = 3000;

impl Recent {
    fn push(&mut self, period_us: f64, compute_us: f64) {
        if self.periods_us.len() < RECENT {
            self.periods_us.push(period_us);
            self.compute_us.push(compute_us);
        } else {
            self.periods_us[self.next] = period_us;
            self.compute_us[self.next] = compute_us;
        }
        self.next = (self.next + 1) % RECENT;
        self.count += 1;
        if period_us > PERIOD.as_secs_f64() * 1e6 + 5000.0 {
            self.late += 1;
        }
    }

    fn stats(&self) -> TimingStats {
        let pct = |v: &[f64], p: f64| {
            let mut s = v.to_vec();
            s.sort_by(f64::total_cmp);
            s.get(((s.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(0.0)
        };
        TimingStats {
            periods: self.count,
            late_periods: self.late,
            period_p50_us: pct(&self.periods_us, 0.5),
            period_p99_us: pct(&self.periods_us, 0.99),
            period_max_us: pct(&self.periods_us, 1.0),
            compute_p50_us: pct(&self.compute_us, 0.5),
            compute_p99_us: pct(&self.compute_us, 0.99),
        }
    }
}

/// One controlling seat at a time: of the viewers with the token, one drives (the first to
/// connect, or the one that last took over); the others see everything and may take over, which
/// every viewer is told. On a real robot, the seat passing or emptying while the controller runs
/// means damping (see `spawn`).
#[derive(Default)]
pub struct ControlSeat {
    /// (holder, changes of holder so far: claims of the free seat, take-overs, releases).
    state: Mutex<(Option<u64>, u64)>,
    next_viewer: std::sync::atomic::AtomicU64,
}

/// What a claim did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Claim {
    /// The viewer holds the seat (already, or took it free now: `taken_now`).
    Holds {
        /// Whether this claim took the free seat (false: the viewer held it already).
        taken_now: bool,
    },
    /// Another viewer holds it.
    Other(u64),
}

impl ControlSeat {
    /// A fresh id for a connecting viewer.
    pub fn new_viewer(&self) -> u64 {
        self.next_viewer.fetch_add(1, Ordering::SeqCst) + 1
    }

    /// Takes the seat if it is free.
    pub fn claim(&self, viewer: u64) -> Claim {
        let mut s = self.state.lock().expect("seat lock");
        match s.0 {
            Some(holder) if holder == viewer => Claim::Holds { taken_now: false },
            Some(holder) => Claim::Other(holder),
            None => {
                *s = (Some(viewer), s.1 + 1);
                Claim::Holds { taken_now: true }
            }
        }
    }

    /// Takes the seat from whoever holds it; the previous holder.
    pub fn take_over(&self, viewer: u64) -> Option<u64> {
        let mut s = self.state.lock().expect("seat lock");
        let previous = s.0.replace(viewer);
        if previous != Some(viewer) {
            s.1 += 1;
        }
        previous
    }

    /// Frees the seat if `viewer` holds it (it disconnected); whether it did.
    pub fn release(&self, viewer: u64) -> bool {
        let mut s = self.state.lock().expect("seat lock");
        let held = s.0 == Some(viewer);
        if held {
            *s = (None, s.1 + 1);
        }
        held
    }

    /// The viewer that holds the seat now, if any.
    pub fn holder(&self) -> Option<u64> {
        self.state.lock().expect("seat lock").0
    }

    fn holder_and_handovers(&self) -> (Option<u64>, u64) {
        *self.state.lock().expect("seat lock")
    }
}

/// Seconds of the robot's clock kept for a viewer that connects late or reconnects: the history
/// slider's 30 s.
pub const HISTORY_S: f64 = 30.0;
/// One frame of every this many is kept in the history (10 Hz of the 50 Hz stream): 300 frames
/// for 30 s, which the page's plots and slider draw as they draw the live stream.
pub const HISTORY_EVERY: u64 = 5;

/// The recent frames, decimated, oldest first (the JSON text of each, as sent).
#[derive(Default)]
pub struct FrameHistory {
    frames: std::collections::VecDeque<(f32, Arc<str>)>,
}

impl FrameHistory {
    /// Keeps `frame` at `time_s`; a clock that went back (a reset) starts the history afresh, as
    /// the page's own does.
    fn push(&mut self, time_s: f32, frame: Arc<str>) {
        if self.frames.back().is_some_and(|(t, _)| time_s < *t) {
            self.frames.clear();
        }
        self.frames.push_back((time_s, frame));
        while self.frames.front().is_some_and(|(t, _)| f64::from(time_s - *t) > HISTORY_S) {
            self.frames.pop_front();
        }
    }

    /// The frames kept, oldest first (shared texts: taken under the lock in microseconds, the
    /// message built outside it, so the 50 Hz loop never waits for a viewer's backlog).
    pub fn frames(&self) -> Vec<Arc<str>> {
        self.frames.iter().map(|(_, f)| f.clone()).collect()
    }

    /// The `history` message of the frames kept ([`history_message`]).
    pub fn message(&self) -> String {
        history_message(&self.frames())
    }

    /// Frames kept now.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether none is kept.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The `history` message: `{"type":"history","every":5,"frames":[frame, ...]}`, the frames spliced
/// in as they were serialised (no second serialisation).
pub fn history_message(frames: &[Arc<str>]) -> String {
    let bytes: usize = frames.iter().map(|f| f.len() + 1).sum();
    let mut out = String::with_capacity(bytes + 64);
    out.push_str(&format!("{{\"type\":\"history\",\"every\":{HISTORY_EVERY},\"frames\":["));
    for (k, frame) in frames.iter().enumerate() {
        if k > 0 {
            out.push(',');
        }
        out.push_str(frame);
    }
    out.push_str("]}");
    out
}

/// What the network side holds to talk to the robot thread.
#[derive(Clone)]
pub struct RobotHandle {
    /// Sends commands to the robot thread.
    pub commands: mpsc::Sender<Envelope>,
    /// The latest serialised state frame (JSON).
    pub frames: watch::Receiver<Arc<str>>,
    /// Serialised `event` messages for every viewer (probes, recordings, notices, seat changes).
    pub events: broadcast::Sender<Arc<str>>,
    stats: Arc<Mutex<Recent>>,
    /// The one controlling seat: which token-holding viewer drives now.
    pub seat: Arc<ControlSeat>,
    /// Set when the server stops (Ctrl-C): a real robot goes to damping at the next period.
    pub stopping: Arc<std::sync::atomic::AtomicBool>,
    /// The file names of the recordings this server wrote, oldest first: `/recordings/` serves
    /// these and nothing else.
    recordings: Arc<Mutex<Vec<String>>>,
    /// The last [`HISTORY_S`] of frames, decimated, for viewers that join late or come back.
    pub history: Arc<Mutex<FrameHistory>>,
}

impl RobotHandle {
    /// Percentiles of the loop's recent periods and compute times.
    pub fn timing(&self) -> TimingStats {
        // Copy under the lock (a few µs), sort outside it: the 50 Hz loop takes the same lock to
        // record every period and must not wait for the percentiles.
        let recent = self.stats.lock().expect("stats lock").clone();
        recent.stats()
    }

    /// The file names of the recordings this server wrote and announced, oldest first.
    pub fn saved_recordings(&self) -> Vec<String> {
        self.recordings.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// Starts the thread; it ends when every [`RobotHandle`] (and so every command sender) is gone.
pub fn spawn(mut session: Session) -> (RobotHandle, std::thread::JoinHandle<()>) {
    let (command_tx, command_rx) = mpsc::channel::<Envelope>();
    let first = serde_json::to_string(&session.frame(LoopStats::default())).expect("frames serialise");
    let (frame_tx, frame_rx) = watch::channel::<Arc<str>>(first.into());
    let (event_tx, _) = broadcast::channel::<Arc<str>>(64);
    let stats = Arc::new(Mutex::new(Recent::default()));
    let seat = Arc::new(ControlSeat::default());
    let stopping = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let recordings = Arc::new(Mutex::new(Vec::new()));
    let history = Arc::new(Mutex::new(FrameHistory::default()));
    let handle = RobotHandle {
        recordings: recordings.clone(),
        history: history.clone(),
        commands: command_tx,
        frames: frame_rx,
        events: event_tx.clone(),
        stats: stats.clone(),
        seat: seat.clone(),
        stopping: stopping.clone(),
    };
    let thread = std::thread::Builder::new()
        .name("fame-robot".into())
        .spawn(move || {
            let mut next = Instant::now();
            let mut last_wake = Instant::now();
            let mut seen_handovers = 0u64;
            let mut published = 0u64;
            loop {
                // A real robot runs its controller only while someone can stop it from a browser:
                // checked every period, not only on the last disconnect (a viewer that starts
                // the robot and leaves within one period is caught too).
                let (holder, handovers) = seat.holder_and_handovers();
                if holder.is_none() {
                    session.damp_if_running("no viewer holds the controlling seat");
                }
                // Whoever comes to hold the seat of a running real robot (a take-over, or a free
                // seat claimed) starts it again themselves.
                if handovers != seen_handovers {
                    seen_handovers = handovers;
                    session.damp_if_running("the controlling seat changed hands");
                }
                if stopping.load(Ordering::SeqCst) {
                    session.damp("the server is stopping");
                }
                let wake = Instant::now();
                let period_us = (wake - last_wake).as_secs_f64() * 1e6;
                last_wake = wake;
                // Commands first, so a frame reflects everything that arrived before it.
                loop {
                    match command_rx.try_recv() {
                        Ok(envelope) if seat.holder() != Some(envelope.sender) => {
                            let _ = envelope.reply.send(Err(
                                "the controlling seat changed hands before this command was applied; take over to drive"
                                    .into(),
                            ));
                        }
                        Ok(envelope) => {
                            let reply = session.apply(&envelope.message).map(|(ack, effect)| {
                                match effect {
                                    Effect::StartProbe(request) => {
                                        start_probe(request, session.probe_running.clone(), event_tx.clone())
                                    }
                                    Effect::RecordingStopping(done) => {
                                        announce_recording(done, event_tx.clone(), recordings.clone())
                                    }
                                    Effect::None => {}
                                }
                                ack
                            });
                            // The client may have gone: nothing to do about it.
                            let _ = envelope.reply.send(reply);
                        }
                        Err(mpsc::TryRecvError::Empty) => break,
                        Err(mpsc::TryRecvError::Disconnected) => return,
                    }
                }
                let compute = Instant::now();
                session.advance_wall_period();
                for notice in session.notices.drain(..) {
                    let _ = event_tx.send(event("notice", serde_json::json!({ "message": notice })));
                }
                // After the notice that says why it stopped.
                if let Some(done) = session.capped_recording.take() {
                    announce_recording(done, event_tx.clone(), recordings.clone());
                }
                let frame = session.frame(LoopStats { last_period_us: period_us as f32 });
                let text: Arc<str> = serde_json::to_string(&frame).expect("frames serialise").into();
                if published.is_multiple_of(HISTORY_EVERY) {
                    history.lock().unwrap_or_else(|e| e.into_inner()).push(frame.time_s, text.clone());
                }
                published += 1;
                frame_tx.send_replace(text);
                stats.lock().expect("stats lock").push(period_us, compute.elapsed().as_secs_f64() * 1e6);
                next += PERIOD;
                let now = Instant::now();
                if now > next + PERIOD * 5 {
                    // Far behind (the machine stalled): start afresh rather than racing to catch up.
                    next = now;
                } else if next > now {
                    std::thread::sleep(next - now);
                }
            }
        })
        .expect("spawn the robot thread");
    (handle, thread)
}

/// An `event` message.
pub fn event(kind: &str, body: serde_json::Value) -> Arc<str> {
    let mut object = serde_json::json!({ "type": "event", "event": kind });
    if let (Some(o), serde_json::Value::Object(b)) = (object.as_object_mut(), body) {
        o.extend(b);
    }
    object.to_string().into()
}

/// Runs the directional probe on one worker thread (the other core keeps the live robot in real
/// time), broadcasting progress and the result.
fn start_probe(
    request: ProbeRequest,
    running: Arc<std::sync::atomic::AtomicBool>,
    events: broadcast::Sender<Arc<str>>,
) {
    let events_for_job = events.clone();
    background_job("fame-probe", running, events, "probe_failed", move || {
        let events = events_for_job;
        let hands = match request.hands {
            super::protocol::Hands::Left => ProbeHands::Left,
            super::protocol::Hands::Right => ProbeHands::Right,
            super::protocol::Hands::Both => ProbeHands::Both,
        };
        let total = request.directions;
        let _ = events.send(event("probe_progress", serde_json::json!({ "done": 0, "total": total })));
        let protocol = crate::eval::Protocol::default();
        let result = probes::directional_envelope(
            &request.bundles,
            &request.controller,
            "live",
            Some(&request.upper_body_rad),
            hands,
            request.directions,
            request.max_force_n,
            request.max_force_n / 40.0,
            &protocol,
            1,
            &|done, total| {
                let _ = events.send(event("probe_progress", serde_json::json!({ "done": done, "total": total })));
            },
            Some(&request.cancel),
        );
        let result_event = |points: Vec<probes::EnvelopePoint>, falls_unloaded: bool| {
            event(
                "probe_result",
                serde_json::json!({
                    "controller": request.controller,
                    "hands": request.hands,
                    "hand_points_m": request.hand_points_m,
                    "max_force_n": request.max_force_n,
                    "falls_unloaded": falls_unloaded,
                    "points": points,
                }),
            )
        };
        match result {
            Ok(points) => Ok(result_event(points, false)),
            // Not a failure: the answer is that this pose has no envelope.
            Err(probes::EnvelopeError::FallsUnloaded) => Ok(result_event(Vec::new(), true)),
            Err(probes::EnvelopeError::Cancelled) => Ok(event("probe_cancelled", serde_json::json!({}))),
            Err(e) => Err(e.to_string()),
        }
    });
}

/// Runs `job` on a thread of its own with `running` set, and broadcasts what it returns: its
/// result message, or `failed_event` with the error — also when the job panics or the thread
/// cannot start. `running` is cleared in every case (a panicking job must not leave the slot
/// taken for good).
fn background_job(
    name: &str,
    running: Arc<std::sync::atomic::AtomicBool>,
    events: broadcast::Sender<Arc<str>>,
    failed_event: &'static str,
    job: impl FnOnce() -> Result<Arc<str>, String> + Send + 'static,
) {
    /// Clears the flag when dropped, unwinding included.
    struct Slot(Arc<std::sync::atomic::AtomicBool>);
    impl Drop for Slot {
        fn drop(&mut self) {
            self.0.store(false, Ordering::SeqCst);
        }
    }
    running.store(true, Ordering::SeqCst);
    let slot = Slot(running);
    let thread_events = events.clone();
    let spawned = std::thread::Builder::new().name(name.into()).spawn(move || {
        let _slot = slot;
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(job))
            .unwrap_or_else(|panic| Err(format!("the job panicked: {}", crate::control::panic_message(&*panic))));
        let message = outcome.unwrap_or_else(|e| event(failed_event, serde_json::json!({ "message": e })));
        // The slot is free before viewers hear the outcome, so they may start the next job at once.
        drop(_slot);
        let _ = thread_events.send(message);
    });
    if let Err(e) = spawned {
        // The closure (and the slot inside it) is gone with the failed spawn: the flag is clear.
        let _ = events.send(event(failed_event, serde_json::json!({ "message": format!("cannot start {name}: {e}") })));
    }
}

/// Waits (off the loop) for a stopped recording to be flushed and tells every viewer where it is.
fn announce_recording(
    done: std::sync::mpsc::Receiver<Result<(std::path::PathBuf, u64), String>>,
    events: broadcast::Sender<Arc<str>>,
    saved: Arc<Mutex<Vec<String>>>,
) {
    let _ = std::thread::Builder::new().name("fame-recording".into()).spawn(move || {
        let message = match done.recv() {
            Ok(Ok((path, bytes))) => {
                // The file's name only: where the server keeps it on its disk is not the viewers'.
                let file = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
                saved.lock().unwrap_or_else(|e| e.into_inner()).push(file.clone());
                crate::security_event!(INFO, "recording_saved", file = file.as_str(), bytes, "a recording was saved");
                event(
                    "recording_saved",
                    serde_json::json!({ "file": file, "bytes": bytes, "url": format!("/recordings/{file}") }),
                )
            }
            Ok(Err(e)) => {
                event("recording_failed", serde_json::json!({ "message": super::session::without_paths(&e) }))
            }
            Err(_) => event("recording_failed", serde_json::json!({ "message": "the Rerun thread is gone" })),
        };
        let _ = events.send(message);
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    fn outcome(job: impl FnOnce() -> Result<Arc<str>, String> + Send + 'static) -> (bool, String) {
        let running = Arc::new(AtomicBool::new(false));
        let (events, mut rx) = broadcast::channel(4);
        background_job("fame-test-job", running.clone(), events, "job_failed", job);
        let message = loop {
            match rx.try_recv() {
                Ok(m) => break m,
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
            }
        };
        (running.load(Ordering::SeqCst), message.to_string())
    }

    /// The history keeps 30 s of the clock, starts afresh when the clock goes back, and its
    /// message is valid JSON with the frames in order.
    #[test]
    fn the_history_keeps_thirty_seconds_and_restarts_on_a_reset() {
        let mut h = FrameHistory::default();
        for k in 0..400 {
            let t = k as f32 * 0.1;
            h.push(t, format!("{{\"time_s\":{t}}}").into());
        }
        assert_eq!(h.len(), 301, "30 s at 10 Hz, both ends");
        let message: serde_json::Value = serde_json::from_str(&h.message()).unwrap();
        let frames = message["frames"].as_array().unwrap();
        assert!((frames[0]["time_s"].as_f64().unwrap() - 9.9).abs() < 1e-3, "{}", frames[0]);
        assert!(frames.windows(2).all(|w| w[0]["time_s"].as_f64() < w[1]["time_s"].as_f64()));
        h.push(0.02, "{\"time_s\":0.02}".into());
        assert_eq!(h.len(), 1, "a reset starts afresh");
        assert_eq!(FrameHistory::default().message(), r#"{"type":"history","every":5,"frames":[]}"#);
    }

    /// A job that panics frees its slot and is reported as failed, with the panic's message.
    #[test]
    fn a_panicking_job_frees_its_slot_and_says_why() {
        let (running, message) = outcome(|| panic!("probe worker exploded"));
        assert!(!running, "the slot stayed taken");
        assert!(message.contains("job_failed") && message.contains("probe worker exploded"), "{message}");
        let (running, message) = outcome(|| Err("no such controller".into()));
        assert!(!running && message.contains("no such controller"), "{message}");
        let (running, message) = outcome(|| Ok(event("job_done", serde_json::json!({}))));
        assert!(!running && message.contains("job_done"), "{message}");
    }
}
