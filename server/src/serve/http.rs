//! HTTP side: the embedded UI, the WebSocket, the model description, timing stats and (with
//! `--meshes`) Unitree's mesh files.

use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use futures_util::{SinkExt, StreamExt};
use tokio::sync::{mpsc, oneshot};

use super::access::Access;
use super::listener::Connection;
use super::protocol::{self, MAX_CLIENT_MESSAGE_BYTES};
use super::robot_thread::{Claim, Envelope, RobotHandle};
use super::session::limits;
use super::viewers::{Refusal, Viewers};
use crate::security_event;

/// What every HTTP handler and WebSocket connection shares.
#[derive(Clone)]
pub struct AppState {
    /// The robot thread's handle: commands in, frames and events out.
    pub robot: RobotHandle,
    /// The `hello` message: model, joints, presets, controllers, limits.
    pub hello: Arc<str>,
    /// Unitree's mesh folder served under `/meshes/` (none: `--meshes` not given).
    pub mesh_dir: Option<PathBuf>,
    /// Folder of the record button's `.rrd` files, served under `/recordings/`.
    pub recordings_dir: PathBuf,
    /// The control token and the host names requests may use.
    pub access: Arc<Access>,
    /// The viewer seats.
    pub viewers: Arc<Viewers>,
    /// Whether the robot is a real one (its drivers get the short dead-connection limit).
    pub real_robot: bool,
}

/// A token bucket: `MESSAGES_PER_S` sustained, `MESSAGE_BURST` at once.
struct RateLimit {
    tokens: f64,
    last: std::time::Instant,
}

impl RateLimit {
    fn new() -> RateLimit {
        RateLimit { tokens: limits::MESSAGE_BURST, last: std::time::Instant::now() }
    }

    fn allow(&mut self) -> bool {
        let now = std::time::Instant::now();
        let refill = (now - self.last).as_secs_f64() * limits::MESSAGES_PER_S;
        self.tokens = (self.tokens + refill).min(limits::MESSAGE_BURST);
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// The peer's address, as the accept loop recorded it (none: a router served without it, in a
/// unit test).
fn peer_of(request_extensions: &axum::http::Extensions) -> Option<std::net::SocketAddr> {
    request_extensions.get::<Connection>().map(|c| c.peer)
}

/// The peer's IP address for the log ("?" when unknown).
fn ip_text(peer: Option<std::net::SocketAddr>) -> String {
    peer.map_or_else(|| "?".to_string(), |p| p.ip().to_string())
}

/// Refuses every request whose `Host` is not the server's (a DNS-rebinding page would name its
/// own domain).
async fn check_host(
    State(s): State<AppState>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let host = request.headers().get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("");
    if !s.access.host_allowed(host) {
        let peer = ip_text(peer_of(request.extensions()));
        let shown: String = host.chars().take(80).collect();
        security_event!(WARN, "host_refused", peer, host = shown.as_str(), "a request for another host name refused");
        return (
            StatusCode::FORBIDDEN,
            format!("host `{shown}` is not this server's: add it with `fame serve --allow-host NAME`"),
        )
            .into_response();
    }
    next.run(request).await
}

/// The server's routes (`/ws`, `/api/hello`, `/api/stats`, `/meshes/`, `/recordings/`, the embedded
/// UI), behind the `Host` check.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/ws", get(websocket))
        .route("/api/hello", get(|State(s): State<AppState>| async move { json(s.hello.to_string()) }))
        .route(
            "/api/stats",
            get(|State(s): State<AppState>| async move { json(serde_json::to_string(&s.robot.timing()).unwrap()) }),
        )
        .route("/meshes/{file}", get(mesh))
        .route("/recordings/{file}", get(recording))
        .fallback(get(static_file))
        .layer(axum::middleware::from_fn_with_state(state.clone(), check_host))
        .with_state(state)
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}

async fn static_file(uri: axum::http::Uri) -> Response {
    let path = match uri.path() {
        "/" => "/index.html",
        p => p,
    };
    match super::assets::find(path) {
        Some((mime, bytes)) => ([(header::CONTENT_TYPE, mime)], bytes).into_response(),
        None => (StatusCode::NOT_FOUND, format!("no such file: {path}")).into_response(),
    }
}

/// A mesh file, gzip-compressed for browsers that take it (each file compressed once, then
/// kept), with a day of caching: the meshes do not change while the server runs.
async fn mesh(State(s): State<AppState>, Path(file): Path<String>, headers: axum::http::HeaderMap) -> Response {
    let Some(dir) = s.mesh_dir else {
        return (StatusCode::NOT_FOUND, "the server was started without --meshes").into_response();
    };
    let gzip = headers
        .get(header::ACCEPT_ENCODING)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|e| e.trim().starts_with("gzip")));
    let cache = [(header::CACHE_CONTROL, "public, max-age=86400"), (header::VARY, "Accept-Encoding")];
    if !gzip {
        let mut response = send_file(&dir, &file, "model/stl").await;
        if response.status().is_success() {
            for (name, value) in cache {
                response.headers_mut().insert(name, value.parse().expect("a valid header"));
            }
        }
        return response;
    }
    if !plain_name(&file) {
        return (StatusCode::BAD_REQUEST, "bad file name").into_response();
    }
    static COMPRESSED: std::sync::Mutex<Option<std::collections::HashMap<String, axum::body::Bytes>>> =
        std::sync::Mutex::new(None);
    let cached = COMPRESSED.lock().expect("mesh cache").get_or_insert_default().get(&file).cloned();
    let body = match cached {
        Some(body) => body,
        None => {
            let path = dir.join(&file);
            let compressed = tokio::task::spawn_blocking(move || -> std::io::Result<Vec<u8>> {
                use std::io::Write;
                let raw = std::fs::read(path)?;
                let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
                encoder.write_all(&raw)?;
                encoder.finish()
            })
            .await;
            match compressed {
                Ok(Ok(bytes)) => {
                    let body = axum::body::Bytes::from(bytes);
                    COMPRESSED.lock().expect("mesh cache").get_or_insert_default().insert(file.clone(), body.clone());
                    body
                }
                _ => return (StatusCode::NOT_FOUND, format!("no file {file}")).into_response(),
            }
        }
    };
    let mut response =
        ([(header::CONTENT_TYPE, "model/stl"), (header::CONTENT_ENCODING, "gzip")], body).into_response();
    for (name, value) in cache {
        response.headers_mut().insert(name, value.parse().expect("a valid header"));
    }
    response
}

