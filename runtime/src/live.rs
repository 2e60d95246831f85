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

use crate::config::Config;
use crate::node::{DriveMode, NodeArgs, NodeError, NodeKind};
use crate::observe::OS_BASELINE;
use crate::ports::{Ports, Sub};
use crate::wire::{
    AxleReferenceMsg, CDR_HEADER, KinematicStatus, LoopTiming, NodeExit, SensorSample,
    TorqueCommand, TruthSample, WireMessage,
};
use foxglove::messages::{
    Color, CubePrimitive, LinePrimitive, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, Vector3, line_primitive,
};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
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

/// What the live server did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct LiveReport {
    /// `ws://HOST:PORT` it served on.
    pub url: String,
    /// Channels advertised.
    pub channels: u64,
    /// Messages logged to the server (sent to every subscribed client).
    pub messages: u64,
    /// Scene updates logged.
    pub scenes: u64,
    /// Most clients connected at once.
    pub max_clients: u64,
}

/// Messages the server queues per client before it drops the oldest.
const BACKLOG: usize = 32_768;

/// Least time between two scene updates (30 Hz).
const SCENE_PERIOD_NS: u64 = 33_333_333;

/// A running Foxglove server and its channels.
pub struct LiveSink {
    server: Option<foxglove::WebSocketServerHandle>,
    ctx: Arc<Context>,
    channels: Vec<Arc<RawChannel>>,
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
    /// Serves on `addr` (`HOST:PORT`), for a robot of `config`.
    pub fn start(addr: &str, config: &Config) -> Result<Self, LiveError> {
        let (host, port) = parse_addr(addr)?;
        let ctx = Context::new();
        let server = foxglove::WebSocketServer::new()
            .name("cfmmr")
            // A second and a half of every topic at 1 kHz per client before the server drops.
            .message_backlog_size(BACKLOG)
            .context(&ctx)
            .bind(host.clone(), port)
            .start_blocking()
            .map_err(|e| LiveError::Start {
                addr: addr.to_owned(),
                message: e.to_string(),
            })?;
        let url = format!("ws://{host}:{}", server.port());
        let scene = ChannelBuilder::new("scene")
            .context(&ctx)
            .build::<SceneUpdate>();
        Ok(Self {
            server: Some(server),
            ctx,
            channels: Vec::new(),
            scene,
            target: config.scenario.target,
            half_track_m: config.robot.half_track_m,
            last_scene_ns: None,
            buf: Vec::with_capacity(4096),
            report: LiveReport {
                url,
                channels: 1,
                ..LiveReport::default()
            },
        })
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
        let channel = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .message_encoding("cdr")
            .schema(Schema::new(schema_name, "ros2msg", schema.to_vec()))
            .build_raw()
            .map_err(|e| LiveError::Start {
                addr: self.report.url.clone(),
                message: format!("channel {topic}: {e}"),
            })?;
        self.channels.push(channel);
        self.report.channels += 1;
        Ok(self.channels.len() - 1)
    }

    /// Logs one recorded CDR payload (header included) on channel `index`.
    pub fn log(&mut self, index: usize, log_time_ns: u64, cdr: &[u8]) {
        if let Some(ch) = self.channels.get(index) {
            ch.log_with_meta(cdr, PartialMetadata::with_log_time(log_time_ns));
            self.report.messages += 1;
        }
    }

    /// Logs a wire message on channel `index`.
    fn log_message<T: WireMessage>(&mut self, index: usize, log_time_ns: u64, v: &T) {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        buf.extend_from_slice(&CDR_HEADER);
        buf.extend_from_slice(v.as_bytes());
        self.log(index, log_time_ns, &buf);
        self.buf = buf;
    }

