//! `kairos demo --hosts 2`: the same loop across two hosts on one machine. Host a (network
//! namespace, its own root and so its own iceoryx2 prefix and files) runs the sensor and the
//! actuator — the plant's board — and host b the controller; a `kairos link` on each carries
//! the run's crossing services over zenoh on the veth pair between them (src/demo/netns.rs,
//! tunnel/src/lib.rs, docs/hosts.md). The report is the demo's, plus `hosts` (what each
//! host's roles sent and received) and `network` (what crossed the wire, and the hop's share
//! of the latency).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use kairos_core::{RunConfig, Setup};
use kairos_link::hosts::{Flow, LinkReport};
use kairos_link::RunScope;
use serde::{Deserialize, Serialize};

use super::faults::{Fault, NetFault, Restart};
use super::netns::{Netns, ADDR_A};
use super::report::{self, Count, RunReport};
use super::spawn::{self, Output, Placement};
use super::{supervisor, traces, Plan};
use crate::options::link_err;
use kairos_link::stats::{DurationHistogram, Percentiles};

/// The zenoh port host a's link listens on (the baseline run takes the next one).
pub const PORT: u16 = 7447;

/// The two hosts of a demo: their namespaces, roots and shared memory.
pub struct Hosts {
    /// The namespaces and their veth pair.
    pub ns: Netns,
    /// Each host's root (its own iceoryx2 root path).
    pub roots: [PathBuf; 2],
    /// Each host's /dev/shm: a tmpfs of its own.
    pub shm: [PathBuf; 2],
}

impl Hosts {
    /// Make the two hosts of demo `id` under `root`: `root/hosts-<id>/{a,b}` (roots) and
    /// `{a,b}-shm` (their /dev/shm).
    pub fn create(root: &Path, id: &str) -> Result<Hosts> {
        let base = root.join(format!("hosts-{id}"));
        let roots = [base.join("a"), base.join("b")];
        let shm = [base.join("a-shm"), base.join("b-shm")];
        for r in &roots {
            kairos_link::root::check_root(r).map_err(link_err)?;
        }
        let ns = Netns::create("d")?;
        let hosts = Hosts { ns, roots, shm };
        for d in &hosts.shm {
            super::netns::mount_shm(d)?;
        }
        Ok(hosts)
    }

    /// Where the roles and links of each host run.
    pub fn placement(&self) -> Placement {
        Placement {
            roots: self.roots.clone(),
            netns: self.ns.names.clone(),
            shm: self.shm.clone(),
        }
    }

    /// Remove what run `scope` left in host `h`'s shared memory; how many files.
    fn cleanup_shm(&self, h: usize, scope: &RunScope) -> usize {
        let Ok(rd) = std::fs::read_dir(&self.shm[h]) else {
            return 0;
        };
        rd.flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(scope.prefix()))
            .filter(|e| std::fs::remove_file(e.path()).is_ok())
            .count()
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for d in &self.shm {
            super::netns::unmount_shm(d);
        }
        for r in &self.roots {
            let _ = std::fs::remove_dir(r);
        }
        if let Some(base) = self.roots[0].parent() {
            let _ = std::fs::remove_dir(base);
        }
    }
}

/// What one host's roles sent and received, and its link.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HostReport {
    /// "a" or "b".
    pub name: String,
    /// Its network namespace.
    pub namespace: String,
    /// Its address on the veth pair.
    pub address: String,
    /// The roles it ran.
    pub roles: Vec<String>,
    /// Per service, what this host's roles sent and received.
    pub messages: BTreeMap<String, Count>,
    /// Its link's frames per service, each way.
    pub link: BTreeMap<String, Flow>,
    /// Its link's CPU time, s.
    pub link_cpu_s: Option<f64>,
    /// What its link reported going wrong.
    pub link_errors: Vec<String>,
}

/// What a run across two hosts adds to the demo's report.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Hosted {
    /// Each host's roles' messages and its link.
    pub hosts: Vec<HostReport>,
    /// What crossed the network (null when a link gave no report).
    pub network: Option<NetworkReport>,
    /// The network faults injected, and when the loop went safe and resumed.
    pub net_faults: Vec<NetFaultRecord>,
}

