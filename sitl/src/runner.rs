//! Sockets and the real-time loop.
//!
//! - Every vehicle owns one UDP socket (bound once; a tokio clone receives, a std clone sends).
//! - A receive task per vehicle stamps each datagram with the current sim time, applies the
//!   emulated receive loss and pushes it into the vehicle's bounded inbox.
//! - One physics thread owns all [`Vehicle`]s. It keeps sim time locked to the wall clock: each
//!   wake-up it runs every physics step that is due (catching up at most 0.2 s, then slipping and
//!   counting the slip), and per step and vehicle it decodes the inbox items whose latency has
//!   elapsed (rust-mavlink's `MavlinkReader` on the datagram bytes), steps the vehicle, and sends
//!   the due telemetry (`mavlink::write_v2_msg`) to the configured `send_to` address and to the
//!   last peer that sent a valid frame, through the emulated send loss and latency.
//! - With a signing key every vehicle signs what it sends and decodes only frames that pass its
//!   [`VehicleSigning::check`] (the others are counted in its [`Counters`] and never handled).
//! - Shutdown is a future: when it completes, a broadcast stops every receive task and an atomic
//!   flag stops the physics thread, which flushes the truth CSV and returns a [`Summary`].

use std::collections::VecDeque;
use std::fs::File;
use std::future::Future;
use std::io::{BufWriter, Write};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkReader, Message};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::broadcast;

use crate::options::Options;
use crate::signing::{VehicleSigning, Verdict};
use crate::vehicle::{Counters, Vehicle};
use crate::SitlError;

/// What a run did.
#[derive(Debug, Clone)]
pub struct Summary {
    pub vehicles: usize,
    /// Physics steps run (per vehicle).
    pub steps: u64,
    pub sim_time_s: f64,
    pub wall_s: f64,
    /// Process CPU time during the run (user + system), from /proc (0 if unavailable).
    pub cpu_s: f64,
    /// Sim time dropped because the loop fell more than 0.2 s behind.
    pub slipped_s: f64,
    pub counters: Vec<(u8, Counters)>,
}

impl Summary {
    /// Achieved physics rate per vehicle over wall time.
    pub fn physics_hz(&self) -> f64 {
        self.steps as f64 / self.wall_s.max(1e-9)
    }
}

#[derive(Default)]
struct Inbox {
    items: VecDeque<(f64, SocketAddr, Vec<u8>)>,
    dropped: u64,
}

const INBOX_MAX: usize = 4096;
const MAX_CATCHUP_S: f64 = 0.2;

