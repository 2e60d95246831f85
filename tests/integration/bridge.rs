//! `cfmmr bridge` between two hosts on this machine (`hosts.rs`: private iceoryx2 each, and
//! two network namespaces for the remote controller): a replay on host B reaches host A byte
//! for byte and nothing echoes back; an axle controller on host B closes the loop of a real-time
//! run on host A, and when the test cuts the link the plant's watchdog brakes that axle and
//! releases it once the link is back.

use crate::hosts::{Host, Hosts, zenoh_config};
use crate::launch::{args, scout_arg, unique, wait_with_timeout};
use crate::stderr;
use cfmmr_runtime::rt::now_ns;
use cfmmr_runtime::wire::{LoopTiming, SensorSample, TorqueCommand, TruthSample, WireMessage};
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
    // Samples that came before bridge A had heard from B's clock were dropped and counted.
    let no_clock = a["from_zenoh"]["truth"]["no_clock"].as_u64().unwrap_or(0);
    eprintln!(
        "bridge, loopback: {} of 1000 truth steps in {:.1} s; bridge B sent {sent} truth \
         ({unmatched} before bridge A had subscribed), bridge A received {received} ({no_clock} \
         before it knew B's clock); {compared} samples compared",
        seen.len(),
        began.elapsed().as_secs_f64(),
    );
    // What bridge B put while a subscriber matched, bridge A received (the replay stopped first).
    assert!(
        (received + unmatched + no_clock) as f64 >= 0.95 * sent as f64,
        "sent {sent}, unmatched {unmatched}, received {received}, no clock {no_clock}"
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

/// A 22 s real-time launch of the scout on `host`, recorded to `record`, its axle 2 left to
/// another host.
fn launch_remote(host: &Host, run_id: &str, record: &Path) -> Child {
    start(
        host,
        &args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--run-id",
            run_id,
            "--duration-s",
            "22",
            "--record",
            &record.display().to_string(),
            "--remote",
            "axle2",
            "--set",
            "realtime.startup_ms=3000",
        ]),
    )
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
        Self::start_with(launch, hosts, true)
    }

    /// [`Self::start`]; `mapped` false: without its `--epoch-clock bridge` (the epoch taken
    /// as given, on host A's clock).
    fn start_with(launch: &mut std::process::Child, hosts: &Hosts, mapped: bool) -> Self {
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
        let mut words: Vec<String> = command.split_whitespace().map(str::to_owned).collect();
        if !mapped && let Some(i) = words.iter().position(|w| w == "--epoch-clock") {
            words.drain(i..i + 2);
        }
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
    let mut launch = launch_remote(&hosts.a, &run_id, &record);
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

/// What one run with a remote axle gave.
struct RemoteRun {
    launch: Value,
    axle: Value,
    bridge_a: Value,
    bridge_b: Value,
    /// Axle 2's data age at actuation in the recording (us), p50 and p99.
    age: [f64; 2],
    /// How far each of axle 2's torques' stamps lies from the nearest stamp of a plant sample,
    /// in the recording on host A (ns): a torque carries the older of its sensor sample's and
    /// its reference's stamps, both the plant's, so this is the error the two clock mappings
    /// (host A to B, then B to A) add to its data age, up to half a plant period. Zero when
    /// stamps cross unchanged.
    echo_error_ns: Vec<u64>,
    /// The recording's `timing/axle2` stamps that lie outside the plant's first and last truth
    /// stamps (the remote loop's times put on host A's clock).
    timing_outside: usize,
    timing_total: usize,
    /// The recording's `clock` samples (bridge A's estimates of host B's clock).
    clocks: Vec<cfmmr_runtime::wire::ClockOffset>,
}

/// A real-time run on host A whose axle 2 runs on host B (over the bridges), host B's clock
/// `monotonic_s` ahead when given; `mapped` false: the bridges pass stamps as they are and the
/// remote axle takes the epoch as given, as before the clocks were mapped.
fn remote_run(dir: &Path, tag: &str, monotonic_s: Option<i64>, mapped: bool) -> RemoteRun {
    let hosts = match Hosts::netns_with_clock(monotonic_s) {
        Ok(h) => h,
        Err(e) => panic!("cannot make two hosts (needs root, iproute2, util-linux): {e}"),
    };
    let run_id = unique(tag);
    let port = 7447;
    let bridge_with = |host: &Host, listen: bool| {
        let config = zenoh_config(
            dir,
            &format!("{tag}-{listen}.json5"),
            listen,
            &hosts.a.addr,
            port,
        );
        let config = config.display().to_string();
        let mut words = vec![
            "bridge",
            "--prefix",
            &run_id,
            "--zenoh-config",
            &config,
            "--json",
        ];
        if !mapped {
            words.push("--no-clock-map");
        }
        start(host, &args(&words))
    };
    let bridge_a = bridge_with(&hosts.a, true);
    let bridge_b = bridge_with(&hosts.b, false);
    let record = dir.join(format!("{tag}.mcap"));
    let mut launch = launch_remote(&hosts.a, &run_id, &record);
    let remote = RemoteAxle::start_with(&mut launch, &hosts, mapped);
    let out = wait_with_timeout(launch, Duration::from_secs(60));
    let _ = remote.reader.join();
    let rest: Vec<String> = remote.stderr.try_iter().collect();
    let launch: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("launch: no JSON ({e}): {}", rest.join("\n")));
    let axle_out = wait_with_timeout(remote.axle, Duration::from_secs(30));
    let axle: Value = serde_json::from_slice(&axle_out.stdout).unwrap_or_else(|_| {
        serde_json::json!({ "stdout": String::from_utf8_lossy(&axle_out.stdout), "stderr": stderr(&axle_out) })
    });
    let (bridge_a, bridge_b) = (stop(bridge_a, "bridge A"), stop(bridge_b, "bridge B"));
    let (mut ages, mut timing, mut clocks) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sensed, mut torques) = (BTreeSet::new(), Vec::new());
    let mut truth_span = (u64::MAX, 0);
    let scan = cfmmr_telemetry::read::read_log(&record, |m| match m.channel.topic.as_str() {
        "truth" => {
            if let Some(t) = TruthSample::from_cdr(m.data) {
                truth_span = (truth_span.0.min(t.stamp_ns), truth_span.1.max(t.stamp_ns));
                if t.data_age_ns[1] > 0 && t.safe_stop_mask == 0 {
                    ages.push(t.data_age_ns[1] as f64 / 1e3);
                }
            }
        }
        "sensors/1" => sensed.extend(SensorSample::from_cdr(m.data).map(|s| s.stamp_ns)),
        "torque/1" => torques.extend(TorqueCommand::from_cdr(m.data).map(|t| t.stamp_ns)),
        "timing/axle2" => timing.extend(LoopTiming::from_cdr(m.data).map(|t| t.stamp_ns)),
        "clock" => clocks.extend(cfmmr_runtime::wire::ClockOffset::from_cdr(m.data)),
        _ => {}
    });
    assert!(scan.is_ok(), "{scan:?}");
    let p = percentiles(&mut ages);
    RemoteRun {
        launch,
        axle,
        bridge_a,
        bridge_b,
        age: [p[0], p[2]],
        echo_error_ns: torques
            .iter()
            .filter_map(|t| {
                let below = sensed.range(..=*t).next_back().map(|s| t - s);
                let above = sensed.range(*t..).next().map(|s| s - t);
                below.into_iter().chain(above).min()
            })
            .collect(),
        timing_outside: timing
            .iter()
            .filter(|s| **s < truth_span.0 || **s > truth_span.1)
            .count(),
        timing_total: timing.len(),
        clocks,
    }
}

