//! Two "hosts" on this machine, for what crosses a bridge: each has its own iceoryx2 (a private
//! mount namespace with its own `/dev/shm` and `/tmp/iceoryx2`, so the two sides share no
//! shared memory), and, over a network, its own network namespace, joined to the other by a veth
//! pair. Host A may be this machine itself (its iceoryx2 and network), so that tests can listen
//! in on it.
//!
//! Host B may also have its own clock: a time namespace whose CLOCK_MONOTONIC reads a fixed
//! offset more than this machine's (`unshare --time --monotonic`), as two computers' clocks do.
//!
//! Made with `ip netns`, `unshare` and `nsenter` (iproute2 and util-linux), as root; removed on
//! drop. Shared by the integration tests and `benches/bridge.rs`.

#![allow(dead_code)]

use std::io;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// One host: a process that holds its namespaces, which every command of the host enters.
pub struct Host {
    /// The holder (`sleep`, or `unshare` over it when the host has its own clock), or none for
    /// this machine itself.
    holder: Option<Child>,
    /// The process whose namespaces the host's commands enter (the `sleep`).
    target: u32,
    /// The host has its own time namespace.
    own_clock: bool,
    /// Its address on the link between the two hosts.
    pub addr: String,
}

impl Host {
    /// `program` run in this host's namespaces, in the current directory.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        match &self.holder {
            None => Command::new(program),
            Some(_) => {
                let mut cmd = Command::new("nsenter");
                let cwd = std::env::current_dir().unwrap_or_else(|_| "/".into());
                cmd.arg("-t")
                    .arg(self.target.to_string())
                    .arg("-m")
                    .arg("-n");
                if self.own_clock {
                    cmd.arg("-T");
                }
                cmd.arg(format!("--wd={}", cwd.display()))
                    .arg("--")
                    .arg(program);
                cmd
            }
        }
    }
}

/// Two hosts and the link between them.
pub struct Hosts {
    /// The first host.
    pub a: Host,
    /// The second host, always with its own iceoryx2.
    pub b: Host,
    /// The network namespaces made (removed on drop).
    netns: Vec<String>,
    /// Host A's end of the veth pair, when there is one.
    link: Option<(String, String)>,
}

static NEXT: AtomicU32 = AtomicU32::new(0);