/// One service across the network.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Crossing {
    /// Frames the sending host's link put on the network.
    pub sent: u64,
    /// Frames the other host's link took off it.
    pub received: u64,
    /// sent − received.
    pub lost: u64,
}

/// What crossed the network.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct NetworkReport {
    /// Samples, commands and schedules that crossed (received by the other link).
    pub messages: u64,
    /// Bytes of every frame both ways (kairos's payloads as the tunnel sends them).
    pub bytes: u64,
    /// Bytes on the veth pair both ways: TCP/IP, zenoh's framing and its keep-alives included.
    pub wire_bytes: Option<u64>,
    /// Per service.
    pub services: BTreeMap<String, Crossing>,
    /// Frames lost in all (null when host a's link was restarted: what the killed one had
    /// carried went with it, so the two links' counts no longer meet).
    pub lost: Option<u64>,
    /// The network's share of each sample's loop: host a's link sending the sample to it
    /// receiving the command, less host b's link receiving the sample to it sending the
    /// command (each difference on one host's clock).
    pub latency_us: Option<Percentiles>,
    /// Host b's share: its link receiving the sample to sending the command (its two
    /// shared-memory hops and the controller's step).
    pub host_b_us: Option<Percentiles>,
    /// Host a's link taking the sample from the sensor (a shared-memory hop).
    pub sensor_to_link_us: Option<Percentiles>,
    /// Host a's link was killed and restarted (`--fault kill-link@T`): its counts are the
    /// restarted link's only, what the killed one carried went with it.
    pub link_a_restarted: bool,
}

/// A link process and what it printed.
struct LinkProc {
    child: Child,
    out: Output,
}

fn start_link(sp: &spawn::Spawner, hosts: &Hosts, h: usize, port: u16) -> Result<LinkProc> {
    start_link_in(sp, &hosts.placement(), h, port)
}

/// Start host `h`'s link of `sp`'s run: host a listens on `port`, host b connects to it.
fn start_link_in(sp: &spawn::Spawner, place: &Placement, h: usize, port: u16) -> Result<LinkProc> {
    let (netns, roots, shm) = (&place.netns, &place.roots, &place.shm);
    let exe = std::env::current_exe().context("cannot find the kairos executable")?;
    let mut cmd = spawn::supervised_command(&exe);
    let ep = format!("tcp/{ADDR_A}:{port}");
    cmd.arg("link")
        .args(["--run-id", &sp.run_id, "--host", ["a", "b"][h]])
        .arg("--root")
        .arg(&roots[h])
        .args([["--listen", "--connect"][h], &ep]);
    super::netns::enter(&mut cmd, &netns[h], &shm[h])?;
    cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = cmd.spawn().context("cannot start kairos link")?;
    let out = Output::read(&mut child);
    Ok(LinkProc { child, out })
}