/// The median of `v`.
fn median(v: &[u64]) -> Option<u64> {
    let mut v = v.to_vec();
    v.sort_unstable();
    v.get(v.len() / 2).copied()
}

/// What a user asks of a run with a remote axle: it completed, the remote axle ran to the end,
/// O came within 5 cm, axle 2's data ages are those of one clock to within 1 ms (its torques'
/// stamps a median of less than 0.4 ms from a plant stamp on host A's clock, which is as far
/// as this can tell: data ages themselves fall on one plant period or the next from run to
/// run, whatever the clocks), and its loop's times lie within the run on host A's clock.
fn judge(run: &RemoteRun) -> Result<(), String> {
    let v = &run.launch;
    if v["outcome"] != "completed" {
        return Err(format!("outcome {}", v["outcome"]));
    }
    if run.axle["completed"] != true {
        return Err(format!("the remote axle did not complete: {}", run.axle));
    }
    let f = &v["final"];
    let o = f["actual_x_m"]
        .as_f64()
        .unwrap_or(1.0)
        .hypot(f["actual_y_m"].as_f64().unwrap_or(1.0));
    if o >= 0.05 {
        return Err(format!("O ended {o:.3} m from the target"));
    }
    let echo = median(&run.echo_error_ns);
    if run.echo_error_ns.len() < 10_000 || echo.is_none_or(|e| e >= 400_000) {
        return Err(format!(
            "{} of axle 2's torques traced, their stamps a median {echo:?} \
             ns from a plant sample's",
            run.echo_error_ns.len()
        ));
    }
    if run.age[1].is_nan() || run.age[1] >= 50_000.0 {
        return Err(format!("axle 2's data age p99 {:.0} us", run.age[1]));
    }
    if run.timing_total == 0 || run.timing_outside * 100 > run.timing_total {
        return Err(format!(
            "{} of {} of axle 2's loop times lie outside the run on host A's clock",
            run.timing_outside, run.timing_total
        ));
    }
    Ok(())
}

