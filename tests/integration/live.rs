//! The live view: `launch --live` and `replay --live` serve a run to Foxglove over its WebSocket
//! protocol. A WebSocket client (tungstenite, with the `foxglove.sdk.v1` subprotocol) connects,
//! checks the advertised channels, subscribes, and decodes what it receives.

use crate::fox::Socket;
use crate::launch::{args, json, scout_arg, spawn, unique, wait_with_timeout};
use crate::stderr;
use cfmmr_runtime::wire::{LoopTiming, TruthSample, WireMessage};
use serde_json::Value;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tungstenite::Message;

/// Connects to the live server on `port`, retrying while it starts.
fn connect(port: u16) -> Socket {
    match crate::fox::connect(port, Duration::from_secs(20)) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

/// What a client saw: channels by topic (id, schema name, encoding), and per subscribed topic
/// the payloads received.
#[derive(Default)]
struct Seen {
    channels: BTreeMap<String, (u64, String, String)>,
    payloads: BTreeMap<String, Vec<Vec<u8>>>,
}

/// Reads the advertisement, subscribes to `topics`, and collects messages until each topic has
/// `want` of them (or 15 s pass).
fn watch(socket: &mut Socket, topics: &[&str], want: usize) -> Seen {
    let mut seen = Seen::default();
    let mut subscribed: BTreeMap<u32, String> = BTreeMap::new();
    let began = Instant::now();
    while began.elapsed() < Duration::from_secs(15) {
        let done = subscribed.len() == topics.len()
            && topics
                .iter()
                .all(|t| seen.payloads.get(*t).is_some_and(|p| p.len() >= want));
        if done {
            break;
        }
        let msg = match socket.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {
                continue;
            }
            // The server went away (the run ended): judge what arrived.
            Err(e) => {
                eprintln!("live client: {e} after {:?}", began.elapsed());
                break;
            }
        };
        match msg {
            Message::Text(text) => {
                let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
                if v["op"] != "advertise" {
                    continue;
                }
                for c in v["channels"].as_array().into_iter().flatten() {
                    let topic = c["topic"].as_str().unwrap_or_default().to_owned();
                    let id = c["id"].as_u64().unwrap_or(0);
                    let schema = c["schemaName"].as_str().unwrap_or_default().to_owned();
                    let encoding = c["encoding"].as_str().unwrap_or_default().to_owned();
                    seen.channels.insert(topic, (id, schema, encoding));
                }
                // Subscribe to each wanted topic as soon as it is advertised.
                for (i, t) in topics.iter().enumerate() {
                    let id = i as u32 + 1;
                    let Some((channel, _, _)) = seen.channels.get(*t) else {
                        continue;
                    };
                    if subscribed.contains_key(&id) {
                        continue;
                    }
                    subscribed.insert(id, (*t).to_owned());
                    let req = serde_json::json!({
                        "op": "subscribe",
                        "subscriptions": [{"id": id, "channelId": channel}],
                    });
                    if let Err(e) = socket.send(Message::text(req.to_string())) {
                        panic!("subscribe: {e}");
                    }
                }
            }
            Message::Binary(bytes) => {
                let Some((sub, payload)) = crate::fox::message_data(&bytes) else {
                    continue;
                };
                if let Some(topic) = subscribed.get(&sub) {
                    seen.payloads
                        .entry(topic.clone())
                        .or_default()
                        .push(payload.to_vec());
                }
            }
            _ => {}
        }
    }
    seen
}

/// `passes`: the replay loops, so the steps start over once per pass.
fn check_run_view(seen: &Seen, what: &str, passes: usize) {
    for topic in [
        "truth",
        "sensors/0",
        "torque/1",
        "kinematic",
        "timing/plant",
        "timing/axle2",
    ] {
        let Some((_, _, encoding)) = seen.channels.get(topic) else {
            panic!("{what}: {topic} not advertised: {:?}", seen.channels.keys());
        };
        assert_eq!(encoding, "cdr", "{what}: {topic}");
    }
    assert_eq!(seen.channels["truth"].1, TruthSample::SCHEMA_NAME);
    assert!(
        seen.channels.contains_key("scene"),
        "{what}: no scene channel"
    );
    assert_eq!(seen.channels["scene"].1, "foxglove.SceneUpdate", "{what}");
    assert_eq!(seen.channels["scene"].2, "protobuf", "{what}");
    // The payloads are the wire messages' CDR: they decode, and hold the robot.
    for topic in ["truth", "timing/plant", "scene"] {
        assert!(
            seen.payloads.get(topic).is_some_and(|p| !p.is_empty()),
            "{what}: nothing received on {topic}; received {:?}; advertised {:?}",
            seen.payloads
                .iter()
                .map(|(t, p)| (t, p.len()))
                .collect::<Vec<_>>(),
            seen.channels
        );
    }
    let truth = &seen.payloads["truth"];
    let decoded: Vec<TruthSample> = truth
        .iter()
        .filter_map(|p| TruthSample::from_cdr(p))
        .collect();
    assert_eq!(decoded.len(), truth.len(), "{what}: truth does not decode");
    assert!(decoded.iter().all(|t| t.n_axles == 2), "{what}");
    let restarts = decoded
        .windows(2)
        .filter(|w| w[0].step >= w[1].step)
        .count();
    assert!(
        restarts < passes,
        "{what}: truth out of order ({restarts} restarts)"
    );
    let timing: Vec<LoopTiming> = seen.payloads["timing/plant"]
        .iter()
        .filter_map(|p| LoopTiming::from_cdr(p))
        .collect();
    assert!(timing.iter().all(|t| t.exec_ns > 0), "{what}: {timing:?}");
    assert!(
        !seen.payloads["scene"].is_empty(),
        "{what}: no scene update"
    );
}