/// Stop a link (SIGTERM, then SIGKILL after `grace`) and read its report.
fn stop_link(mut l: LinkProc, grace: Duration) -> (Option<LinkReport>, String) {
    let t0 = Instant::now();
    let mut termed = false;
    while matches!(l.child.try_wait(), Ok(None)) {
        if t0.elapsed() > grace {
            let _ = l.child.kill();
            break;
        }
        if !termed && t0.elapsed() > grace / 4 {
            // SAFETY: signalling our own child.
            unsafe { libc::kill(l.child.id() as i32, libc::SIGTERM) };
            termed = true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = l.child.wait();
    let (out, err) = l.out.take();
    let report = out
        .lines()
        .rev()
        .find_map(|s| serde_json::from_str::<LinkReport>(s).ok());
    (report, err)
}

/// What happened to the network, as recorded by the fault thread.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct NetFaultRecord {
    /// "link-down" or "kill-link".
    pub what: String,
    /// Plant time it began, s.
    pub at_s: Option<f64>,
    /// Plant time the link was back (up again, or the link process restarted), s.
    pub back_at_s: Option<f64>,
    /// Plant time the actuator went safe after it (its deadline), s.
    pub safe_state_at_s: Option<f64>,
    /// Plant time the first command after it was applied (the safe state's end), s.
    pub resumed_at_s: Option<f64>,
}

/// Host `h`'s messages: what its roles sent and received, per service.
fn host_messages(m: &report::Messages, h: usize) -> BTreeMap<String, Count> {
    let only = |sent: bool, received: bool, c: Count| Count {
        sent: if sent { c.sent } else { Some(0) },
        received: if received { c.received } else { Some(0) },
        skipped: if received { c.skipped } else { Some(0) },
    };
    let mut out = BTreeMap::new();
    // Host a: the sensor sends samples and receives schedules, the actuator receives
    // commands; plant and tick stay on it. Host b: the controller's side of the three.
    let (a, b) = (h == 0, h == 1);
    out.insert("sample".into(), only(a, b, m.sample));
    out.insert("command".into(), only(b, a, m.command));
    out.insert("schedule".into(), only(b, a, m.schedule));
    if a {
        out.insert("plant".into(), m.plant);
        out.insert("tick".into(), m.tick);
    }
    out
}

/// Percentiles of durations in ns (None when there are none).
fn pct(v: impl IntoIterator<Item = u64>) -> Option<Percentiles> {
    let mut h = DurationHistogram::default();
    v.into_iter().for_each(|ns| h.record_ns(ns));
    h.summary()
}

/// What crossed, from the two links' reports (a: host a's, b: host b's).
fn network(a: &LinkReport, b: &LinkReport, wire: Option<u64>) -> NetworkReport {
    let mut n = NetworkReport {
        wire_bytes: wire,
        ..Default::default()
    };
    let flow = |r: &LinkReport, s: &str| r.services.get(s).copied().unwrap_or_default();
    for s in kairos_link::hosts::CROSSING {
        let (fa, fb) = (flow(a, s), flow(b, s));
        n.bytes += fa.tx_bytes + fb.tx_bytes;
        // The direction is the service's: samples go a → b, commands and schedules b → a.
        let (sent, received) = match s.starts_with(kairos_link::names::SAMPLE) {
            true => (fa.tx_frames, fb.rx_frames),
            false => (fb.tx_frames, fa.rx_frames),
        };
        let c = Crossing {
            sent,
            received,
            lost: sent.saturating_sub(received),
        };
        *n.lost.get_or_insert(0) += c.lost;
        n.messages += received;
        n.services.insert(s.trim_start_matches("kairos/").to_string(), c);
    }
    let (sa, sb) = (&a.stamps, &b.stamps);
    let mut net = Vec::new();
    let mut host_b = Vec::new();
    for (k, out_a) in &sa.sample_out {
        let (Some(in_a), Some(in_b), Some(out_b)) = (sa.command_in.get(k), sb.sample_in.get(k), sb.command_out.get(k))
        else {
            continue;
        };
        let round = in_a.saturating_sub(*out_a);
        let there = out_b.saturating_sub(*in_b);
        net.push(round.saturating_sub(there));
        host_b.push(there);
    }
    n.latency_us = pct(net);
    n.host_b_us = pct(host_b);
    n.sensor_to_link_us = pct(sa.sensor_hop_ns.iter().copied());
    n
}

/// The other host's and this host's report of one run, joined into the demo's.
fn add_hosts(rep: &mut RunReport, hosts: &Hosts, links: [(Option<LinkReport>, String); 2], wire: Option<u64>) {
    let mut out = Vec::new();
    for (h, (link, err)) in links.iter().enumerate() {
        let roles = crate::cmd::role::Role::ALL
            .iter()
            .filter(|r| Placement::host(**r) == h)
            .map(|r| r.name().to_string())
            .collect();
        let mut link_errors = link.as_ref().map(|l| l.errors.clone()).unwrap_or_default();
        if link.is_none() {
            link_errors.push(format!("the link of host {} printed no report", ["a", "b"][h]));
        }
        // What the link (iceoryx2's tunnel, zenoh) warned of on its way (frame traces aside).
        let said = err
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with(kairos_link::hosts::TRACE));
        link_errors.extend(said.take(20).map(String::from));
        if let Ok(dir) = std::env::var("KAIROS_LINK_DEBUG") {
            let _ = std::fs::write(format!("{dir}/link-{h}.log"), err);
        }
        out.push(HostReport {
            name: ["a", "b"][h].into(),
            namespace: hosts.ns.names[h].clone(),
            address: [super::netns::ADDR_A, super::netns::ADDR_B][h].into(),
            roles,
            messages: host_messages(&rep.messages, h),
            link: link.as_ref().map(|l| l.services.clone()).unwrap_or_default(),
            link_cpu_s: link.as_ref().map(|l| l.cpu_s),
            link_errors,
        });
    }
    let network = match &links {
        [(Some(a), _), (Some(b), _)] => Some(network(a, b, wire)),
        _ => None,
    };
    for h in &out {
        rep.errors
            .extend(h.link_errors.iter().map(|e| format!("link {}: {e}", h.name)));
    }
    rep.hosted = Some(Hosted {
        hosts: out,
        network,
        net_faults: Vec::new(),
    });
}