/// A plain file name: nothing outside the folder can be named.
fn plain_name(file: &str) -> bool {
    !file.is_empty() && !file.starts_with('.') && file.chars().all(|c| c.is_ascii_alphanumeric() || "._-".contains(c))
}

/// A recording made with the record button, as a download.
/// Only the files this server wrote and announced (`recording_saved`), by name from its own
/// list: anything else in the folder (notes, other runs, a home folder given as `--recordings`)
/// is not served.
async fn recording(State(s): State<AppState>, Path(file): Path<String>) -> Response {
    if !s.robot.saved_recordings().contains(&file) {
        return (StatusCode::NOT_FOUND, format!("no recording {file} of this server")).into_response();
    }
    send_file(&s.recordings_dir, &file, "application/octet-stream").await
}

/// A file directly inside `dir`; plain names only, so nothing outside the folder can be read.
async fn send_file(dir: &std::path::Path, file: &str, mime: &'static str) -> Response {
    if !plain_name(file) {
        return (StatusCode::BAD_REQUEST, "bad file name").into_response();
    }
    match tokio::fs::read(dir.join(file)).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, mime)], bytes).into_response(),
        Err(_) => (StatusCode::NOT_FOUND, format!("no file {file}")).into_response(),
    }
}

#[derive(serde::Deserialize)]
struct WebSocketQuery {
    token: Option<String>,
}