/// `launch --json --live` of the scout for `duration_s` with `sets` (`--set`s), serving on `port`.
fn launch_live(duration_s: &str, id: &str, sets: &[&str], port: u16) -> std::process::Child {
    let mut argv = vec![
        "launch".to_owned(),
        scout_arg(),
        "--json".into(),
        "--duration-s".into(),
        duration_s.into(),
        "--run-id".into(),
        unique(id),
    ];
    for set in sets {
        argv.extend(["--set".into(), (*set).to_owned()]);
    }
    argv.extend(["--live".into(), format!("127.0.0.1:{port}")]);
    let argv: Vec<&str> = argv.iter().map(String::as_str).collect();
    spawn(&args(&argv))
}

/// A 4 s `launch --live` with `sets`, a client subscribed to every channel it advertises for the
/// whole run: what the client took, and the launch's output (asserted to exit 0).
fn take_everything_of_a_run(id: &str, sets: &[&str]) -> (crate::fox::Taken, std::process::Output) {
    let port = crate::free_port();
    let child = launch_live("4", id, sets, port);
    let mut socket = connect(port);
    let taken = crate::fox::take_everything(&mut socket);
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    (taken, out)
}

/// The live node's report (`nodes[].report.live`) in a `launch --json`.
fn live_report(out: &std::process::Output) -> Value {
    json(out)["nodes"]
        .as_array()
        .and_then(|n| n.iter().find(|n| n["node"] == "live"))
        .map(|n| n["report"]["live"].clone())
        .unwrap_or(Value::Null)
}

fn v_passes(out: &std::process::Output) -> usize {
    json(out)["passes"].as_u64().unwrap_or(1) as usize
}

#[test]
fn launch_live_serves_the_run_to_a_foxglove_client() {
    let _machine = crate::shared_machine();
    let port = crate::free_port();
    let child = launch_live("8", "live", &[], port);
    let mut socket = connect(port);
    let seen = watch(&mut socket, &["truth", "timing/plant", "scene"], 20);
    check_run_view(&seen, "launch --live", 1);
    drop(socket);
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let live = live_report(&out);
    assert!(live["messages"].as_u64() > Some(10_000), "{live}");
    assert_eq!(live["max_clients"], 1, "{live}");
    assert!(
        live["url"]
            .as_str()
            .is_some_and(|u| u.ends_with(&port.to_string()))
    );
}