/// One run of the loop across the two hosts (`port`: host a's link listens on it).
pub fn run_once(
    plan: &Plan,
    run: (&RunConfig, &Setup),
    suffix: &str,
    faults: &[Fault],
    restart: Restart,
    hosts: &Hosts,
    port: u16,
) -> Result<(RunReport, traces::RunTraces)> {
    let (cfg, setup) = run;
    let run_id = format!("{}-{suffix}", plan.run_id);
    let scopes = [
        RunScope::new(&run_id, &hosts.roots[0]).map_err(link_err)?,
        RunScope::new(&run_id, &hosts.roots[1]).map_err(link_err)?,
    ];
    let sp = spawn::Spawner::new(&run_id, hosts.roots[0].clone(), cfg, plan.opts, plan.pin)?.placed(hosts.placement());
    let wire0 = hosts.ns.wire_bytes(0);
    let link_a = Arc::new(Mutex::new(Some(start_link(&sp, hosts, 0, port)?)));
    let link_b = start_link(&sp, hosts, 1, port)?;
    let role_faults: Vec<Fault> = faults.iter().filter(|f| f.net.is_none()).copied().collect();
    let stop = Arc::new(AtomicBool::new(false));
    let injector = Injector {
        scope: scopes[0].clone(),
        speed: plan.opts.speed,
        netns: hosts.ns.names[0].clone(),
        veth: hosts.ns.veths[0].clone(),
        link: link_a.clone(),
        stop: stop.clone(),
    }
    .start(faults, &sp, hosts, port);
    let timeout = plan.run_timeout(setup);
    let res =
        spawn::Loop::start(&sp).and_then(|l| supervisor::supervise(l, &sp, &scopes[0], &role_faults, restart, timeout));
    stop.store(true, Ordering::Relaxed);
    let net_records = injector.join().unwrap_or_default();
    let la = link_a.lock().ok().and_then(|mut l| l.take());
    let links = [
        la.map_or((None, String::new()), |l| stop_link(l, Duration::from_secs(3))),
        stop_link(link_b, Duration::from_secs(3)),
    ];
    let wire = match (wire0, hosts.ns.wire_bytes(0)) {
        (Some((t0, r0)), Some((t1, r1))) => Some(t1.saturating_sub(t0) + r1.saturating_sub(r0)),
        _ => None,
    };
    let res = res.map(|mut r| {
        r.roles.fill_from_checkpoints(&scopes[0]);
        r.roles.fill_from_checkpoints(&scopes[1]);
        r
    });
    let (ta, tb) = (traces::collect(&scopes[0]), traces::collect(&scopes[1]));
    let traces = traces::RunTraces {
        states: ta.states.or(tb.states),
        samples: tb.samples.or(ta.samples),
        // The actuator's, on host a (its t_command_ns is host b's clock).
        cycles: ta.cycles.or(tb.cycles),
    };
    let removed =
        scopes[0].cleanup() + scopes[1].cleanup() + hosts.cleanup_shm(0, &scopes[0]) + hosts.cleanup_shm(1, &scopes[1]);
    let mut rep = report::build(setup, &sp, res?, removed);
    // The controller's stamps are on host b's clock: hops 1 and 2 are not measured across
    // hosts (the actuator records none); `network` splits the latency instead.
    (rep.hop1_us, rep.hop2_us) = (None, None);
    add_hosts(&mut rep, hosts, links, wire);
    add_faults(&mut rep, net_records);
    Ok((rep, traces))
}