#[test]
fn a_remote_axle_on_a_clock_37_s_ahead_takes_part_with_the_clocks_mapped_and_fails_without() {
    let _machine = crate::whole_machine();
    let dir = crate::scratch("bridge-clock");
    let same = remote_run(&dir, "brclk0", None, true);
    let ahead = remote_run(&dir, "brclk37", Some(37), true);
    let unmapped = remote_run(&dir, "brclk37u", Some(37), false);
    let clock = |r: &Value| {
        r["clocks"]
            .as_object()
            .and_then(|c| c.values().next().cloned())
    };
    let (clock_a, clock_b) = (clock(&ahead.bridge_a), clock(&ahead.bridge_b));
    let worst = |r: &RemoteRun| median(&r.echo_error_ns).unwrap_or(u64::MAX);
    eprintln!(
        "clock across hosts: data age of the remote axle p50/p99 {:.0}/{:.0} us with one clock \
         (torque stamps a median {} ns off a plant stamp), {:.0}/{:.0} us 37 s ahead and \
         mapped ({} ns off); bridge A's estimate of B {clock_a:?}, B's of A {clock_b:?}; \
         unmapped: {:?}",
        same.age[0],
        same.age[1],
        worst(&same),
        ahead.age[0],
        ahead.age[1],
        worst(&ahead),
        judge(&unmapped).err()
    );
    if let Err(e) = judge(&same) {
        panic!("with one clock: {e}\n{}", same.launch);
    }
    assert_eq!(worst(&same), 0, "on one clock, stamps cross unchanged");
    if let Err(e) = judge(&ahead) {
        panic!(
            "37 s ahead, mapped: {e}\n{}\n{}",
            ahead.launch, ahead.bridge_b
        );
    }
    assert!(
        judge(&unmapped).is_err(),
        "without the mapping the run should not hold: {}",
        unmapped.launch
    );
    // Each bridge measured the other's clock: B reads 37 s more than A, within the uncertainty.
    let offset = |c: &Option<Value>| {
        let c = c.clone().unwrap_or(Value::Null);
        (
            c["offset_ns"].as_i64(),
            c["uncertainty_ns"].as_u64(),
            c["run_host"].clone(),
        )
    };
    for (c, sign, run_host) in [(&clock_a, 1, false), (&clock_b, -1, true)] {
        let (Some(off), Some(u), host) = offset(c) else {
            panic!("no clock estimate: {c:?}");
        };
        assert!(
            (off - sign * 37_000_000_000).unsigned_abs() <= u.max(1) && u < 2_000_000,
            "{c:?}"
        );
        assert_eq!(host, run_host, "{c:?}");
    }
    // The recording holds bridge A's estimates.
    assert!(!ahead.clocks.is_empty(), "no clock in the recording");
    assert!(
        ahead
            .clocks
            .iter()
            .all(|c| (c.offset_ns - 37_000_000_000).unsigned_abs() <= c.uncertainty_ns.max(1)),
        "{:?}",
        ahead.clocks.first()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