fn lock(m: &Mutex<Inbox>) -> MutexGuard<'_, Inbox> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Process CPU seconds (user + system) from /proc/self/stat, assuming 100 ticks/s.
pub fn process_cpu_s() -> f64 {
    let Ok(s) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime, stime are fields 14 and 15.
    let Some(rest) = s.rsplit_once(')').map(|x| x.1) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// Run the swarm until `shutdown` completes; prints `READY sysid=.. addr=..` per vehicle and
/// `READY all` on stdout once every socket is bound.
pub async fn run(opts: Options, shutdown: impl Future<Output = ()>) -> Result<Summary, SitlError> {
    run_with_ready(opts, shutdown, |addrs| {
        let mut out = std::io::stdout().lock();
        for (id, a) in addrs {
            let _ = writeln!(out, "READY sysid={id} addr={a}");
        }
        let _ = writeln!(out, "READY all");
        let _ = out.flush();
    })
    .await
}

/// Like [`run`], but hands the bound `(sysid, address)` list to `ready` instead of printing it.
pub async fn run_with_ready(
    opts: Options,
    shutdown: impl Future<Output = ()>,
    ready: impl FnOnce(&[(u8, SocketAddr)]),
) -> Result<Summary, SitlError> {
    opts.sitl.validate(Path::new("<options>"))?;
    if opts.vehicles.is_empty() {
        return Err(SitlError::Args("no vehicles".into()));
    }
    let mut std_socks = Vec::with_capacity(opts.vehicles.len());
    let mut addrs = Vec::with_capacity(opts.vehicles.len());
    for v in &opts.vehicles {
        let bind_err = |source| SitlError::Bind {
            sysid: v.sysid,
            addr: v.bind,
            source,
        };
        let s = std::net::UdpSocket::bind(v.bind).map_err(bind_err)?;
        s.set_nonblocking(true).map_err(bind_err)?;
        addrs.push((v.sysid, s.local_addr().map_err(bind_err)?));
        std_socks.push(s);
    }
    let truth = match &opts.truth {
        Some(p) => {
            let f = File::create(p).map_err(|source| SitlError::Truth {
                file: p.clone(),
                source,
            })?;
            let mut w = BufWriter::new(f);
            writeln!(w, "{}", Vehicle::TRUTH_HEADER).map_err(|source| SitlError::Truth {
                file: p.clone(),
                source,
            })?;
            Some((p.clone(), w))
        }
        None => None,
    };

    let clock = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let (stop_tx, _) = broadcast::channel::<()>(1);
    let mut inboxes = Vec::new();
    let mut tasks = Vec::new();
    for (k, s) in std_socks.iter().enumerate() {
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        inboxes.push(inbox.clone());
        let sock = tokio::net::UdpSocket::from_std(s.try_clone()?)?;
        let seed = opts.sitl.seed ^ 0x5151_0000 ^ k as u64;
        tasks.push(tokio::spawn(recv_task(
            sock,
            inbox,
            clock.clone(),
            opts.sitl.loss_rate,
            seed,
            stop_tx.subscribe(),
        )));
    }
    let vehicles: Vec<Vehicle> = opts
        .vehicles
        .iter()
        .enumerate()
        .map(|(k, spec)| Vehicle::new(spec, &opts.sitl, k))
        .collect();
    let send_to: Vec<Option<SocketAddr>> = opts.vehicles.iter().map(|v| v.send_to).collect();
    let signing = (0..opts.vehicles.len())
        .map(|k| opts.key_of(k).map(VehicleSigning::new))
        .collect();
    let loop_state = SimLoop {
        signing,
        vehicles,
        socks: std_socks,
        send_to,
        inboxes,
        clock,
        stop: stop.clone(),
        physics_hz: opts.sitl.physics_hz,
        truth_hz: opts.sitl.truth_hz,
        latency_s: opts.sitl.latency_s,
        loss_rate: opts.sitl.loss_rate,
        seed: opts.sitl.seed,
        truth,
        stats_every_s: opts.stats_every_s,
    };
    let handle = std::thread::Builder::new()
        .name("sitl-physics".into())
        .spawn(move || loop_state.run())?;
    ready(&addrs);
    shutdown.await;
    stop.store(true, Ordering::SeqCst);
    let _ = stop_tx.send(());
    for t in tasks {
        let _ = t.await;
    }
    tokio::task::spawn_blocking(move || handle.join())
        .await
        .map_err(|_| SitlError::Thread)?
        .map_err(|_| SitlError::Thread)?
}

async fn recv_task(
    sock: tokio::net::UdpSocket,
    inbox: Arc<Mutex<Inbox>>,
    clock: Arc<AtomicU64>,
    loss_rate: f64,
    seed: u64,
    mut stop: broadcast::Receiver<()>,
) {
    let mut buf = vec![0u8; 65536];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    loop {
        tokio::select! {
            _ = stop.recv() => break,
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, peer)) => {
                    let drop = loss_rate > 0.0 && rng.gen::<f64>() < loss_rate;
                    let t = clock.load(Ordering::Relaxed) as f64 * 1e-6;
                    let mut ib = lock(&inbox);
                    if drop || ib.items.len() >= INBOX_MAX {
                        ib.dropped += 1;
                    } else {
                        ib.items.push_back((t, peer, buf[..n].to_vec()));
                    }
                }
                // Transient socket errors (e.g. ICMP-reported refusals) are not fatal.
                Err(_) => tokio::time::sleep(Duration::from_millis(1)).await,
            }
        }
    }
}

