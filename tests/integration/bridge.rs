//! `cfmmr bridge` between two hosts on this machine (`hosts.rs`: private iceoryx2 each, and
//! two network namespaces for the remote controller): a replay on host B reaches host A byte
//! for byte and nothing echoes back; an axle controller on host B closes the loop of a real-time
//! run on host A, and when the test cuts the link the plant's watchdog brakes that axle and
//! releases it once the link is back.

use crate::hosts::{Host, Hosts, zenoh_config};
use crate::launch::{args, scout_arg, unique, wait_with_timeout};
use crate::stderr;
use cfmmr_runtime::rt::now_ns;
use cfmmr_runtime::wire::{SensorSample, TruthSample, WireMessage};
use serde_json::Value;
use std::collections::{BTreeSet, HashMap};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_cfmmr");

fn start(host: &Host, args: &[String]) -> Child {
    match host
        .command(EXE)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => panic!("cannot start cfmmr {args:?}: {e}"),
    }
}

/// Stops a `--json` process with SIGTERM and returns its report.
fn stop(child: Child, what: &str) -> Value {
    assert!(
        cfmmr_runtime::rt::send_signal(child.id(), libc::SIGTERM),
        "cannot stop {what}"
    );
    let out = wait_with_timeout(child, Duration::from_secs(20));
    let text = String::from_utf8_lossy(&out.stdout);
    match serde_json::from_str(text.trim()) {
        Ok(v) => v,
        Err(e) => panic!("{what}: no JSON report ({e}): {text} / {}", stderr(&out)),
    }
}

fn bridge(host: &Host, run_id: &str, config: &Path) -> Child {
    let config = config.display().to_string();
    start(
        host,
        &args(&[
            "bridge",
            "--prefix",
            run_id,
            "--zenoh-config",
            &config,
            "--json",
        ]),
    )
}

fn messages(report: &Value, direction: &str, topic: &str) -> u64 {
    report[direction][topic]["messages"].as_u64().unwrap_or(0)
}