/// The network faults judged against the actuator's safe events; after a kill-link the two
/// links' counts no longer meet (what the killed one carried went with it).
fn add_faults(rep: &mut RunReport, net_records: Vec<NetFaultRecord>) {
    let judged = judge(net_records, rep.safe_events.as_deref().unwrap_or(&[]));
    if let Some(h) = rep.hosted.as_mut() {
        if let Some(n) = h.network.as_mut() {
            n.link_a_restarted = judged.iter().any(|r| r.what == "kill-link");
            if n.link_a_restarted {
                n.lost = None;
                n.services.clear();
            }
        }
        h.net_faults = judged;
    }
}

/// When the actuator went safe after each network fault, and when it left the safe state.
fn judge(mut records: Vec<NetFaultRecord>, safe: &[kairos_actuator::SafeEvent]) -> Vec<NetFaultRecord> {
    for r in &mut records {
        let Some(at) = r.at_s else { continue };
        if let Some(e) = super::faults::caused_miss(safe, at) {
            r.safe_state_at_s = Some(e.at_s);
            r.resumed_at_s = e.until_s;
        }
    }
    records
}

/// The network faults' thread.
struct Injector {
    scope: RunScope,
    speed: f64,
    netns: String,
    veth: String,
    link: Arc<Mutex<Option<LinkProc>>>,
    stop: Arc<AtomicBool>,
}

impl Injector {
    /// Run the network faults among `faults` (in time order) in a thread of their own.
    fn start(
        self,
        faults: &[Fault],
        sp: &spawn::Spawner,
        hosts: &Hosts,
        port: u16,
    ) -> std::thread::JoinHandle<Vec<NetFaultRecord>> {
        let mut net: Vec<(f64, NetFault)> = faults.iter().filter_map(|f| f.net.map(|n| (f.at_s, n))).collect();
        net.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (sp, place) = (sp.clone(), hosts.placement());
        let restart_link = move || start_link_in(&sp, &place, 0, port).ok();
        std::thread::spawn(move || self.run(net, restart_link))
    }

    /// Plant time of host a's run now, once its actuator published the epoch.
    fn now_s(&self, epoch: &mut Option<u64>) -> Option<f64> {
        if epoch.is_none() {
            *epoch = self.scope.read_epoch();
        }
        epoch.map(|e| kairos_link::clock::now_ns().saturating_sub(e) as f64 * 1e-9 * self.speed)
    }

    /// Wait until plant time `t` (false if the run ended first).
    fn wait_until(&self, t: f64, epoch: &mut Option<u64>) -> bool {
        while !self.stop.load(Ordering::Relaxed) {
            if self.now_s(epoch).is_some_and(|now| now >= t) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    }

    fn run(self, faults: Vec<(f64, NetFault)>, restart: impl Fn() -> Option<LinkProc>) -> Vec<NetFaultRecord> {
        let mut epoch = None;
        let mut records = Vec::new();
        for (at_s, f) in faults {
            if !self.wait_until(at_s, &mut epoch) {
                break;
            }
            let mut rec = NetFaultRecord {
                what: f.name().into(),
                at_s: self.now_s(&mut epoch),
                ..Default::default()
            };
            match f {
                NetFault::LinkDown { duration_s } => {
                    let _ = super::netns::set_link(&self.netns, &self.veth, false);
                    let _ = self.wait_until(at_s + duration_s, &mut epoch);
                    let _ = super::netns::set_link(&self.netns, &self.veth, true);
                }
                NetFault::KillLink => {
                    if let Ok(mut l) = self.link.lock() {
                        if let Some(mut p) = l.take() {
                            let _ = p.child.kill();
                            let _ = p.child.wait();
                            let _ = p.out.take();
                        }
                        *l = restart();
                    }
                }
            }
            rec.back_at_s = self.now_s(&mut epoch);
            records.push(rec);
        }
        // A link this thread restarted dies with the thread that started it (its parent-death
        // signal is the thread's, src/demo/spawn.rs): stay until the run is over.
        while !self.stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(20));
        }
        records
    }
}