    /// Updates the 3D scene from a truth sample, at most 30 times a second of its stamps.
    pub fn on_truth(&mut self, t: &TruthSample) {
        // (A looped replay starts its stamps over: a stamp before the last one starts a new pass.)
        if self
            .last_scene_ns
            .is_some_and(|last| t.stamp_ns >= last && t.stamp_ns - last < SCENE_PERIOD_NS)
        {
            return;
        }
        self.last_scene_ns = Some(t.stamp_ns);
        let n = (t.n_axles as usize).min(t.axles.len());
        let yaw = |h: f64| Quaternion {
            x: 0.0,
            y: 0.0,
            z: (h / 2.0).sin(),
            w: (h / 2.0).cos(),
        };
        let at = |p: [f64; 3], z: f64| Pose {
            position: Some(Vector3 {
                x: p[0],
                y: p[1],
                z,
            }),
            orientation: Some(yaw(p[2])),
        };
        let colour = |r, g, b| Color { r, g, b, a: 1.0 };
        let axle_colour = |i: usize| {
            if t.safe_stop_mask & (1 << (i as u64 % 64)) != 0 {
                colour(0.9, 0.1, 0.1)
            } else {
                colour(0.2, 0.4, 0.9)
            }
        };
        let cubes = t.axles[..n]
            .iter()
            .enumerate()
            .map(|(i, a)| CubePrimitive {
                pose: Some(at(a.pose, 0.03)),
                size: Some(Vector3 {
                    x: 0.08,
                    y: 2.0 * self.half_track_m,
                    z: 0.06,
                }),
                color: Some(axle_colour(i)),
            })
            .collect();
        let frame = LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: Some(at([0.0, 0.0, 0.0], 0.0)),
            thickness: 0.02,
            scale_invariant: false,
            points: t.axles[..n]
                .iter()
                .map(|a| foxglove::messages::Point3 {
                    x: a.pose[0],
                    y: a.pose[1],
                    z: 0.06,
                })
                .collect(),
            color: Some(colour(0.3, 0.3, 0.3)),
            ..LinePrimitive::default()
        };
        let entity = |id: &str| SceneEntity {
            frame_id: "world".into(),
            id: id.into(),
            ..SceneEntity::default()
        };
        let update = SceneUpdate {
            deletions: Vec::new(),
            entities: vec![
                SceneEntity {
                    cubes,
                    lines: vec![frame],
                    ..entity("robot")
                },
                SceneEntity {
                    spheres: vec![SpherePrimitive {
                        pose: Some(at(self.target, 0.0)),
                        size: Some(Vector3 {
                            x: 0.05,
                            y: 0.05,
                            z: 0.05,
                        }),
                        color: Some(colour(0.1, 0.7, 0.2)),
                    }],
                    ..entity("target")
                },
            ],
        };
        self.scene
            .log_with_meta(&update, PartialMetadata::with_log_time(t.stamp_ns));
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

/// One followed topic of the live node: its queue subscriber and its channel.
struct Forward<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> {
    sub: Sub<T>,
    channel: usize,
}

impl<T> Forward<T>
where
    T: WireMessage + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static,
{
    fn new(ports: &Ports, live: &mut LiveSink, topic: &str) -> Result<Self, NodeError> {
        let channel = live
            .declare(topic, T::SCHEMA_NAME, T::SCHEMA.as_bytes())
            .map_err(|e| NodeError::Live(e.to_string()))?;
        Ok(Self {
            sub: ports.queue_subscriber(topic)?,
            channel,
        })
    }

    /// Logs every waiting sample, stamped by `stamp`; `also` sees each one.
    fn drain(
        &mut self,
        live: &mut LiveSink,
        stamp: impl Fn(&T) -> u64,
        mut also: impl FnMut(&mut LiveSink, &T),
    ) {
        let channel = self.channel;
        self.sub.drain(|v| {
            live.log_message(channel, stamp(v), v);
            also(live, v);
        });
    }
}

/// How often the live node drains its queues (they hold 512 samples: half a second at 1 kHz).
const LIVE_POLL: Duration = Duration::from_millis(10);

/// The live node of `launch --live`: follows every topic of the run and serves it, until stopped.
pub fn run_live(
    args: &NodeArgs,
    ports: &Ports,
    stop: &AtomicBool,
    addr: &str,
) -> Result<LiveReport, NodeError> {
    let c = &args.config;
    let n = c.robot.n_axles;
    let mut live = LiveSink::start(addr, c).map_err(|e| NodeError::Live(e.to_string()))?;
    eprintln!(
        "cfmmr: serving run {} to Foxglove at {} (open it with Open connection > Foxglove WebSocket)",
        args.run_id, live.report.url
    );
    let each = |prefix: &'static str| (0..n).map(move |i| format!("{prefix}/{i}"));
    let mut sensors = each("sensors")
        .map(|t| Forward::<SensorSample>::new(ports, &mut live, &t))
        .collect::<Result<Vec<_>, _>>()?;
    let mut truth = Forward::<TruthSample>::new(ports, &mut live, "truth")?;
    let mut references = each("reference")
        .map(|t| Forward::<AxleReferenceMsg>::new(ports, &mut live, &t))
        .collect::<Result<Vec<_>, _>>()?;
    let mut kinematic = Forward::<KinematicStatus>::new(ports, &mut live, "kinematic")?;
    let mut torques = each("torque")
        .map(|t| Forward::<TorqueCommand>::new(ports, &mut live, &t))
        .collect::<Result<Vec<_>, _>>()?;
    let mut names = vec![NodeKind::Plant.name(), NodeKind::Kinematic.name()];
    names.extend((0..n).map(|i| NodeKind::Axle(i).name()));
    if args.mode == DriveMode::Realtime && c.realtime.os_baseline {
        names.push(OS_BASELINE.to_owned());
    }
    let mut timings = names
        .iter()
        .map(|name| Forward::<LoopTiming>::new(ports, &mut live, &format!("timing/{name}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut exits = Forward::<NodeExit>::new(ports, &mut live, "supervisor/exits")?;
    let _ = crate::rt::set_nice(c.realtime.telemetry_nice);
    let mut polls = 0u64;
    while !stop.load(Ordering::Relaxed) {
        // A client that falls behind has its queue fill up, and the server then takes what is
        // logged first after it drains: every other poll the timing topics go first, so that no
        // topic is starved by a fixed order.
        polls += 1;
        let timing_first = polls.is_multiple_of(2);
        if timing_first {
            for t in &mut timings {
                t.drain(&mut live, |v| v.stamp_ns, |_, _| {});
            }
        }
        for s in &mut sensors {
            s.drain(&mut live, |v| v.stamp_ns, |_, _| {});
        }
        truth.drain(&mut live, |v| v.stamp_ns, LiveSink::on_truth);
        for r in &mut references {
            r.drain(&mut live, |v| v.stamp_ns, |_, _| {});
        }
        kinematic.drain(&mut live, |v| v.stamp_ns, |_, _| {});
        for t in &mut torques {
            t.drain(&mut live, |v| v.stamp_ns, |_, _| {});
        }
        if !timing_first {
            for t in &mut timings {
                t.drain(&mut live, |v| v.stamp_ns, |_, _| {});
            }
        }
        exits.drain(&mut live, |v| v.stamp_ns, |_, _| {});
        live.note_clients();
        std::thread::sleep(LIVE_POLL);
    }
    Ok(live.finish())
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
}