#[test]
fn a_replay_on_another_host_arrives_byte_for_byte_and_nothing_echoes() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("bridge-replay");
    let source = dir.join("source.mcap");
    crate::record::record_lockstep_for(&source, "brsrc", "1");
    // The recorded payloads, by topic and step.
    let mut recorded: HashMap<(String, u64), Vec<u8>> = HashMap::new();
    let scan = cfmmr_telemetry::read::read_log(&source, |m| {
        let step = match m.channel.topic.as_str() {
            "truth" => TruthSample::from_cdr(m.data).map(|t| t.step),
            "sensors/0" => SensorSample::from_cdr(m.data).map(|s| s.step),
            _ => None,
        };
        if let Some(step) = step {
            recorded.insert((m.channel.topic.clone(), step), m.data.to_vec());
        }
    });
    assert!(scan.is_ok(), "{scan:?}");

    let hosts = match Hosts::loopback() {
        Ok(h) => h,
        Err(e) => panic!("cannot make host B (needs root, unshare): {e}"),
    };
    let port = crate::free_port();
    let run_id = unique("brrep");
    let bridge_a = bridge(
        &hosts.a,
        &run_id,
        &zenoh_config(&dir, "a.json5", true, "127.0.0.1", port),
    );
    let bridge_b = bridge(
        &hosts.b,
        &run_id,
        &zenoh_config(&dir, "b.json5", false, "127.0.0.1", port),
    );
    // This test listens on host A; the replay plays on host B, whose shared memory it cannot see.
    let (_ports, mut truth) = crate::listen::<TruthSample>(&run_id, "truth");
    let (_ports2, mut sensors) = crate::listen::<SensorSample>(&run_id, "sensors/0");
    let source_arg = source.display().to_string();
    let replay = start(
        &hosts.b,
        &args(&[
            "replay",
            &source_arg,
            "--run-id",
            &run_id,
            "--loop",
            "--json",
        ]),
    );
    let mut seen: BTreeSet<u64> = BTreeSet::new();
    let (mut compared, mut differing) = (0u64, Vec::new());
    let mut compare = |topic: &str, step: u64, bytes: Vec<u8>| {
        compared += 1;
        if recorded.get(&(topic.to_owned(), step)) != Some(&bytes) && differing.len() < 5 {
            differing.push(format!("{topic} step {step}"));
        }
    };
    let cdr = |body: &[u8]| [&cfmmr_runtime::wire::CDR_HEADER[..], body].concat();
    let began = Instant::now();
    while seen.len() < 1000 && began.elapsed() < Duration::from_secs(30) {
        truth.drain(|t| {
            seen.insert(t.step);
            compare("truth", t.step, cdr(t.as_bytes()));
        });
        sensors.drain(|s| compare("sensors/0", s.step, cdr(s.as_bytes())));
        std::thread::sleep(Duration::from_millis(5));
    }
    let replay = stop(replay, "replay");
    let (a, b) = (stop(bridge_a, "bridge A"), stop(bridge_b, "bridge B"));
    let sent = messages(&b, "to_zenoh", "truth");
    let unmatched = b["to_zenoh"]["truth"]["unmatched"].as_u64().unwrap_or(0);
    let received = messages(&a, "from_zenoh", "truth");
    eprintln!(
        "bridge, loopback: {} of 1000 truth steps in {:.1} s; bridge B sent {sent} truth \
         ({unmatched} before bridge A had subscribed), bridge A received {received}; {compared} \
         samples compared",
        seen.len(),
        began.elapsed().as_secs_f64(),
    );
    // What bridge B put while a subscriber matched, bridge A received (the replay stopped first).
    assert!(
        (received + unmatched) as f64 >= 0.95 * sent as f64,
        "sent {sent}, unmatched {unmatched}, received {received}"
    );
    assert_eq!(
        seen.len(),
        1000,
        "every step of the file arrived on host A: {a}"
    );
    assert!(
        differing.is_empty(),
        "payloads differ from the file: {differing:?}"
    );
    assert!(replay["messages"].as_u64() > Some(0), "{replay}");
    // Both ways open, and no echo: host A's only truth publisher is its bridge, whose samples it
    // never sends back; host B never receives the truth it sent.
    assert!(messages(&a, "from_zenoh", "truth") >= 1000, "{a}");
    assert_eq!(messages(&a, "to_zenoh", "truth"), 0, "bridge A echoed: {a}");
    assert_eq!(
        messages(&b, "from_zenoh", "truth"),
        0,
        "bridge B got an echo: {b}"
    );
    assert_eq!(a["inbox_dropped"], 0, "{a}");
    assert_eq!(a["peers"].as_array().map(Vec::len), Some(1), "{a}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The data age percentiles telemetry measured for `node`, in us.
fn data_age(launch: &Value, node: &str) -> (f64, f64) {
    let nodes = launch["telemetry"]["nodes"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let Some(n) = nodes.iter().find(|n| n["node"] == node) else {
        panic!("no timing of {node}: {}", launch["telemetry"]);
    };
    let p = |k: &str| n["data_age"][k].as_f64().unwrap_or(f64::NAN);
    (p("p50_us"), p("p99_us"))
}

/// p50, p90, p99 and the maximum of `v`.
fn percentiles(v: &mut [f64]) -> [f64; 4] {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        v.get(((v.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    [at(0.5), at(0.9), at(0.99), at(1.0)]
}

/// The remote axle of a launch: started on host B from the command the supervisor printed.
struct RemoteAxle {
    axle: std::process::Child,
    epoch_ns: u64,
    /// The launch's standard error, line by line.
    stderr: crossbeam_channel::Receiver<String>,
    reader: std::thread::JoinHandle<()>,
}

impl RemoteAxle {
    /// Reads the remote command from `launch`'s standard error and starts it on host B.
    fn start(launch: &mut std::process::Child, hosts: &Hosts) -> Self {
        let Some(err) = launch.stderr.take() else {
            panic!("no stderr")
        };
        let (tx, rx) = crossbeam_channel::unbounded::<String>();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(l) => l,
            Err(e) => panic!("launch printed no remote command: {e}"),
        };
        let Some((_, command)) = line.split_once(" ms: ") else {
            panic!("not a remote command: {line}")
        };
        let words: Vec<String> = command.split_whitespace().map(str::to_owned).collect();
        let epoch_ns = words
            .iter()
            .position(|w| w == "--epoch-ns")
            .and_then(|i| words.get(i + 1))
            .and_then(|e| e.parse::<u64>().ok())
            .unwrap_or_else(|| panic!("no --epoch-ns in {command}"));
        Self {
            axle: start(&hosts.b, &words[1..]),
            epoch_ns,
            stderr: rx,
            reader,
        }
    }
}

/// Six seconds into the run, the link goes down for one second: when it went down and came back.
fn cut_link(hosts: &Hosts, epoch_ns: u64) -> (u64, u64) {
    let cut_at = epoch_ns + 6_000_000_000;
    std::thread::sleep(Duration::from_nanos(cut_at.saturating_sub(now_ns())));
    let cut_ns = now_ns();
    hosts
        .set_link(false)
        .unwrap_or_else(|e| panic!("cannot cut the link: {e}"));
    std::thread::sleep(Duration::from_secs(1));
    let restored_ns = now_ns();
    hosts
        .set_link(true)
        .unwrap_or_else(|e| panic!("cannot restore the link: {e}"));
    (cut_ns, restored_ns)
}

/// The recording's events, and the data age at actuation of axle 1 and axle 2 outside the cut
/// and the 200 ms after it (us).
fn recorded_cut(record: &Path, cut_ns: u64, restored_ns: u64) -> (Vec<Value>, Vec<f64>, Vec<f64>) {
    let mut events = Vec::new();
    let (mut local_ages, mut remote_ages) = (Vec::new(), Vec::new());
    let outside = |t: u64| t < cut_ns || t > restored_ns + 200_000_000;
    let scan = cfmmr_telemetry::read::read_log(record, |m| {
        if m.channel.topic == "events"
            && let Ok(e) = serde_json::from_slice::<Value>(m.data)
        {
            events.push(e);
        }
        if m.channel.topic == "truth"
            && let Some(t) = TruthSample::from_cdr(m.data)
            && outside(t.stamp_ns)
            && t.data_age_ns[0] > 0
            && t.data_age_ns[1] > 0
        {
            local_ages.push(t.data_age_ns[0] as f64 / 1e3);
            remote_ages.push(t.data_age_ns[1] as f64 / 1e3);
        }
    });
    assert!(scan.is_ok(), "{scan:?}");
    (events, local_ages, remote_ages)
}

#[test]
fn a_remote_axle_closes_the_loop_over_the_bridge_and_the_watchdog_brakes_it_when_the_link_is_cut() {
    // Real-time figures want the machine to themselves.
    let _machine = crate::whole_machine();
    let dir = crate::scratch("bridge-remote");
    let hosts = match Hosts::netns() {
        Ok(h) => h,
        Err(e) => panic!("cannot make two network namespaces (needs root, iproute2): {e}"),
    };
    let run_id = unique("brrem");
    let port = 7447;
    let bridge_a = bridge(
        &hosts.a,
        &run_id,
        &zenoh_config(&dir, "a.json5", true, &hosts.a.addr, port),
    );
    let bridge_b = bridge(
        &hosts.b,
        &run_id,
        &zenoh_config(&dir, "b.json5", false, &hosts.a.addr, port),
    );
    let record = dir.join("remote.mcap");
    let mut launch = start(
        &hosts.a,
        &args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--run-id",
            &run_id,
            "--duration-s",
            "22",
            "--record",
            &record.display().to_string(),
            "--remote",
            "axle2",
            "--set",
            "realtime.startup_ms=3000",
        ]),
    );
    let remote = RemoteAxle::start(&mut launch, &hosts);
    let (cut_ns, restored_ns) = cut_link(&hosts, remote.epoch_ns);
    let out = wait_with_timeout(launch, Duration::from_secs(60));
    let _ = remote.reader.join();
    let rest: Vec<String> = remote.stderr.try_iter().collect();
    let v: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("launch: no JSON ({e}): {}", rest.join("\n")));
    let axle_out = wait_with_timeout(remote.axle, Duration::from_secs(10));
    let axle_report: Value = serde_json::from_slice(&axle_out.stdout).unwrap_or(Value::Null);
    let (a, b) = (stop(bridge_a, "bridge A"), stop(bridge_b, "bridge B"));

    assert_eq!(v["outcome"], "completed", "{v}\n{}", rest.join("\n"));
    assert_eq!(axle_out.status.code(), Some(0), "{}", stderr(&axle_out));
    assert_eq!(axle_report["completed"], true, "{axle_report}");
    assert!(messages(&b, "from_zenoh", "sensors/1") > 10_000, "{b}");
    assert!(messages(&a, "from_zenoh", "torque/1") > 10_000, "{a}");
    assert!(messages(&a, "from_zenoh", "timing/axle2") > 10_000, "{a}");

    // The recording on host A holds the plant's watchdog: axle 2 braked during the cut, and
    // released after it.
    let (events, mut local_ages, mut remote_ages) = recorded_cut(&record, cut_ns, restored_ns);
    let at = |kind: &str, node: &str, after: u64| {
        events
            .iter()
            .filter(|e| e["kind"] == kind && e["node"] == node)
            .filter_map(|e| e["time_ns"].as_u64())
            .find(|t| *t >= after)
    };
    let Some(braked) = at("safe_stop", "axle2", cut_ns) else {
        panic!("no safe stop of axle2 after the cut: {events:?}");
    };
    let Some(released) = at("recovered", "axle2", restored_ns) else {
        panic!("no recovery of axle2 after the link came back: {events:?}");
    };
    assert!(
        braked < restored_ns,
        "the safe stop came only after the link was back"
    );
    let (local50, local99) = data_age(&v, "axle1");
    let (remote50, remote99) = data_age(&v, "axle2");
    let (l, r) = (percentiles(&mut local_ages), percentiles(&mut remote_ages));
    eprintln!(
        "remote axle: converged {} (t5cm {}); data age p50/p99 over the whole run \
         {remote50:.0}/{remote99:.0} us over the bridge vs {local50:.0}/{local99:.0} us local; \
         outside the cut p50/p90/p99/max {:.0}/{:.0}/{:.0}/{:.0} us vs {:.0}/{:.0}/{:.0}/{:.0} us; \
         link cut: safe stop {:.1} ms after, recovery {:.1} ms after it came back",
        v["converged"],
        v["time_to_5cm_s"],
        r[0],
        r[1],
        r[2],
        r[3],
        l[0],
        l[1],
        l[2],
        l[3],
        (braked - cut_ns) as f64 / 1e6,
        (released - restored_ns) as f64 / 1e6,
    );
    // O within 5 cm for good (the whole-train verdict also wants the heading within 0.1 rad,
    // which the paper's two-axle law holds only narrowly: see launch.rs).
    let f = &v["final"];
    let o = f["actual_x_m"]
        .as_f64()
        .unwrap_or(1.0)
        .hypot(f["actual_y_m"].as_f64().unwrap_or(1.0));
    assert!(
        o < 0.05 && v["time_to_5cm_s"].is_number(),
        "the loop over the bridge converged: {v}"
    );
    assert!(remote50 > local50, "the bridge adds to the data age");
    let _ = std::fs::remove_dir_all(&dir);
}