/// The WebSocket: a browser from another origin is refused (cross-site WebSocket hijacking: any
/// page the user visits could otherwise open it); with the token the viewer controls, without it
/// the viewer only watches. A peer that offered too many wrong tokens is refused for a while
/// (before its token is compared); a full server keeps seats for token holders
/// ([`Viewers`]).
async fn websocket(
    State(s): State<AppState>,
    headers: axum::http::HeaderMap,
    axum::extract::Query(query): axum::extract::Query<WebSocketQuery>,
    connection: Option<axum::Extension<Connection>>,
    upgrade: WebSocketUpgrade,
) -> Response {
    let peer = connection.as_ref().map(|c| c.peer);
    let ip = ip_text(peer);
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        if !s.access.origin_allowed(origin) {
            let shown: String = origin.chars().take(80).collect();
            security_event!(
                WARN,
                "origin_refused",
                peer = ip.as_str(),
                origin = shown.as_str(),
                "cross-origin WebSocket refused"
            );
            return (StatusCode::FORBIDDEN, format!("cross-origin WebSocket from `{shown}` refused")).into_response();
        }
    }
    let now = std::time::Instant::now();
    let throttled = match (query.token.is_some(), peer) {
        (true, Some(peer)) => s.access.guesses.check(peer.ip(), now).err(),
        _ => None,
    };
    if let Some(wait) = throttled {
        let retry = format!("{}", wait.as_secs_f64().ceil() as u64);
        security_event!(
            WARN,
            "token_throttled",
            peer = ip.as_str(),
            retry_after_s = retry.as_str(),
            "wrong tokens from this address: refused for a while"
        );
        return (
            StatusCode::TOO_MANY_REQUESTS,
            [(header::RETRY_AFTER, retry.clone())],
            format!("too many wrong tokens from this address: try again in {retry} s"),
        )
            .into_response();
    }
    let control = s.access.grants_control(query.token.as_deref());
    if query.token.is_some() && !control {
        if let Some(peer) = peer {
            s.access.guesses.failed(peer.ip(), now);
        }
        security_event!(WARN, "token_refused", peer = ip.as_str(), "a wrong control token: seated read-only");
    }
    let seat = match s.viewers.take(control) {
        Ok(seat) => seat,
        Err(refusal) => {
            let why = match refusal {
                Refusal::TokenlessFull => format!(
                    "{} viewers without the control token are connected, the most this server takes (the other seats are kept for drivers)",
                    limits::TOKENLESS_VIEWERS
                ),
                Refusal::Full => format!("{} viewers are connected, the most this server takes", limits::VIEWERS),
            };
            security_event!(
                WARN,
                "viewer_cap",
                peer = ip.as_str(),
                control,
                why = why.as_str(),
                "a viewer refused: the server is full"
            );
            return (StatusCode::SERVICE_UNAVAILABLE, why).into_response();
        }
    };
    if seat.took_from_tokenless {
        security_event!(WARN, "viewer_evicted", peer = ip.as_str(), "a tokenless viewer closed to seat a token holder");
    }
    let (token_viewers, tokenless_viewers) = s.viewers.count();
    security_event!(
        INFO,
        "viewer_joined",
        peer = ip.as_str(),
        control,
        token_viewers,
        tokenless_viewers,
        "a viewer connected"
    );
    upgrade.max_frame_size(MAX_CLIENT_MESSAGE_BYTES * 4).max_message_size(MAX_CLIENT_MESSAGE_BYTES * 4).on_upgrade(
        move |socket| async move {
            // The connection stays counted by the accept loop while the WebSocket lives.
            let dead_after = viewer_dead_after(control, s.real_robot);
            if let Some(c) = &connection {
                c.set_dead_after(dead_after);
                c.set_send_buffer(VIEWER_SEND_BUFFER_BYTES);
            }
            let _connection = connection;
            // A token viewer holds the controlling seat if it is free; the seat is let go however
            // the connection ends (a panic included).
            let id = s.robot.seat.new_viewer();
            let _holding = control.then(|| {
                if s.robot.seat.claim(id) == (Claim::Holds { taken_now: true }) {
                    seat_taken(&s.robot.events, Some(id), None, &ip);
                }
                HeldSeat { seat: s.robot.seat.clone(), viewer: id, events: s.robot.events.clone(), peer: ip.clone() }
            });
            let mut seat = seat;
            let why = viewer(socket, s, control, id, seat.eviction(), ip.clone(), dead_after).await;
            security_event!(INFO, "viewer_left", peer = ip.as_str(), viewer = id, why, "a viewer disconnected");
            drop(seat);
        },
    )
}

/// The `history` message of what `history` holds now: the frames taken under its lock, the
/// message built after the lock is let go.
fn backlog_of(history: &std::sync::Mutex<super::robot_thread::FrameHistory>) -> String {
    let frames = history.lock().unwrap_or_else(|e| e.into_inner()).frames();
    super::robot_thread::history_message(&frames)
}

