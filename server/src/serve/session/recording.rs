//! The record button's recording lifecycle: a `.rrd` file started and stopped by the operator,
//! the logger's answer to its start, and the caps at which it stops by itself.

use super::{Effect, Session};

impl Session {
    /// Starts writing this session to a new `.rrd` file in the recordings folder (`record` on).
    pub(super) fn start_recording(&mut self) -> Result<(), String> {
        let logger = self.logger.as_ref().ok_or("this server has no Rerun logger")?;
        if let Some(path) = &self.recording {
            let file = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
            return Err(format!("already recording to {file}"));
        }
        // The folder and the file are made here, before the reply: a recording that cannot
        // start is an error to the click, not an ack followed by a notice. The reply names the
        // file only, never where the server keeps it.
        std::fs::create_dir_all(&self.recordings).map_err(|e| format!("cannot create the recordings folder: {e}"))?;
        let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
        let name = format!("session-{stamp}.rrd");
        let path = self.recordings.join(&name);
        std::fs::File::create(&path).map_err(|e| format!("cannot write {name} in the recordings folder: {e}"))?;
        crate::security_event!(INFO, "recording_started", file = name.as_str(), "a recording started");
        self.recording_starting = Some(logger.start_file(path.clone()));
        self.log_forces();
        self.recording = Some(path);
        self.recording_since = Some(std::time::Instant::now());
        Ok(())
    }

    /// Stops the recording (`record` off): the logger flushes the file and reports on the
    /// returned effect's channel.
    pub(super) fn stop_recording(&mut self) -> Result<Effect, String> {
        let logger = self.logger.as_ref().ok_or("this server has no Rerun logger")?;
        if self.recording.take().is_none() {
            return Err("not recording".into());
        }
        self.recording_since = None;
        Ok(Effect::RecordingStopping(logger.stop_file()))
    }

    /// The logger's answer to the record button, when it has come: a file that could not be
    /// opened ends the recording and every viewer is told why.
    pub(super) fn check_recording_started(&mut self) {
        let Some(answer) = &self.recording_starting else { return };
        let failed = match answer.try_recv() {
            Err(std::sync::mpsc::TryRecvError::Empty) => return,
            Ok(Ok(())) => None,
            Ok(Err(why)) => Some(why),
            Err(std::sync::mpsc::TryRecvError::Disconnected) => Some("the Rerun thread is gone".to_string()),
        };
        self.recording_starting = None;
        if let Some(why) = failed {
            self.recording = None;
            self.recording_since = None;
            self.notices.push(format!("the recording could not start: {}", super::without_paths(&why)));
        }
    }

    /// Stops the recording once it has run or grown past its cap (default
    /// [`limits::RECORDING_S`](super::limits::RECORDING_S),
    /// [`limits::RECORDING_BYTES`](super::limits::RECORDING_BYTES)); every viewer is told, and
    /// the file is announced once flushed.
    pub(super) fn cap_recording(&mut self) {
        let (Some(path), Some(since), Some(logger)) = (&self.recording, self.recording_since, &self.logger) else {
            return;
        };
        let (cap_s, cap_bytes) = self.recording_cap;
        let elapsed_s = since.elapsed().as_secs_f64();
        // One stat a tick: a few µs.
        let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
        if elapsed_s < cap_s && bytes < cap_bytes {
            return;
        }
        let why = if elapsed_s >= cap_s {
            format!("the recording stopped at its time cap ({cap_s:.0} s)")
        } else {
            format!("the recording stopped at its size cap ({} MB)", cap_bytes / 1_000_000)
        };
        self.capped_recording = Some(logger.stop_file());
        self.recording = None;
        self.recording_since = None;
        self.notices.push(why);
    }
}
