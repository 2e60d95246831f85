//! The live view: a run served to Foxglove over its WebSocket protocol (the `foxglove` SDK's
//! server), with every wire topic as a `cdr` channel with its `ros2msg` schema (the bytes the
//! MCAP recording holds, so every field is plottable), and the robot as a 3D scene (`scene`,
//! `foxglove.SceneUpdate`: each axle a box at its true pose, the frame a line through the axles,
//! the target a sphere) at up to 30 Hz.
//!
//! `launch --live` runs it in a node process of its own (`cfmmr node live`) that follows every
//! topic of the run like telemetry does, so the control loops never wait on a viewer;
//! `replay --live` feeds it from the file as it replays. The SDK's `log` is not for real-time
//! threads, and neither process is one.

mod node;
pub(crate) mod scene;

pub use node::{LiveRunError, run};

use cfmmr_runtime::config::Config;
use cfmmr_runtime::node::report::LiveReport;
use cfmmr_runtime::wire::{CDR_HEADER, TruthSample, WireMessage};
use foxglove::messages::SceneUpdate;
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use std::sync::Arc;
use thiserror::Error;

/// The live server could not start.
#[derive(Debug, Error)]
pub enum LiveError {
    /// `--live` is not `HOST:PORT`.
    #[error("--live {0}: must be HOST:PORT, e.g. 127.0.0.1:8765 (port 0: any free port)")]
    Address(String),
    /// The server or a channel could not be created.
    #[error("cannot serve Foxglove on {addr}: {message}")]
    Start {
        /// The address.
        addr: String,
        /// Why.
        message: String,
    },
}

/// Splits `HOST:PORT`.
pub fn parse_addr(addr: &str) -> Result<(String, u16), LiveError> {
    let bad = || LiveError::Address(addr.to_owned());
    let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
    let port = port.parse::<u16>().map_err(|_| bad())?;
    if host.is_empty() {
        return Err(bad());
    }
    Ok((host.to_owned(), port))
}

/// Messages the server queues per client before it drops the oldest.
const BACKLOG: usize = 32_768;

/// Least time between two scene updates (30 Hz).
const SCENE_PERIOD_NS: u64 = 33_333_333;

/// One advertised channel and, for a wire topic under `live.max_rate_hz`, when its next
/// sample is due.
struct Slot {
    channel: Arc<RawChannel>,
    decimate: bool,
    due_ns: Option<u64>,
}

/// A running Foxglove server and its channels.
pub struct LiveSink {
    server: Option<foxglove::WebSocketServerHandle>,
    ctx: Arc<Context>,
    channels: Vec<Slot>,
    /// Least log time between two samples sent on a wire topic (ns; 0: every sample).
    min_gap_ns: u64,
    scene: Channel<SceneUpdate>,
    target: [f64; 3],
    half_track_m: f64,
    last_scene_ns: Option<u64>,
    buf: Vec<u8>,
    report: LiveReport,
}

impl std::fmt::Debug for LiveSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveSink")
            .field("url", &self.report.url)
            .finish()
    }
}

impl LiveSink {
    /// The live view of a robot of `config`, to be served on `addr` (`HOST:PORT`) once its
    /// channels are declared ([`Self::listen`]): a client that connects then is told of them all
    /// at once (one declared while a client subscribes can be refused as unknown by the SDK's
    /// server: its advertisement comes first).
    pub fn new(addr: &str, config: &Config) -> Result<Self, LiveError> {
        parse_addr(addr)?;
        let ctx = Context::new();
        let scene = ChannelBuilder::new("scene")
            .context(&ctx)
            .build::<SceneUpdate>();
        Ok(Self {
            server: None,
            ctx,
            channels: Vec::new(),
            min_gap_ns: match config.live.max_rate_hz {
                0 => 0,
                hz => 1_000_000_000 / u64::from(hz),
            },
            scene,
            target: config.scenario.target,
            half_track_m: config.robot.half_track_m,
            last_scene_ns: None,
            buf: Vec::with_capacity(4096),
            report: LiveReport {
                url: addr.to_owned(),
                channels: 1,
                ..LiveReport::default()
            },
        })
    }

    /// Starts serving on the address given to [`Self::new`]; [`Self::url`] is then the
    /// server's `ws://` URL.
    pub fn listen(&mut self) -> Result<(), LiveError> {
        let addr = self.report.url.clone();
        let (host, port) = parse_addr(&addr)?;
        let server = foxglove::WebSocketServer::new()
            .name("cfmmr")
            // A second and a half of every topic at 1 kHz per client before the server drops.
            .message_backlog_size(BACKLOG)
            .context(&self.ctx)
            .bind(host.clone(), port)
            .start_blocking()
            .map_err(|e| LiveError::Start {
                addr: addr.clone(),
                message: e.to_string(),
            })?;
        self.report.url = format!("ws://{host}:{}", server.port());
        self.server = Some(server);
        Ok(())
    }

    /// `ws://HOST:PORT`.
    pub fn url(&self) -> &str {
        &self.report.url
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.server.as_ref().map_or(0, |s| s.port())
    }

    /// Advertises a `cdr` channel on `topic` with a `ros2msg` schema; returns its index for
    /// [`Self::log`].
    pub fn declare(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &[u8],
    ) -> Result<usize, LiveError> {
        let schema = Schema::new(schema_name, "ros2msg", schema.to_vec());
        self.channel(topic, "cdr", schema, true)
    }

    /// Advertises a `json` channel on `topic` with a `jsonschema` schema (the events, the
    /// histogram snapshots, the summary and the outcome, as the recording has them); returns its
    /// index for [`Self::log`].
    pub fn declare_json(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
    ) -> Result<usize, LiveError> {
        let schema = Schema::new(schema_name, "jsonschema", schema.as_bytes().to_vec());
        self.channel(topic, "json", schema, false)
    }