/// A token viewer's claim on the controlling seat, let go when its connection ends.
struct HeldSeat {
    seat: Arc<super::robot_thread::ControlSeat>,
    viewer: u64,
    events: tokio::sync::broadcast::Sender<Arc<str>>,
    peer: String,
}

impl Drop for HeldSeat {
    fn drop(&mut self) {
        if self.seat.release(self.viewer) {
            seat_taken(&self.events, None, Some(self.viewer), &self.peer);
        }
    }
}

/// Tells every viewer, and the log, that the controlling seat changed hands.
fn seat_taken(
    events: &tokio::sync::broadcast::Sender<Arc<str>>,
    holder: Option<u64>,
    previous: Option<u64>,
    peer: &str,
) {
    let _ = events.send(seat_event(holder, previous));
    security_event!(INFO, "seat_changed", peer, holder, previous, "the controlling seat changed hands");
}

/// The `control` event every viewer gets when the seat changes hands.
fn seat_event(holder: Option<u64>, previous: Option<u64>) -> Arc<str> {
    super::robot_thread::event("control", serde_json::json!({ "holder": holder, "previous": previous }))
}

/// What a token viewer that does not hold the seat is told.
fn not_holding(holder: u64) -> String {
    format!(
        "viewer {holder} controls the robot now; send {{\"type\":\"take_over\"}} (the UI's Take over button) to take control"
    )
}

/// Why a viewer without the token cannot change anything, and how to get control.
const READ_ONLY: &str = "this viewer is read-only: open the control URL that `fame serve` printed \
                         (it ends in ?token=...) to drive the robot";

/// What the reader hands the writer: a reply, or the close frame that ends the connection.
enum Outgoing {
    Text(String),
    Close(u16, String),
    /// Answer the client's own close frame.
    CloseEcho,
}

/// How long a viewer may take no data before it is dropped as dead: a page in a background tab, a
/// busy laptop or a frozen tab (measured in Chromium: a page frozen for 10 s resumes on the same
/// connection, tests/ui_e2e.rs) skips frames meanwhile and is sent the history it missed when it
/// reads again.
pub const VIEWER_DEAD_AFTER: std::time::Duration = std::time::Duration::from_secs(30);

/// The kernel's send buffer for a viewer: about half a second of frames (a frame is ~4.4 kB, 50
/// a second; Linux keeps twice this). A page that cannot keep up sees the newest frames a little
/// late instead of ever older ones many seconds late.
const VIEWER_SEND_BUFFER_BYTES: usize = 64 * 1024;

/// A viewer's dead-connection limit: a driver of a real robot must be seen gone within 3 s (its
/// seat empties and the robot is damped); everyone else is kept through a background tab's pause.
pub fn viewer_dead_after(control: bool, real_robot: bool) -> std::time::Duration {
    if control && real_robot { super::listener::DEAD_AFTER_DRIVING } else { VIEWER_DEAD_AFTER }
}

/// The longest a frame may wait to be taken by a driver of a real robot before it is dropped
/// (the TCP limit of 3 s is the first net; this the second).
const STALLED_DRIVER: std::time::Duration = std::time::Duration::from_secs(10);

/// A send that waited this long means the viewer stopped reading for a while: it is sent the
/// history it missed next ...
const RESUMED_AFTER: std::time::Duration = std::time::Duration::from_secs(1);
/// ... but not more often than this: a viewer that is merely slow would otherwise be sent the
/// whole backlog again and again.
const HISTORY_RESENT_EVERY: std::time::Duration = std::time::Duration::from_secs(5);

/// Replies a connection may have queued: a client that sends without reading its replies stops
/// being read once they are full (TCP pushes back on it) instead of growing the server's memory.
const REPLY_QUEUE: usize = 64;

/// The close code and reason for a message the WebSocket layer refused (RFC 6455, 7.4.1). The
/// layer's errors are matched by their text: axum does not expose tungstenite's error type.
fn close_for(error: &axum::Error) -> (u16, String) {
    use axum::extract::ws::close_code;
    let text = error.to_string();
    let code = if text.contains("Space limit exceeded") {
        close_code::SIZE
    } else if text.contains("UTF-8") {
        close_code::INVALID
    } else {
        close_code::PROTOCOL
    };
    (code, text.chars().take(120).collect())
}