/// Decode every frame of one datagram that `signing` (if any) accepts. Returns the messages; parse
/// errors and frames refused by signing are added to `counters`.
pub fn decode_datagram(
    bytes: &[u8],
    signing: Option<&VehicleSigning>,
    counters: &mut Counters,
) -> Vec<MavMessage> {
    let mut reader = MavlinkReader::new(bytes);
    let mut out = Vec::new();
    // A datagram of at most 64 KiB holds at most ~6000 minimal frames; the bound is a guard.
    for _ in 0..8192 {
        let Ok(raw) = reader.read_any_raw_message::<MavMessage>() else {
            break;
        };
        let verdict = signing.map_or(Verdict::Accepted, |s| s.check(&raw));
        match verdict {
            Verdict::Accepted => {}
            Verdict::Unsigned => {
                counters.unsigned += 1;
                continue;
            }
            Verdict::BadSignature => {
                counters.bad_signature += 1;
                continue;
            }
            Verdict::Replayed => {
                counters.replayed += 1;
                continue;
            }
        }
        match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
            Ok(m) => out.push(m),
            Err(_) => counters.parse_errors += 1,
        }
    }
    out
}

struct SimLoop {
    vehicles: Vec<Vehicle>,
    /// Per vehicle: its signing state (`[sitl] signing_key_file`), or None.
    signing: Vec<Option<VehicleSigning>>,
    socks: Vec<std::net::UdpSocket>,
    send_to: Vec<Option<SocketAddr>>,
    inboxes: Vec<Arc<Mutex<Inbox>>>,
    clock: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    physics_hz: f64,
    truth_hz: f64,
    latency_s: f64,
    loss_rate: f64,
    seed: u64,
    truth: Option<(std::path::PathBuf, BufWriter<File>)>,
    stats_every_s: Option<f64>,
}

struct Tx {
    peers: Vec<Option<SocketAddr>>,
    seqs: Vec<u8>,
    queue: VecDeque<(f64, usize, Vec<u8>)>,
    rng: ChaCha8Rng,
    buf: Vec<u8>,
}

impl SimLoop {
    fn send(&self, tx: &mut Tx, k: usize, t: f64, msgs: Vec<MavMessage>) {
        for m in msgs {
            if self.loss_rate > 0.0 && tx.rng.gen::<f64>() < self.loss_rate {
                continue;
            }
            let header = MavHeader {
                system_id: self.vehicles[k].sysid as u32,
                component_id: 1,
                sequence: tx.seqs[k],
            };
            tx.seqs[k] = tx.seqs[k].wrapping_add(1);
            tx.buf.clear();
            match &self.signing[k] {
                Some(s) => s.write(&mut tx.buf, header, &m),
                None => {
                    if mavlink::write_v2_msg(&mut tx.buf, header, &m).is_err() {
                        continue;
                    }
                }
            }
            if self.latency_s > 0.0 {
                tx.queue.push_back((t + self.latency_s, k, tx.buf.clone()));
            } else {
                let bytes = std::mem::take(&mut tx.buf);
                self.send_now(tx, k, &bytes);
                tx.buf = bytes;
            }
        }
    }

    fn send_now(&self, tx: &Tx, k: usize, bytes: &[u8]) {
        if let Some(a) = self.send_to[k] {
            let _ = self.socks[k].send_to(bytes, a);
        }
        if let Some(p) = tx.peers[k] {
            if Some(p) != self.send_to[k] {
                let _ = self.socks[k].send_to(bytes, p);
            }
        }
    }