    fn channel(
        &mut self,
        topic: &str,
        encoding: &str,
        schema: Schema,
        decimate: bool,
    ) -> Result<usize, LiveError> {
        let channel = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .message_encoding(encoding)
            .schema(schema)
            .build_raw()
            .map_err(|e| LiveError::Start {
                addr: self.report.url.clone(),
                message: format!("channel {topic}: {e}"),
            })?;
        self.channels.push(Slot {
            channel,
            decimate,
            due_ns: None,
        });
        self.report.channels += 1;
        Ok(self.channels.len() - 1)
    }

    /// Logs one recorded CDR payload (header included) on channel `index`; on a wire topic
    /// under `live.max_rate_hz`, only if it is due (else it is counted as decimated).
    pub fn log(&mut self, index: usize, log_time_ns: u64, cdr: &[u8]) {
        let gap = self.min_gap_ns;
        let Some(slot) = self.channels.get_mut(index) else {
            return;
        };
        if slot.decimate && gap > 0 {
            match slot.due_ns {
                // Not due yet; a time much earlier than due is a looped replay's new pass.
                Some(due) if log_time_ns < due && due - log_time_ns <= gap => {
                    self.report.decimated += 1;
                    return;
                }
                // Due: the next one a gap later, on the same grid while it keeps up.
                Some(due) if log_time_ns >= due && log_time_ns - due < gap => {
                    slot.due_ns = Some(due + gap);
                }
                _ => slot.due_ns = Some(log_time_ns + gap),
            }
        }
        slot.channel
            .log_with_meta(cdr, PartialMetadata::with_log_time(log_time_ns));
        self.report.messages += 1;
    }

    /// Logs a wire message on channel `index`.
    pub(crate) fn log_message<T: WireMessage>(&mut self, index: usize, log_time_ns: u64, v: &T) {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        buf.extend_from_slice(&CDR_HEADER);
        buf.extend_from_slice(v.as_bytes());
        self.log(index, log_time_ns, &buf);
        self.buf = buf;
    }

    /// Updates the 3D scene from a truth sample, at most 30 times a second of its stamps, logged
    /// at `log_time_ns` (the truth's own log time: its stamp live, the file's in a replay).
    pub fn on_truth(&mut self, t: &TruthSample, log_time_ns: u64) {
        // (A looped replay starts its stamps over: a stamp before the last one starts a new pass.)
        if self
            .last_scene_ns
            .is_some_and(|last| t.stamp_ns >= last && t.stamp_ns - last < SCENE_PERIOD_NS)
        {
            return;
        }
        self.last_scene_ns = Some(t.stamp_ns);
        let update = scene::scene(t, self.target, self.half_track_m);
        self.scene
            .log_with_meta(&update, PartialMetadata::with_log_time(log_time_ns));
        self.report.scenes += 1;
    }

    /// Counts the clients now connected (for the report).
    pub fn note_clients(&mut self) {
        let n = self.server.as_ref().map_or(0, |s| s.client_count()) as u64;
        self.report.max_clients = self.report.max_clients.max(n);
    }

    /// Stops the server; returns what it did.
    pub fn finish(mut self) -> LiveReport {
        self.note_clients();
        if let Some(server) = self.server.take() {
            let _ = server.stop();
        }
        self.report.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_host_and_port() {
        assert_eq!(
            parse_addr("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".into(), 8765)
        );
        assert_eq!(parse_addr("[::1]:0").unwrap(), ("[::1]".into(), 0));
        for bad in ["8765", "host:", ":80", "h:99999", "h:x"] {
            assert!(parse_addr(bad).is_err(), "{bad}");
        }
    }

    /// Sends `times` on a wire channel and a JSON channel of a sink at `max_rate_hz`; returns
    /// (wire messages sent, decimated, JSON messages sent).
    fn sent_at(max_rate_hz: u32, times: &[u64]) -> (u64, u64, u64) {
        let mut config = Config::default();
        config.live.max_rate_hz = max_rate_hz;
        let mut sink = LiveSink::new("127.0.0.1:0", &config).unwrap();
        let wire = sink.declare("truth", "cfmmr/Truth", b"uint8 a").unwrap();
        let json = sink.declare_json("events", "cfmmr.Event", "{}").unwrap();
        for &t in times {
            sink.log(wire, t, &[0, 1, 0, 0, 7]);
        }
        let wire_sent = sink.report.messages;
        for &t in times {
            sink.log(json, t, b"{}");
        }
        let r = sink.finish();
        (wire_sent, r.decimated, r.messages - wire_sent)
    }

    #[test]
    fn max_rate_hz_decimates_wire_topics_only() {
        let ms = 1_000_000u64;
        // One second at 1 kHz, on a clock that jitters by up to 0.4 ms.
        let jittered: Vec<u64> = (0..1000u64)
            .map(|i| i * ms + (i * 7919 % 5) * ms / 10)
            .collect();
        assert_eq!(sent_at(0, &jittered), (1000, 0, 1000));
        assert_eq!(sent_at(100, &jittered), (100, 900, 1000));
        assert_eq!(sent_at(1000, &jittered).0, 1000);
        // A looped replay's second pass starts its times over: it is sent again at the rate.
        let looped: Vec<u64> = jittered.iter().chain(&jittered).copied().collect();
        assert_eq!(sent_at(100, &looped), (200, 1800, 2000));
        // A gap in the stream (a paused replay) restarts the grid rather than bursting.
        let gapped: Vec<u64> = (0..100u64).chain(5000..5100).map(|i| i * ms).collect();
        assert_eq!(sent_at(100, &gapped).0, 20);
    }
}