/// One browser: a writer that forwards frames, events and replies, and a reader that turns
/// messages into commands. When the reader ends, the writer sends what was queued (a close frame
/// with its reason among it) and ends; when the writer ends, so does the reader.
///
/// Returns why the connection ended, for the log.
async fn viewer(
    socket: WebSocket,
    state: AppState,
    control: bool,
    id: u64,
    mut evicted: oneshot::Receiver<()>,
    peer: String,
    dead_after: std::time::Duration,
) -> &'static str {
    let stall_limit = dead_after.max(STALLED_DRIVER);
    let (mut sink, mut stream) = socket.split();
    let (reply_tx, mut reply_rx) = mpsc::channel::<Outgoing>(REPLY_QUEUE);
    let mut frames = state.robot.frames.clone();
    let mut events = state.robot.events.subscribe();
    let hello = state.hello.clone();
    let history = state.robot.history.clone();
    let seat_holder = state.robot.seat.holder();
    let writer = async move {
        let why = async {
            if sink.send(Message::Text(hello.to_string().into())).await.is_err() {
                return "the connection failed";
            }
            let access = serde_json::json!({
                "type": "access",
                "control": control,
                "viewer": id,
                "holder": seat_holder,
                "why": if control { "this viewer may control the robot (one at a time)" } else { READ_ONLY },
            });
            if sink.send(Message::Text(access.to_string().into())).await.is_err() {
                return "the connection failed";
            }
            // What happened before this viewer looked: the last 30 s, decimated, in one message.
            let backlog = backlog_of(&history);
            if sink.send(Message::Text(backlog.into())).await.is_err() {
                return "the connection failed";
            }
            let mut resend_history = false;
            let mut history_sent = std::time::Instant::now();
            loop {
                if std::mem::take(&mut resend_history) && history_sent.elapsed() >= HISTORY_RESENT_EVERY {
                    history_sent = std::time::Instant::now();
                    let backlog = backlog_of(&history);
                    match tokio::time::timeout(stall_limit, sink.send(Message::Text(backlog.into()))).await {
                        Ok(Ok(())) => {}
                        Ok(Err(_)) => return "the connection failed",
                        Err(_) => return "stalled: it took no data for its dead-connection limit",
                    }
                }
                let text: String = tokio::select! {
                    // Replies first: a reader that ended leaves its last replies and the close here.
                    biased;
                    reply = reply_rx.recv() => match reply {
                        Some(Outgoing::Text(text)) => text,
                        Some(Outgoing::Close(code, reason)) => {
                            let frame = axum::extract::ws::CloseFrame { code, reason: reason.into() };
                            let _ = tokio::time::timeout(stall_limit, sink.send(Message::Close(Some(frame)))).await;
                            return "closed by the server (a broken message)";
                        }
                        // The client sent a close frame: the WebSocket layer has queued the echo of
                        // its code (RFC 6455, 5.5.1); flushing the sink sends it.
                        Some(Outgoing::CloseEcho) => {
                            let _ = tokio::time::timeout(stall_limit, sink.close()).await;
                            return "closed by the viewer";
                        }
                        None => return "closed by the viewer",
                    },
                    Ok(()) = &mut evicted => {
                        let frame = axum::extract::ws::CloseFrame {
                            code: axum::extract::ws::close_code::AGAIN,
                            reason: "the server is full and a viewer with the control token needed this seat".into(),
                        };
                        let _ = tokio::time::timeout(stall_limit, sink.send(Message::Close(Some(frame)))).await;
                        return "its seat was given to a token holder";
                    }
                    changed = frames.changed() => {
                        if changed.is_err() { return "the server is stopping"; }
                        frames.borrow_and_update().to_string()
                    }
                    event = events.recv() => match event {
                        Ok(text) => text.to_string(),
                        // A viewer too slow for the event stream misses events, not the connection.
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                        Err(_) => return "the server is stopping",
                    },
                };
                // A viewer that has taken nothing for its limit (it stopped reading, or its network
                // died without a FIN) is let go: it would hold a seat and a task for good. Meanwhile
                // it holds one frame here (the watch channel skips the rest): memory stays bounded.
                let sent_at = std::time::Instant::now();
                match tokio::time::timeout(stall_limit, sink.send(Message::Text(text.into()))).await {
                    Ok(Ok(())) => resend_history = sent_at.elapsed() >= RESUMED_AFTER,
                    Ok(Err(_)) => return "the connection failed",
                    Err(_) => return "stalled: it took no data for its dead-connection limit",
                }
            }
        }
        .await;
        // However it ended, a close frame the WebSocket layer has queued (the echo of the
        // viewer's own close, RFC 6455 5.5.1) goes out before the connection is dropped.
        let _ = tokio::time::timeout(std::time::Duration::from_secs(1), sink.close()).await;
        why
    };
    let commands = state.robot.commands.clone();
    let reader = async move {
        let mut rate = RateLimit::new();
        while let Some(message) = stream.next().await {
            let text = match message {
                Ok(Message::Text(text)) => text,
                Ok(Message::Binary(_)) => {
                    let why = protocol::error_message(&None, "binary messages are not understood; send JSON text");
                    if reply_tx.send(Outgoing::Text(why)).await.is_err() {
                        break;
                    }
                    continue;
                }
                Ok(Message::Close(_)) => {
                    let _ = reply_tx.send(Outgoing::CloseEcho).await;
                    break;
                }
                Ok(_) => continue,
                // Invalid UTF-8, a message over the size limit, a broken frame: say why, then close.
                Err(e) => {
                    let (code, reason) = close_for(&e);
                    let _ = reply_tx.send(Outgoing::Close(code, reason)).await;
                    break;
                }
            };
            if !rate.allow() {
                security_event!(
                    WARN,
                    "message_rate_limited",
                    peer = peer.as_str(),
                    viewer = id,
                    "a connection sends over its message rate"
                );
                let why =
                    format!("over {} messages/s from this connection: this one was dropped", limits::MESSAGES_PER_S);
                if reply_tx.send(Outgoing::Text(protocol::error_message(&None, &why))).await.is_err() {
                    break;
                }
                continue;
            }
            let seat = &state.robot.seat;
            let reply = match protocol::parse(text.as_str()) {
                Err((id, why)) => protocol::error_message(&id, &why),
                Ok(request) if !control => protocol::error_message(&request.id, READ_ONLY),
                Ok(request) if request.message == protocol::ClientMessage::TakeOver {} => {
                    let previous = seat.take_over(id);
                    if previous != Some(id) {
                        seat_taken(&state.robot.events, Some(id), previous, &peer);
                    }
                    protocol::ack_message(&request.id, &protocol::Ack { warnings: Vec::new(), seq: 0 })
                }
                Ok(request) => {
                    match seat.claim(id) {
                        Claim::Other(holder) => {
                            let why = protocol::error_message(&request.id, &not_holding(holder));
                            if reply_tx.send(Outgoing::Text(why)).await.is_err() {
                                break;
                            }
                            continue;
                        }
                        // Every viewer learns that the free seat was taken.
                        Claim::Holds { taken_now: true } => seat_taken(&state.robot.events, Some(id), None, &peer),
                        Claim::Holds { taken_now: false } => {}
                    }
                    let (tx, rx) = oneshot::channel();
                    if commands.send(Envelope { message: request.message, reply: tx, sender: id }).is_err() {
                        break;
                    }
                    match rx.await {
                        Ok(Ok(ack)) => protocol::ack_message(&request.id, &ack),
                        Ok(Err(why)) => protocol::error_message(&request.id, &why),
                        Err(_) => break,
                    }
                }
            };
            if reply_tx.send(Outgoing::Text(reply)).await.is_err() {
                break;
            }
        }
    };
    let mut writer = tokio::spawn(writer);
    tokio::select! {
        _ = reader => {
            // The reader dropped its sender: the writer drains the queue and ends (bounded, in
            // case the client has stopped reading).
            match tokio::time::timeout(std::time::Duration::from_secs(2), &mut writer).await {
                Ok(Ok(why)) => why,
                Ok(Err(_)) => "the connection's writer failed",
                Err(_) => {
                    writer.abort();
                    "closed by the viewer (its last replies not taken)"
                }
            }
        }
        why = &mut writer => why.unwrap_or("the connection's writer failed"),
    }
}
