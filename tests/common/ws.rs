//! A browser stand-in for tests: a WebSocket client of `fame serve` (tokio-tungstenite).
#![allow(dead_code)]

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

type Socket = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A browser stand-in: sends commands, reads replies and frames.
pub struct Client {
    pub socket: Socket,
    pub hello: Value,
    next_id: u64,
    pub latest: Option<Value>,
}

impl Client {
    /// A controlling viewer (with the server's token).
    pub async fn connect(server: &fame::serve::Server) -> Client {
        Client::connect_url(&format!("ws://{}/ws?token={}", server.addr, server.token), true).await
    }

    /// A viewer without the token: it watches only.
    pub async fn connect_read_only(server: &fame::serve::Server) -> Client {
        Client::connect_url(&format!("ws://{}/ws", server.addr), false).await
    }

    /// Reads the hello and the access message, which must grant `control` or not.
    pub async fn connect_url(url: &str, control: bool) -> Client {
        let (mut socket, _) = tokio_tungstenite::connect_async(url).await.expect("connect");
        let mut texts = Vec::new();
        while texts.len() < 2 {
            match socket.next().await {
                Some(Ok(Message::Text(t))) => texts.push(serde_json::from_str::<Value>(&t).unwrap()),
                other => panic!("expected a text message, got {other:?}"),
            }
        }
        let access = texts.pop().unwrap();
        let hello = texts.pop().unwrap();
        assert_eq!(hello["type"], "hello");
        assert_eq!(access["type"], "access");
        assert_eq!(access["control"], control, "{access}");
        Client { socket, hello, next_id: 1, latest: None }
    }

    pub async fn next_message(&mut self) -> Value {
        loop {
            let m = tokio::time::timeout(Duration::from_secs(5), self.socket.next())
                .await
                .expect("a message within 5 s")
                .expect("open")
                .expect("no error");
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "state" {
                    self.latest = Some(v.clone());
                }
                return v;
            }
        }
    }

    pub async fn send_raw(&mut self, text: &str) {
        self.socket.send(Message::Text(text.into())).await.unwrap();
    }

    /// Sends `message` with a fresh id; returns the reply (ack or error).
    pub async fn request(&mut self, mut message: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        message["id"] = json!(id);
        self.send_raw(&message.to_string()).await;
        loop {
            let v = self.next_message().await;
            if (v["type"] == "ack" || v["type"] == "error") && v["id"] == json!(id) {
                return v;
            }
        }
    }

    pub async fn ok(&mut self, message: Value) -> Value {
        let reply = self.request(message.clone()).await;
        assert_eq!(reply["type"], "ack", "{message} -> {reply}");
        reply
    }

    /// The next reply to a raw (possibly malformed) text.
    pub async fn raw_reply(&mut self, text: &str) -> Value {
        self.send_raw(text).await;
        loop {
            let v = self.next_message().await;
            if v["type"] == "ack" || v["type"] == "error" {
                return v;
            }
        }
    }

    /// The first state frame that satisfies `until`, within `timeout`.
    pub async fn frame_where(&mut self, timeout: Duration, until: impl Fn(&Value) -> bool) -> Value {
        let end = Instant::now() + timeout;
        loop {
            assert!(Instant::now() < end, "no frame satisfied the condition in {timeout:?}; last: {:?}", self.latest);
            let v = self.next_message().await;
            if v["type"] == "state" && until(&v) {
                return v;
            }
        }
    }

    /// Sends `message`, expects an ack, and returns the first frame that reflects it.
    pub async fn apply(&mut self, message: Value) -> Value {
        let seq = self.ok(message).await["seq"].as_u64().unwrap();
        self.frame_where(Duration::from_secs(2), |s| s["command_seq"].as_u64().unwrap() >= seq).await
    }

    /// Reads the stream for `wall` and returns the last frame (the freshest, not a queued one).
    pub async fn frame_after(&mut self, wall: Duration) -> Value {
        let end = Instant::now() + wall;
        while Instant::now() < end {
            self.next_message().await;
        }
        self.latest.clone().expect("frames arrived")
    }

    pub async fn frame(&mut self) -> Value {
        self.frame_where(Duration::from_secs(2), |_| true).await
    }
}
