//! A Foxglove WebSocket client (tungstenite, subprotocol `foxglove.sdk.v1`) for the live view's
//! test and its benchmark (`benches/recording.rs` includes this file).

#![allow(dead_code)]

use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// A client's connection.
pub type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

/// Connects to the live server on `port`, retrying for `patience` while it starts; the server
/// must accept the `foxglove.sdk.v1` subprotocol. Reads time out after 5 s.
pub fn connect(port: u16, patience: Duration) -> Result<Socket, String> {
    let began = Instant::now();
    loop {
        let mut request = format!("ws://127.0.0.1:{port}/")
            .into_client_request()
            .map_err(|e| e.to_string())?;
        request.headers_mut().insert(
            "sec-websocket-protocol",
            tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1"),
        );
        match tungstenite::connect(request) {
            Ok((socket, response)) => {
                let protocol = response
                    .headers()
                    .get("sec-websocket-protocol")
                    .and_then(|v| v.to_str().ok());
                if protocol != Some("foxglove.sdk.v1") {
                    return Err(format!("the server chose subprotocol {protocol:?}"));
                }
                if let MaybeTlsStream::Plain(s) = socket.get_ref() {
                    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
                }
                return Ok(socket);
            }
            Err(_) if began.elapsed() < patience => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => return Err(format!("cannot connect to the live server on {port}: {e}")),
        }
    }
}

/// A message-data frame's subscription id and payload (opcode 1, subscription id u32 LE, log
/// time u64 LE, payload), or `None` for another binary frame.
pub fn message_data(bytes: &[u8]) -> Option<(u32, &[u8])> {
    if bytes.len() < 13 || bytes[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes([bytes[1], bytes[2], bytes[3], bytes[4]]);
    Some((sub, &bytes[13..]))
}

/// What a client subscribed to every channel received.
#[derive(Debug, Default)]
pub struct Taken {
    /// Message-data frames.
    pub messages: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Every advertised channel's topic, with the messages received on it.
    pub per_topic: std::collections::BTreeMap<String, u64>,
    /// The log time of the first message (ns).
    pub first_log_time_ns: Option<u64>,
}

/// Subscribes to every channel as it is advertised and reads until the server goes away.
pub fn take_everything(socket: &mut Socket) -> Taken {
    let mut taken = Taken::default();
    let mut topics: std::collections::BTreeMap<u32, String> = Default::default();
    let mut next_id = 1u32;
    loop {
        match socket.read() {
            Ok(Message::Text(text)) => {
                let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
                if v["op"] != "advertise" {
                    continue;
                }
                let mut subscriptions = Vec::new();
                for c in v["channels"].as_array().into_iter().flatten() {
                    next_id += 1;
                    let topic = c["topic"].as_str().unwrap_or_default().to_owned();
                    taken.per_topic.entry(topic.clone()).or_default();
                    topics.insert(next_id, topic);
                    subscriptions.push(serde_json::json!({"id": next_id, "channelId": c["id"]}));
                }
                let req = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
                if socket.send(Message::text(req.to_string())).is_err() {
                    break;
                }
            }
            Ok(Message::Binary(frame)) => {
                if let Some((sub, _)) = message_data(&frame) {
                    taken.messages += 1;
                    taken.bytes += frame.len() as u64;
                    if let Some(n) = topics.get(&sub).and_then(|t| taken.per_topic.get_mut(t)) {
                        *n += 1;
                    }
                    let mut t = [0u8; 8];
                    t.copy_from_slice(&frame[5..13]);
                    taken.first_log_time_ns.get_or_insert(u64::from_le_bytes(t));
                }
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(_) => break,
        }
    }
    taken
}