fn run(cmd: &mut Command) -> io::Result<()> {
    let out = cmd.stdin(Stdio::null()).output()?;
    if out.status.success() {
        Ok(())
    } else {
        Err(io::Error::other(format!(
            "{cmd:?}: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )))
    }
}

/// A holder process in a private mount namespace with its own iceoryx2 directories, inside
/// network namespace `netns` (or this machine's network), and with its CLOCK_MONOTONIC
/// `monotonic_s` seconds ahead of this machine's when given; and the process to enter (the
/// holder's `sleep`: a time namespace is its creator's children's).
fn holder(
    netns: Option<&str>,
    own_iceoryx2: bool,
    monotonic_s: Option<i64>,
) -> io::Result<(Child, u32)> {
    let script = if own_iceoryx2 {
        "mount -t tmpfs tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 && \
         mount -t tmpfs tmpfs /tmp/iceoryx2 && exec sleep 100000"
    } else {
        "exec sleep 100000"
    };
    let mut cmd = match netns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]);
            c.arg("unshare");
            c
        }
        None => Command::new("unshare"),
    };
    cmd.args(["--mount", "--propagation", "private"]);
    if let Some(s) = monotonic_s {
        cmd.args(["--time", "--monotonic", &s.to_string(), "--fork"]);
    }
    cmd.args(["sh", "-c", script])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    let child = cmd.spawn()?;
    // The mounts are made once the holder sleeps: wait for its shared memory to differ.
    let began = Instant::now();
    let ours = std::fs::read_link("/proc/self/ns/mnt")?;
    loop {
        let target = match monotonic_s {
            None => Some(child.id()),
            Some(_) => std::fs::read_to_string(format!("/proc/{0}/task/{0}/children", child.id()))
                .ok()
                .and_then(|c| c.split_whitespace().next()?.parse::<u32>().ok()),
        };
        if let Some(target) = target {
            let theirs = std::fs::read_link(format!("/proc/{target}/ns/mnt"));
            let comm = std::fs::read_to_string(format!("/proc/{target}/comm"));
            if theirs.is_ok_and(|t| t != ours) && comm.is_ok_and(|c| c.trim() == "sleep") {
                return Ok((child, target));
            }
        }
        if began.elapsed() > Duration::from_secs(10) {
            return Err(io::Error::other("the namespace holder did not start"));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The tools the hosts are made with, `ip` (iproute2) and `unshare`/`nsenter` (util-linux):
/// installed with apt the first time a test needs them and finds one missing (under a file lock,
/// so parallel tests and test runs do not race), as the Python readers are. A fresh Debian
/// machine needs only root and its package mirror.
fn provision_tools() -> io::Result<()> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    let have = || {
        ["ip", "unshare", "nsenter"].iter().all(|tool| {
            Command::new("sh")
                .args(["-c", &format!("command -v {tool}")])
                .stdout(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
    };
    let done = DONE.get_or_init(|| {
        if have() {
            return Ok(());
        }
        let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("target");
        let _ = std::fs::create_dir_all(&target);
        let lock =
            std::fs::File::create(target.join("host-tools.lock")).map_err(|e| e.to_string())?;
        lock.lock().map_err(|e| e.to_string())?;
        if have() {
            return Ok(());
        }
        let apt = "apt-get update -qq && apt-get install -y -qq iproute2 util-linux";
        let out = Command::new("sh")
            .args(["-c", apt])
            .output()
            .map_err(|e| e.to_string())?;
        if !out.status.success() || !have() {
            return Err(format!(
                "the bridge tests need ip (iproute2) and unshare/nsenter (util-linux), and `{apt}` \
                 failed: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        Ok(())
    });
    done.clone().map_err(io::Error::other)
}

impl Hosts {
    /// Host A is this machine; host B has its own iceoryx2 and shares the loopback network.
    pub fn loopback() -> io::Result<Self> {
        provision_tools()?;
        let (holder, target) = holder(None, true, None)?;
        Ok(Self {
            a: Host {
                holder: None,
                target: 0,
                own_clock: false,
                addr: "127.0.0.1".into(),
            },
            b: Host {
                holder: Some(holder),
                target,
                own_clock: false,
                addr: "127.0.0.1".into(),
            },
            netns: Vec::new(),
            link: None,
        })
    }

    /// Two network namespaces joined by a veth pair (10.231.N.1 and .2). Host A keeps this
    /// machine's iceoryx2 (a test can listen in on it); host B has its own.
    pub fn netns() -> io::Result<Self> {
        Self::netns_with_clock(None)
    }

    /// [`Self::netns`], host B's CLOCK_MONOTONIC `monotonic_s` seconds ahead of host A's when
    /// given.
    pub fn netns_with_clock(monotonic_s: Option<i64>) -> io::Result<Self> {
        provision_tools()?;
        let n = (std::process::id() + NEXT.fetch_add(1, Ordering::Relaxed)) % 250;
        let tag = format!("{}{n}", std::process::id() % 1000);
        let (ns_a, ns_b) = (format!("cfmmr-{tag}-a"), format!("cfmmr-{tag}-b"));
        let (veth_a, veth_b) = (format!("cva{tag}"), format!("cvb{tag}"));
        let (addr_a, addr_b) = (format!("10.231.{n}.1"), format!("10.231.{n}.2"));
        let mut hosts = Self {
            a: Host {
                holder: None,
                target: 0,
                own_clock: false,
                addr: addr_a.clone(),
            },
            b: Host {
                holder: None,
                target: 0,
                own_clock: monotonic_s.is_some(),
                addr: addr_b.clone(),
            },
            netns: Vec::new(),
            link: None,
        };
        for ns in [&ns_a, &ns_b] {
            run(Command::new("ip").args(["netns", "add", ns]))?;
            hosts.netns.push(ns.clone());
        }
        run(Command::new("ip").args([
            "link", "add", &veth_a, "netns", &ns_a, "type", "veth", "peer", "name", &veth_b,
            "netns", &ns_b,
        ]))?;
        for (ns, veth, addr) in [(&ns_a, &veth_a, &addr_a), (&ns_b, &veth_b, &addr_b)] {
            run(Command::new("ip").args([
                "-n",
                ns,
                "addr",
                "add",
                &format!("{addr}/24"),
                "dev",
                veth,
            ]))?;
            run(Command::new("ip").args(["-n", ns, "link", "set", veth, "up"]))?;
            run(Command::new("ip").args(["-n", ns, "link", "set", "lo", "up"]))?;
        }
        hosts.link = Some((ns_a.clone(), veth_a));
        let (a, target_a) = holder(Some(&ns_a), false, None)?;
        (hosts.a.holder, hosts.a.target) = (Some(a), target_a);
        let (b, target_b) = holder(Some(&ns_b), true, monotonic_s)?;
        (hosts.b.holder, hosts.b.target) = (Some(b), target_b);
        Ok(hosts)
    }

    /// Takes the link down (`up == false`) or brings it back.
    pub fn set_link(&self, up: bool) -> io::Result<()> {
        let Some((ns, veth)) = &self.link else {
            return Err(io::Error::other("loopback hosts have no link to cut"));
        };
        let state = if up { "up" } else { "down" };
        run(Command::new("ip").args(["-n", ns, "link", "set", veth, state]))
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for host in [&mut self.a, &mut self.b] {
            if let Some(h) = host.holder.as_mut() {
                // The sleep first: an `unshare --fork` over it leaves it running when killed.
                if host.target != h.id() {
                    cfmmr_runtime::rt::send_signal(host.target, libc::SIGKILL);
                }
                let _ = h.kill();
                let _ = h.wait();
            }
        }
        for ns in &self.netns {
            let _ = run(Command::new("ip").args(["netns", "del", ns]));
        }
    }
}

/// Writes a Zenoh config that listens on `tcp/ADDR:PORT` (`listen`) or connects to it, with
/// scouting off (the peers are named, as across a real network).
pub fn zenoh_config(
    dir: &Path,
    name: &str,
    listen: bool,
    addr: &str,
    port: u16,
) -> std::path::PathBuf {
    let role = if listen { "listen" } else { "connect" };
    let text = format!(
        r#"{{ mode: "peer", {role}: {{ endpoints: ["tcp/{addr}:{port}"] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
    );
    let path = dir.join(name);
    if let Err(e) = std::fs::write(&path, text) {
        panic!("cannot write {}: {e}", path.display());
    }
    path
}

/// CPU time process `pid` has used (s): utime + stime of `/proc/<pid>/stat`, in 100 Hz ticks.
pub fn cpu_s(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1.to_owned();
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(0.0)
}
