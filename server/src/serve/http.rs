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

use super::protocol::{self, MAX_CLIENT_MESSAGE_BYTES};
use super::robot_thread::{Claim, Envelope, RobotHandle};
use super::session::limits;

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
    /// Viewers connected now.
    pub viewers: Arc<std::sync::atomic::AtomicUsize>,
}

/// Holds one of the [`limits::VIEWERS`] seats while a viewer is connected.
struct ViewerSeat(Arc<std::sync::atomic::AtomicUsize>);

impl ViewerSeat {
    fn take(count: &Arc<std::sync::atomic::AtomicUsize>) -> Option<ViewerSeat> {
        use std::sync::atomic::Ordering;
        let previous = count.fetch_add(1, Ordering::SeqCst);
        if previous >= limits::VIEWERS {
            count.fetch_sub(1, Ordering::SeqCst);
            return None;
        }
        Some(ViewerSeat(count.clone()))
    }
}

impl Drop for ViewerSeat {
    fn drop(&mut self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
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

/// Who may reach the server and who may control the robot.
#[derive(Debug)]
pub struct Access {
    /// `?token=` with this value gives control.
    pub token: String,
    /// `host:port` values the `Host` header (and a browser's `Origin`) may name.
    pub hosts: Vec<String>,
}

impl Access {
    fn host_allowed(&self, host: &str) -> bool {
        self.hosts.iter().any(|h| h.eq_ignore_ascii_case(host))
    }

    /// A browser's `Origin` (scheme://host:port) is the server's own.
    fn origin_allowed(&self, origin: &str) -> bool {
        let host = origin.strip_prefix("http://").or_else(|| origin.strip_prefix("https://"));
        host.is_some_and(|h| self.host_allowed(h))
    }

    /// Constant-time comparison with the token: the time taken does not tell how much matched.
    fn grants_control(&self, offered: Option<&str>) -> bool {
        let Some(offered) = offered else { return false };
        let (a, b) = (offered.as_bytes(), self.token.as_bytes());
        let mut diff = u8::from(a.len() != b.len());
        for (i, &x) in b.iter().enumerate() {
            diff |= x ^ a.get(i).copied().unwrap_or(0);
        }
        diff == 0 && !b.is_empty()
    }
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
        return (
            StatusCode::FORBIDDEN,
            format!("host `{host}` is not this server's: add it with `fame serve --allow-host NAME`"),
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
async fn recording(State(s): State<AppState>, Path(file): Path<String>) -> Response {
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
/// the viewer only watches.
async fn websocket(
    State(s): State<AppState>,
    headers: axum::http::HeaderMap,
    axum::extract::Query(query): axum::extract::Query<WebSocketQuery>,
    upgrade: WebSocketUpgrade,
) -> Response {
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        if !s.access.origin_allowed(origin) {
            return (StatusCode::FORBIDDEN, format!("cross-origin WebSocket from `{origin}` refused")).into_response();
        }
    }
    let control = s.access.grants_control(query.token.as_deref());
    let Some(seat) = ViewerSeat::take(&s.viewers) else {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            format!("{} viewers are connected, the most this server takes", limits::VIEWERS),
        )
            .into_response();
    };
    upgrade.max_message_size(MAX_CLIENT_MESSAGE_BYTES * 4).on_upgrade(move |socket| async move {
        // A token viewer holds the controlling seat if it is free; the seat is let go however the
        // connection ends (a panic included).
        let id = s.robot.seat.new_viewer();
        let _holding = control.then(|| {
            if s.robot.seat.claim(id) == (Claim::Holds { taken_now: true }) {
                let _ = s.robot.events.send(seat_event(Some(id), None));
            }
            HeldSeat { seat: s.robot.seat.clone(), viewer: id, events: s.robot.events.clone() }
        });
        viewer(socket, s, control, id).await;
        drop(seat);
    })
}

/// A token viewer's claim on the controlling seat, let go when its connection ends.
struct HeldSeat {
    seat: Arc<super::robot_thread::ControlSeat>,
    viewer: u64,
    events: tokio::sync::broadcast::Sender<Arc<str>>,
}

impl Drop for HeldSeat {
    fn drop(&mut self) {
        if self.seat.release(self.viewer) {
            let _ = self.events.send(seat_event(None, Some(self.viewer)));
        }
    }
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
}

/// How long one frame may wait to be taken by a viewer before the viewer is dropped.
const STALLED_VIEWER: std::time::Duration = std::time::Duration::from_secs(10);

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
async fn viewer(socket: WebSocket, state: AppState, control: bool, id: u64) {
    let (mut sink, mut stream) = socket.split();
    let (reply_tx, mut reply_rx) = mpsc::channel::<Outgoing>(REPLY_QUEUE);
    let mut frames = state.robot.frames.clone();
    let mut events = state.robot.events.subscribe();
    let hello = state.hello.clone();
    let seat_holder = state.robot.seat.holder();
    let writer = async move {
        if sink.send(Message::Text(hello.to_string().into())).await.is_err() {
            return;
        }
        let access = serde_json::json!({
            "type": "access",
            "control": control,
            "viewer": id,
            "holder": seat_holder,
            "why": if control { "this viewer may control the robot (one at a time)" } else { READ_ONLY },
        });
        if sink.send(Message::Text(access.to_string().into())).await.is_err() {
            return;
        }
        loop {
            let text: String = tokio::select! {
                // Replies first: a reader that ended leaves its last replies and the close here.
                biased;
                reply = reply_rx.recv() => match reply {
                    Some(Outgoing::Text(text)) => text,
                    Some(Outgoing::Close(code, reason)) => {
                        let frame = axum::extract::ws::CloseFrame { code, reason: reason.into() };
                        let _ = sink.send(Message::Close(Some(frame))).await;
                        return;
                    }
                    None => return,
                },
                changed = frames.changed() => {
                    if changed.is_err() { return; }
                    frames.borrow_and_update().to_string()
                }
                event = events.recv() => match event {
                    Ok(text) => text.to_string(),
                    // A viewer too slow for the event stream misses events, not the connection.
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(_) => return,
                },
            };
            // A viewer that has taken nothing for STALLED_VIEWER (it stopped reading, or its
            // network died without a FIN) is let go: it would hold a seat and a task for good.
            match tokio::time::timeout(STALLED_VIEWER, sink.send(Message::Text(text.into()))).await {
                Ok(Ok(())) => {}
                _ => return,
            }
        }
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
                Ok(Message::Close(_)) => break,
                Ok(_) => continue,
                // Invalid UTF-8, a message over the size limit, a broken frame: say why, then close.
                Err(e) => {
                    let (code, reason) = close_for(&e);
                    let _ = reply_tx.send(Outgoing::Close(code, reason)).await;
                    break;
                }
            };
            if !rate.allow() {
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
                        let _ = state.robot.events.send(seat_event(Some(id), previous));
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
                        Claim::Holds { taken_now: true } => {
                            let _ = state.robot.events.send(seat_event(Some(id), None));
                        }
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
            if tokio::time::timeout(std::time::Duration::from_secs(2), &mut writer).await.is_err() {
                writer.abort();
            }
        }
        _ = &mut writer => {}
    }
}