#[test]
fn replay_live_serves_a_recording_to_a_foxglove_client() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("live-replay");
    let path = dir.join("run.mcap");
    crate::record::record_lockstep_for(&path, "livrec", "3");
    let port = crate::free_port();
    let child = spawn(&args(&[
        "replay",
        &path.display().to_string(),
        "--json",
        "--loop",
        "--run-id",
        &unique("livrep"),
        "--live",
        &format!("127.0.0.1:{port}"),
    ]));
    let mut socket = connect(port);
    let seen = watch(&mut socket, &["truth", "timing/plant", "scene"], 20);
    drop(socket);
    crate::launch::kill(child.id(), "INT");
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let passes = v_passes(&out);
    check_run_view(&seen, "replay --live", passes);
    let v = json(&out);
    assert!(v["live"]["messages"].as_u64() > Some(1000), "{}", v["live"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every channel `launch --live` advertises delivers: the wire topics, the OS baseline's timing
/// (which telemetry publishes), the supervisor's exits (the live node drains once more after its
/// stop), the events and histogram snapshots it derives, the summary and the outcome; and its log
/// times are on the wall clock.
#[test]
fn launch_live_delivers_every_advertised_channel_on_the_wall_clock() {
    let _machine = crate::shared_machine();
    let wall_start = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let (taken, _) = take_everything_of_a_run("liveall", &[]);
    let silent: Vec<&String> = taken
        .per_topic
        .iter()
        .filter(|(_, n)| **n == 0)
        .map(|(t, _)| t)
        .collect();
    assert!(
        silent.is_empty(),
        "silent: {silent:?} of {:?}",
        taken.per_topic
    );
    for (topic, least) in [
        ("timing/os_baseline", 1000),
        ("supervisor/exits", 4),
        ("events", 1),
        ("telemetry/histograms", 2),
        ("summary", 1),
        ("supervisor/outcome", 1),
        ("scene", 30),
    ] {
        let n = taken.per_topic.get(topic).copied().unwrap_or(0);
        assert!(n >= least, "{topic}: {n} < {least}: {:?}", taken.per_topic);
    }
    let first = taken.first_log_time_ns.unwrap_or(0);
    assert!(
        first.abs_diff(wall_start) < 60_000_000_000,
        "first log time {first}, wall clock at the start {wall_start}"
    );
}

/// `live.max_rate_hz` caps what a client receives on each wire topic, at its log times; the JSON
/// channels and the scene keep their own rates, and the report counts what was held back.
#[test]
fn launch_live_max_rate_hz_caps_each_wire_topic() {
    let _machine = crate::shared_machine();
    let (taken, out) = take_everything_of_a_run("liverate", &["live.max_rate_hz=50"]);
    let own_rate = [
        "events",
        "telemetry/histograms",
        "summary",
        "supervisor/outcome",
        "scene",
    ];
    // 4 s of run and its start-up and stop, at 50 a second: well under 300 on every topic.
    for (topic, n) in taken
        .per_topic
        .iter()
        .filter(|(t, _)| !own_rate.contains(&t.as_str()))
    {
        assert!(*n <= 300, "{topic}: {n} > 300: {:?}", taken.per_topic);
    }
    // The 1 kHz topics are still sent, at the rate.
    for topic in ["truth", "timing/plant", "timing/os_baseline"] {
        let n = taken.per_topic.get(topic).copied().unwrap_or(0);
        assert!(n >= 100, "{topic}: {n} < 100: {:?}", taken.per_topic);
    }
    assert!(taken.per_topic.get("summary").copied() >= Some(1));
    let live = live_report(&out);
    let (sent, held) = (live["messages"].as_u64(), live["decimated"].as_u64());
    assert!(sent > Some(0) && held > sent.map(|s| 5 * s), "{live}");
}

/// The panels a layout places: the leaves of its tree.
fn layout_panels(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(split) => {
            for side in ["first", "second"] {
                layout_panels(&split[side], out);
            }
        }
        _ => {}
    }
}

/// `docs/foxglove-layout.json`: every panel its tree places is configured, the 3D panel shows
/// `scene`, and every plotted message path names a topic of a scout run and a field of that
/// topic's schema (a path that names nothing plots nothing, silently).
#[test]
fn the_foxglove_layout_plots_topics_and_fields_a_run_has() {
    use cfmmr_runtime::wire::Topic;
    let path = crate::root().join("docs/foxglove-layout.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}"));
    let layout: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
    let configs = &layout["configById"];
    let mut panels = Vec::new();
    layout_panels(&layout["layout"], &mut panels);
    assert!(panels.len() >= 5, "{panels:?}");
    let mut plotted = 0;
    for id in &panels {
        let config = &configs[id.as_str()];
        assert!(config.is_object(), "{id} placed but not configured");
        if id.starts_with("3D!") {
            assert_eq!(config["topics"]["scene"]["visible"], true, "{config}");
        }
        for p in config["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap_or_default();
            // `"topic".field[index]`
            let (topic, field) = value
                .strip_prefix('"')
                .and_then(|v| v.split_once("\"."))
                .unwrap_or_else(|| panic!("{value}: not \"topic\".field"));
            let field = field.split('[').next().unwrap_or_default();
            let t = Topic::parse(topic).unwrap_or_else(|| panic!("{value}: no topic {topic}"));
            assert!(
                t.axle().is_none_or(|i| i < 2),
                "{value}: the scout has 2 axles"
            );
            let schema = t.message().schema();
            let declared = schema
                .lines()
                .any(|l| l.split_whitespace().nth(1) == Some(field));
            assert!(declared, "{value}: {topic} has no field {field}:\n{schema}");
            plotted += 1;
        }
    }
    assert!(plotted >= 12, "{plotted} paths");
}