    fn run(mut self) -> Result<Summary, SitlError> {
        let dt = 1.0 / self.physics_hz;
        let truth_every = ((self.physics_hz / self.truth_hz).round() as u64).max(1);
        let mut tx = Tx {
            peers: vec![None; self.vehicles.len()],
            seqs: vec![0; self.vehicles.len()],
            queue: VecDeque::new(),
            rng: ChaCha8Rng::seed_from_u64(self.seed ^ 0x7474_7474),
            buf: Vec::with_capacity(300),
        };
        let start = Instant::now();
        let cpu0 = process_cpu_s();
        let mut steps: u64 = 0;
        let mut slipped = 0.0f64;
        let mut stats_t = 0.0f64;
        let mut stats_steps = 0u64;
        let mut stats_cpu = cpu0;
        let mut truth_err: Option<std::io::Error> = None;
        let mut line = String::new();
        while !self.stop.load(Ordering::Relaxed) {
            let now = start.elapsed().as_secs_f64() - slipped;
            let due = (now / dt) as u64;
            if due <= steps {
                let wait = (steps + 1) as f64 * dt - now;
                std::thread::sleep(Duration::from_secs_f64(wait.clamp(0.0, 0.01)));
                continue;
            }
            let mut n = due - steps;
            let max_n = (MAX_CATCHUP_S / dt) as u64;
            if n > max_n {
                slipped += (n - max_n) as f64 * dt;
                n = max_n;
            }
            for _ in 0..n {
                let t = steps as f64 * dt;
                self.clock.store((t * 1e6) as u64, Ordering::Relaxed);
                for k in 0..self.vehicles.len() {
                    self.drain_inbox(&mut tx, k, t);
                    self.vehicles[k].step(t, dt);
                    let msgs = self.vehicles[k].telemetry(t + dt);
                    if !msgs.is_empty() {
                        self.send(&mut tx, k, t, msgs);
                    }
                }
                steps += 1;
                let t_end = steps as f64 * dt;
                while tx.queue.front().is_some_and(|(r, _, _)| *r <= t_end) {
                    if let Some((_, k, bytes)) = tx.queue.pop_front() {
                        self.send_now(&tx, k, &bytes);
                    }
                }
                if steps.is_multiple_of(truth_every) {
                    if let Some((_, w)) = self.truth.as_mut() {
                        for v in &self.vehicles {
                            line.clear();
                            line.push_str(&v.truth_row(t_end));
                            if let Err(e) = writeln!(w, "{line}") {
                                truth_err.get_or_insert(e);
                            }
                        }
                    }
                }
            }
            if let Some(every) = self.stats_every_s {
                let wall = start.elapsed().as_secs_f64();
                if wall - stats_t >= every {
                    let cpu = process_cpu_s();
                    eprintln!(
                        "STATS wall={:.1}s sim={:.1}s vehicles={} physics_hz={:.1} cpu={:.1}% slipped={:.3}s",
                        wall,
                        steps as f64 * dt,
                        self.vehicles.len(),
                        (steps - stats_steps) as f64 / (wall - stats_t),
                        100.0 * (cpu - stats_cpu) / (wall - stats_t),
                        slipped
                    );
                    stats_t = wall;
                    stats_steps = steps;
                    stats_cpu = cpu;
                }
            }
        }
        if let Some((file, mut w)) = self.truth.take() {
            if let Some(source) = truth_err {
                return Err(SitlError::Truth { file, source });
            }
            w.flush()
                .map_err(|source| SitlError::Truth { file, source })?;
        }
        let wall_s = start.elapsed().as_secs_f64();
        let counters = self
            .vehicles
            .iter()
            .zip(&self.inboxes)
            .map(|(v, ib)| {
                let mut c = v.counters;
                c.dropped_rx = lock(ib).dropped;
                (v.sysid, c)
            })
            .collect();
        Ok(Summary {
            vehicles: self.vehicles.len(),
            steps,
            sim_time_s: steps as f64 * dt,
            wall_s,
            cpu_s: process_cpu_s() - cpu0,
            slipped_s: slipped,
            counters,
        })
    }

    fn drain_inbox(&mut self, tx: &mut Tx, k: usize, t: f64) {
        let lat = self.latency_s;
        loop {
            let item = {
                let mut ib = lock(&self.inboxes[k]);
                match ib.items.front() {
                    Some((ta, _, _)) if *ta + lat <= t + 1e-9 => ib.items.pop_front(),
                    _ => None,
                }
            };
            let Some((_, peer, bytes)) = item else { break };
            let v = &mut self.vehicles[k];
            let refused_before = v.counters.signing_refused();
            let msgs = decode_datagram(&bytes, self.signing[k].as_ref(), &mut v.counters);
            if msgs.is_empty() {
                // A datagram refused by signing is counted there, not as bad.
                if v.counters.signing_refused() == refused_before {
                    v.counters.bad_datagrams += 1;
                }
                continue;
            }
            tx.peers[k] = Some(peer);
            let mut replies = Vec::new();
            for m in &msgs {
                replies.extend(v.handle(t, m));
            }
            if !replies.is_empty() {
                self.send(tx, k, t, replies);
            }
        }
    }
}
