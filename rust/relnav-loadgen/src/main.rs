//! relnav-loadgen: the soak benchmark's load generator, a simulator stand-in that speaks the
//! real bus protocol (docs/wire.md) for many targets at a camera rate.
//!
//! Per target, exactly as `relnav.bus.Bus.run_many` does it: wait for the estimator's
//! liveliness token and for its subscribers to match our publishers; `Configure` on
//! `<prefix>/<target>/control` (repeated until the `configured` status of our run id comes
//! back); camera poses on `<prefix>/<target>/camera/pose` with sequence numbers 0, 1, 2, ...;
//! after the last one a bounded wait for the last estimates, then `EndOfRun` with the count
//! sent and a bounded wait for the final status. The estimates on
//! `<prefix>/<target>/estimate/*` (both filters, as the simulator subscribes) are matched to
//! their pose by the sequence number they echo; the latency is put → UKF estimate received,
//! on the monotonic clock. The poses follow a torque-free tumble per target (relnav-core's
//! RK4, a per-target initial rate drawn from `--seed`) with seeded white noise and a constant
//! covariance, paced on an absolute schedule: pose `k` of target `i` is due at
//! `t0 + (k + i/N) / rate` (targets staggered within a period, like unsynchronised cameras),
//! so lateness never accumulates into drift; late ticks are counted.
//!
//! Why Rust: the Python simulator costs 0.4 ms of CPU per pose round trip, so 50 targets at
//! 100 Hz need about two cores for the load alone, which on the 2-core benchmark machine
//! starves the router and the estimator being measured. This process does the same protocol
//! for a small fraction of that.
//!
//! Output: one JSON object (counts, latency p50/p99/max/n, late ticks, wall and CPU time) on
//! stdout or in `--out` (written atomically); optionally every latency as little-endian
//! f32 microseconds in `--latency-out`, so that several runs can be pooled for exact
//! percentiles. Losses are data, not errors: the exit code is 0 once the run has been
//! attempted; 1 if it could not start (no session, no estimator, configuration refused), 2
//! for bad arguments.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use clap::Parser;
use nalgebra::{Matrix3, Vector3};
use relnav_core::attitude::{quat_from_rotvec, quat_mul};
use relnav_core::propagate::rk4_step;
use relnav_core::{Inputs, RigidBody, RigidState, StateVector};
use relnav_wire::{CameraPose, Configure, EndOfRun, Kind, Message, RunPhase, Status, TargetId};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

/// The client session and the SPHERES configuration, shared with relnav-attacker.
mod tools;
use tools::{INERTIA_KG_M2, MASS_KG};

/// Pose noise (1 σ): position (m) and attitude (rad), white; the covariance says the same.
const SIGMA_R_M: f64 = 1e-3;
const SIGMA_THETA_RAD: f64 = 1e-2;
/// How often an unanswered `Configure` is repeated.
const CONFIGURE_REPEAT: Duration = Duration::from_millis(500);
/// Polling period of the bounded waits.
const POLL: Duration = Duration::from_millis(5);
/// Zenoh's runtime unless `ZENOH_RUNTIME` says otherwise: the receive and transmit tasks
/// run on the one application thread instead of three threads of their own, which saves
/// the cross-thread wake-ups (measured: ~30 % less CPU per pose).
const DEFAULT_ZENOH_RUNTIME: &str = "(rx: (handover: app), tx: (handover: app))";

/// Soak load generator for the relnav estimator (see the module doc).
#[derive(Debug, Parser)]
#[command(name = "relnav-loadgen", version)]
struct Args {
    #[command(flatten)]
    bus: tools::BusArgs,
    /// Number of targets.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    targets: u32,
    /// Target names are `<name-prefix><first + i>`.
    #[arg(long, default_value = "soak")]
    name_prefix: String,
    /// Index of the first target (several load generators can share a router).
    #[arg(long, default_value_t = 0)]
    first: u32,
    /// Poses per second per target.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Length of the run (s): round(rate_hz * seconds) poses per target are due.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Seed of the initial rates and of the measurement noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Let Zenoh batch the poses (not express), as bench_soak.py --batching / Bus(express=False).
    #[arg(long)]
    batching: bool,
    /// A target with this many poses without their UKF estimate skips its due ticks (counted)
    /// rather than queueing without bound; 0: no limit.
    #[arg(long, default_value_t = 200)]
    max_in_flight: u64,
    /// A tick whose put starts more than this after it was due counts as late (ms).
    #[arg(long, default_value_t = 1.0)]
    late_ms: f64,
    /// Wake-up quantum (µs): each wake-up puts every pose due within this much of now (sent
    /// up to that much early), so that 5000 poses a second cost ~1000 wake-ups, not 5000.
    /// 0: one wake-up per pose.
    #[arg(long, default_value_t = 1000)]
    slot_us: u64,
    /// Only this estimator id (`<prefix>/estimator/<id>`); default: any.
    #[arg(long)]
    estimator_id: Option<String>,
    /// Longest wait to open the session (a router not up yet) (s).
    #[arg(long, default_value_t = 10.0)]
    open_timeout_s: f64,
    /// Longest wait for the estimator, its subscribers and the `configured` statuses (s).
    #[arg(long, default_value_t = 30.0)]
    setup_timeout_s: f64,
    /// Longest wait after the last pose for estimates still in flight (s).
    #[arg(long, default_value_t = 10.0)]
    drain_s: f64,
    /// Longest wait after the end-of-run for the final statuses (s).
    #[arg(long, default_value_t = 10.0)]
    status_timeout_s: f64,
    /// Write the JSON result here (atomically) instead of stdout.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Leave the poses put in the first this many seconds out of the latency statistics
    /// (they are sent and counted like the others): 50 targets starting at once, and the
    /// routes every new key needs, make a start-up transient (p99 ~100 ms in the first
    /// second against a few ms after it) that would otherwise dominate a short run's p99.
    #[arg(long, default_value_t = 1.0)]
    warmup_s: f64,
    /// Write every pose's latency (put → UKF estimate, µs) after the warm-up as
    /// little-endian f32 here.
    #[arg(long, value_name = "FILE")]
    latency_out: Option<PathBuf>,
}

impl Args {
    fn validate(&self) -> Result<(), String> {
        if self.bus.prefix.is_empty() || self.bus.prefix.contains(['*', '$', '?', '#']) || self.bus.prefix.ends_with('/') {
            return Err(format!("--prefix {:?}: must be a plain key expression without wildcards", self.bus.prefix));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 10_000.0) {
            return Err(format!("--rate-hz must be in (0, 10000], got {}", self.rate_hz));
        }
        if !(self.seconds.is_finite() && self.seconds > 0.0 && self.poses() >= 1 && self.poses() <= 100_000_000) {
            return Err(format!("--seconds must give 1 to 1e8 poses per target at --rate-hz, got {} s", self.seconds));
        }
        for (name, v) in [
            ("--late-ms", self.late_ms),
            ("--warmup-s", self.warmup_s),
            ("--open-timeout-s", self.open_timeout_s),
            ("--setup-timeout-s", self.setup_timeout_s),
            ("--drain-s", self.drain_s),
            ("--status-timeout-s", self.status_timeout_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be >= 0, got {v}"));
            }
        }
        let last = u64::from(self.first) + u64::from(self.targets) - 1;
        TargetId::new(&format!("{}{last}", self.name_prefix))
            .map_err(|e| format!("--name-prefix {:?} with target index {last}: {e}", self.name_prefix))?;
        if let Some(id) = &self.estimator_id {
            TargetId::new(id).map_err(|e| format!("--estimator-id {id:?}: {e}"))?;
        }
        if self.bus.zenoh_config.is_none() && self.bus.connect.is_empty() {
            return Err("give --connect ENDPOINT or --zenoh-config FILE (the router to go through)".into());
        }
        Ok(())
    }

    fn poses(&self) -> u64 {
        (self.rate_hz * self.seconds).round() as u64
    }

    fn zenoh_config(&self) -> Result<zenoh::Config, String> {
        self.bus.config()
    }
}

/// splitmix64 with Box–Muller: deterministic noise without another dependency.
struct Noise {
    state: u64,
}

impl Noise {
    fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x9E37_79B9_7F4A_7C15 }
    }
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        (-2.0 * self.uniform().ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }
    fn normal3(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal()) * sigma
    }
}

/// What the subscriber callbacks and the sending loop share about one target.
struct Track {
    run_id: u64,
    /// By sequence number: when its put started (ns after the epoch).
    sent_at_ns: Vec<u64>,
    /// By sequence number: put → UKF estimate (µs); NaN until it arrives.
    ukf_latency_us: Vec<f32>,
    sent: u64,
    ukf_answered: u64,
    mekf_answered: u64,
    duplicates: u64,
    /// Estimates for a pose never sent, or payloads that are not what the key says.
    unexpected: u64,
    /// Sum of the UKF's normalised innovation squared over its updates (a sanity check that
    /// the poses fit the filters' model: about 6 per update).
    ukf_nis_sum: f64,
    ukf_updates: u64,
    configured: bool,
    refused: bool,
    finished: Option<Status>,
}

impl Track {
    fn in_flight(&self) -> u64 {
        self.sent - self.ukf_answered
    }
}

/// The estimator's liveliness as seen from here.
#[derive(Default)]
struct Live {
    /// Process tokens `<prefix>/estimator/<id>/<zid>` visible now.
    instances: BTreeSet<String>,
    /// Times every process token went (a link or router outage, or a dead estimator).
    outages: u64,
    down_since: Option<Instant>,
    down_total: Duration,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// One target's publishers, subscriber and truth.
struct Target {
    name: TargetId,
    track: Arc<Mutex<Track>>,
    pose_pub: Publisher<'static>,
    control_pub: Publisher<'static>,
    _estimates: zenoh::pubsub::Subscriber<()>,
    truth: StateVector,
    x0: StateVector,
    noise: Noise,
}

/// Where the callback finds an estimate's fields (relnav-wire's layout table).
#[derive(Clone, Copy)]
struct Offsets {
    seq: usize,
    flags: usize,
    nis: usize,
}

impl Offsets {
    fn new() -> Self {
        let at = |name: &str| {
            relnav_wire::field_offsets(Kind::Estimate).iter().find(|f| f.0 == name).map(|f| f.1).expect("estimate field")
        };
        Self { seq: at("seq"), flags: at("flags"), nis: at("nis") }
    }
}

/// The subscriber callback of one target's estimates and statuses.
fn on_estimate(track: &Mutex<Track>, epoch: Instant, at: Offsets, s: &Sample) {
    let now_ns = epoch.elapsed().as_nanos() as u64;
    let bytes = s.payload().to_bytes();
    let leaf = s.key_expr().as_str().rsplit('/').next().unwrap_or("");
    let mut t = lock(track);
    match (relnav_wire::peek_kind(&bytes), leaf) {
        (Ok(Kind::Estimate), "ukf" | "mekf") => {
            let word = |o: usize| <[u8; 8]>::try_from(&bytes[o..o + 8]).expect("8 bytes");
            let seq = u64::from_le_bytes(word(at.seq)) as usize;
            if seq as u64 >= t.sent {
                t.unexpected += 1;
            } else if leaf == "mekf" {
                t.mekf_answered += 1;
            } else if t.ukf_latency_us[seq].is_nan() {
                t.ukf_latency_us[seq] = now_ns.saturating_sub(t.sent_at_ns[seq]) as f32 * 1e-3;
                t.ukf_answered += 1;
                let nis = f64::from_le_bytes(word(at.nis));
                if bytes[at.flags] & 0b011 == 0b001 {
                    // accepted, not the initialising pose
                    t.ukf_nis_sum += nis;
                    t.ukf_updates += 1;
                }
            } else {
                t.duplicates += 1;
            }
        }
        (Ok(Kind::Status), "status") => match relnav_wire::decode(&bytes) {
            Ok(Message::Status(st)) if st.run_id == t.run_id => match st.phase {
                RunPhase::Configured => t.configured = true,
                RunPhase::ConfigRefused => t.refused = true,
                RunPhase::Finished => t.finished = Some(st),
                RunPhase::Refused => t.unexpected += 1, // a control message of ours refused
            },
            Ok(Message::Status(_)) => {} // an earlier run of the same target name
            _ => t.unexpected += 1,
        },
        _ => t.unexpected += 1,
    }
}

/// The initial state of target `i`: 1 m out, drifting slowly, tumbling about a rate near
/// (0.1, −0.02, 1.0) rad/s drawn from the seed.
fn initial_state(noise: &mut Noise) -> StateVector {
    let q = quat_from_rotvec(&noise.normal3(1.0));
    let w = Vector3::new(0.1, -0.02, 1.0)
        + Vector3::new(noise.normal(), noise.normal(), noise.normal()).component_mul(&Vector3::new(0.05, 0.05, 0.2));
    let s = RigidState {
        r_m: Vector3::new(1.0, 0.1 * noise.normal(), 0.1 * noise.normal()),
        v_m_s: noise.normal3(1e-3),
        q_obs_from_body: q,
        omega_b_rad_s: w,
    };
    s.to_vector()
}

fn configure(name: TargetId, run_id: u64, x0: &StateVector) -> Configure {
    let mut x = [0.0; 13];
    x.copy_from_slice(x0.as_slice());
    tools::configure(name, run_id, x, [1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4])
}

fn pose_covariance() -> [f64; 36] {
    let mut c = [0.0; 36];
    for i in 0..6 {
        c[i * 7] = if i < 3 { SIGMA_R_M * SIGMA_R_M } else { SIGMA_THETA_RAD * SIGMA_THETA_RAD };
    }
    c
}

/// Poll `done` every few ms until it holds or `timeout` passes; whether it held.
fn wait_until(timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if done() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(POLL);
    }
}

fn cpu_s() -> f64 {
    // SAFETY: getrusage only writes the struct we hand it.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// numpy's default percentile (linear between closest ranks) of sorted values.
fn percentile(sorted: &[f32], q: f64) -> f64 {
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let (a, b) = (f64::from(sorted[lo]), f64::from(sorted[hi]));
    a + (b - a) * (pos - lo as f64)
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Open the session, retrying while the router does not answer yet.
fn open(args: &Args) -> Result<Session, String> {
    tools::open(args.zenoh_config()?, Duration::from_secs_f64(args.open_timeout_s))
}

/// Everything the run measured.
#[derive(Default)]
struct Report {
    poses_due: u64,
    sent: u64,
    skipped: u64,
    put_errors: u64,
    late_ticks: u64,
    max_late_s: f64,
    wall_s: f64,
    send_s: f64,
}

fn run(args: &Args) -> Result<String, String> {
    let c0 = cpu_s();
    let session = open(args)?;
    let epoch = Instant::now();
    let n = args.poses() as usize;
    let offsets = Offsets::new();

    // 1. The estimator: its process liveliness token, watched for the whole run.
    let live = Arc::new(Mutex::new(Live::default()));
    let want = args.estimator_id.clone();
    let live_key = format!("{}/estimator/**", args.bus.prefix);
    let _live_sub = {
        let (live, prefix) = (live.clone(), args.bus.prefix.clone());
        session
            .liveliness()
            .declare_subscriber(&live_key)
            .history(true)
            .callback(move |s: Sample| {
                let key = s.key_expr().as_str();
                let rest = key.strip_prefix(&prefix).and_then(|k| k.strip_prefix("/estimator/")).unwrap_or("");
                let mut parts = rest.split('/');
                let (Some(id), Some(_zid), None) = (parts.next(), parts.next(), parts.next()) else { return };
                if want.as_deref().is_some_and(|w| w != id) {
                    return;
                }
                let mut l = lock(&live);
                if s.kind() == SampleKind::Delete {
                    l.instances.remove(rest);
                    if l.instances.is_empty() && l.down_since.is_none() {
                        l.outages += 1;
                        l.down_since = Some(Instant::now());
                    }
                } else {
                    l.instances.insert(rest.to_string());
                    if let Some(t) = l.down_since.take() {
                        l.down_total += t.elapsed();
                    }
                }
            })
            .wait()
            .map_err(|e| format!("cannot watch the estimator's liveliness ({live_key}): {e}"))?
    };
    let setup_timeout = Duration::from_secs_f64(args.setup_timeout_s);
    if !wait_until(setup_timeout, || !lock(&live).instances.is_empty()) {
        return Err(format!("no relnav estimator became ready within {} s (liveliness {live_key})", args.setup_timeout_s));
    }

    // 2. Per target: estimate subscriber, pose and control publishers, the truth.
    let run_base = ((u64::from(std::process::id()) << 20) ^ epoch.elapsed().as_nanos() as u64) & 0xFFFF_FFFF_0000;
    let mut targets = Vec::with_capacity(args.targets as usize);
    for i in 0..args.targets {
        let index = args.first + i;
        let name = TargetId::new(&format!("{}{index}", args.name_prefix)).map_err(|e| e.to_string())?;
        let track = Arc::new(Mutex::new(Track {
            run_id: run_base + u64::from(index),
            sent_at_ns: vec![0; n],
            ukf_latency_us: vec![f32::NAN; n],
            sent: 0,
            ukf_answered: 0,
            mekf_answered: 0,
            duplicates: 0,
            unexpected: 0,
            ukf_nis_sum: 0.0,
            ukf_updates: 0,
            configured: false,
            refused: false,
            finished: None,
        }));
        let base = format!("{}/{name}", args.bus.prefix);
        let t2 = track.clone();
        let sub = session
            .declare_subscriber(format!("{base}/estimate/*"))
            .callback(move |s: Sample| on_estimate(&t2, epoch, offsets, &s))
            .wait()
            .map_err(|e| format!("cannot subscribe to {base}/estimate/*: {e}"))?;
        let publisher = |leaf: &str, express: bool| {
            session
                .declare_publisher(format!("{base}/{leaf}"))
                .congestion_control(CongestionControl::Block)
                .express(express)
                .wait()
                .map_err(|e| format!("cannot declare the publisher {base}/{leaf}: {e}"))
        };
        let mut noise = Noise::new(args.seed.wrapping_mul(1_000_003).wrapping_add(u64::from(index)));
        let x0 = initial_state(&mut noise);
        targets.push(Target {
            name,
            track,
            pose_pub: publisher("camera/pose", !args.batching)?,
            control_pub: publisher("control", true)?,
            _estimates: sub,
            truth: x0,
            x0,
            noise,
        });
    }
    let matched = |p: &Publisher<'_>| p.matching_status().wait().map(|m| m.matching()).unwrap_or(false);
    if !wait_until(setup_timeout, || targets.iter().all(|t| matched(&t.pose_pub) && matched(&t.control_pub))) {
        return Err(format!(
            "no estimator subscribes to the pose and control keys of every target within {} s",
            args.setup_timeout_s
        ));
    }

    // 3. Configure, repeated until every target's `configured` status is in.
    let deadline = Instant::now() + setup_timeout;
    loop {
        let pending: Vec<&Target> = targets.iter().filter(|t| !lock(&t.track).configured).collect();
        if let Some(t) = targets.iter().find(|t| lock(&t.track).refused) {
            return Err(format!("the estimator refused the configuration of target {} (too many targets?)", t.name));
        }
        if pending.is_empty() {
            break;
        }
        if Instant::now() >= deadline {
            return Err(format!("{} targets not configured within {} s", pending.len(), args.setup_timeout_s));
        }
        for t in &pending {
            let run_id = lock(&t.track).run_id;
            t.control_pub
                .put(configure(t.name, run_id, &t.x0).encode())
                .wait()
                .map_err(|e| format!("configure {}: {e}", t.name))?;
        }
        wait_until(CONFIGURE_REPEAT, || pending.iter().all(|t| lock(&t.track).configured || lock(&t.track).refused));
    }

    // 4. The poses, on the absolute schedule.
    let body = RigidBody::new(MASS_KG, Matrix3::from_row_slice(&INERTIA_KG_M2)).map_err(|e| e.to_string())?;
    let (dt_s, cov, late) = (1.0 / args.rate_hz, pose_covariance(), Duration::from_secs_f64(args.late_ms * 1e-3));
    let n_targets = targets.len();
    let mut rep = Report { poses_due: (n * n_targets) as u64, ..Report::default() };
    let slot = Duration::from_micros(args.slot_us);
    let t0 = Instant::now() + Duration::from_millis(20);
    let mut awake_until = epoch; // before every due time: the first pose waits for t0
    for k in 0..n {
        for (i, t) in targets.iter_mut().enumerate() {
            let due = t0 + Duration::from_secs_f64((k as f64 + i as f64 / n_targets as f64) * dt_s);
            if due > awake_until {
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                awake_until = Instant::now() + slot;
            }
            let lateness = Instant::now().saturating_duration_since(due);
            rep.max_late_s = rep.max_late_s.max(lateness.as_secs_f64());
            if lateness > late {
                rep.late_ticks += 1;
            }
            // The camera images the target whether or not the pose goes out.
            t.truth = rk4_step(&body, &t.truth, &Inputs::default(), dt_s);
            let seq = {
                let mut tr = lock(&t.track);
                if args.max_in_flight > 0 && tr.in_flight() >= args.max_in_flight {
                    rep.skipped += 1;
                    continue;
                }
                let seq = tr.sent;
                tr.sent_at_ns[seq as usize] = epoch.elapsed().as_nanos() as u64;
                tr.sent += 1;
                seq
            };
            let s = RigidState::from_vector(&t.truth);
            let r = s.r_m + t.noise.normal3(SIGMA_R_M);
            let q = quat_mul(&s.q_obs_from_body, &quat_from_rotvec(&t.noise.normal3(SIGMA_THETA_RAD)));
            let pose = CameraPose {
                target: t.name,
                seq,
                t_s: (k + 1) as f64 * dt_s,
                r_m: [r.x, r.y, r.z],
                q_obs_from_body: [q.w, q.i, q.j, q.k],
                cov_6x6: cov,
                force_body_n: [0.0; 3],
                torque_body_nm: [0.0; 3],
                cov_observer_frame: false,
            };
            if t.pose_pub.put(pose.encode()).wait().is_err() {
                rep.put_errors += 1;
            }
            rep.sent += 1;
        }
    }
    rep.send_s = t0.elapsed().as_secs_f64();

    // 5. The stragglers, the end of run, the final statuses.
    wait_until(Duration::from_secs_f64(args.drain_s), || {
        targets.iter().all(|t| {
            let tr = lock(&t.track);
            tr.ukf_answered >= tr.sent && tr.mekf_answered >= tr.sent
        })
    });
    for t in &targets {
        let (run_id, sent) = {
            let tr = lock(&t.track);
            (tr.run_id, tr.sent)
        };
        let e = EndOfRun { target: t.name, run_id, sent, shutdown: false };
        if t.control_pub.put(e.encode()).wait().is_err() {
            rep.put_errors += 1;
        }
    }
    wait_until(Duration::from_secs_f64(args.status_timeout_s), || targets.iter().all(|t| lock(&t.track).finished.is_some()));
    rep.wall_s = t0.elapsed().as_secs_f64();

    // 6. The numbers.
    // Poses go out up to one slot early: the warm-up ends one slot before its due time.
    let warm_ns =
        if args.warmup_s > 0.0 { ((t0 - epoch).as_secs_f64() + args.warmup_s) * 1e9 - slot.as_nanos() as f64 } else { 0.0 }
            as u64;
    let (mut lat, mut lat_all): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    let (mut ukf, mut mekf, mut dup, mut unexpected, mut finals) = (0u64, 0u64, 0u64, 0u64, 0u64);
    let (mut nis_sum, mut updates) = (0.0, 0u64);
    let mut st = [0u64; 7]; // received, rejected, lost, missing, gated_mekf, gated_ukf, filter_errors
    for t in &targets {
        let tr = lock(&t.track);
        for (l, at) in tr.ukf_latency_us.iter().zip(&tr.sent_at_ns).take(tr.sent as usize) {
            if !l.is_nan() {
                lat_all.push(*l);
                if *at >= warm_ns {
                    lat.push(*l);
                }
            }
        }
        ukf += tr.ukf_answered;
        mekf += tr.mekf_answered.min(tr.sent);
        dup += tr.duplicates;
        unexpected += tr.unexpected;
        nis_sum += tr.ukf_nis_sum;
        updates += tr.ukf_updates;
        if let Some(f) = &tr.finished {
            finals += 1;
            for (a, b) in
                st.iter_mut().zip([f.received, f.rejected, f.lost, f.missing, f.gated_mekf, f.gated_ukf, f.filter_errors])
            {
                *a += b;
            }
        }
    }
    drop(targets);
    let l = lock(&live);
    let down_s = l.down_total.as_secs_f64() + l.down_since.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let (outages, up) = (l.outages, !l.instances.is_empty());
    drop(l);
    if let Some(p) = &args.latency_out {
        let bytes: Vec<u8> = lat.iter().flat_map(|v| v.to_le_bytes()).collect();
        write_atomically(p, &bytes)?;
    }
    let stats = |lat: &mut Vec<f32>| {
        lat.sort_unstable_by(f32::total_cmp);
        if lat.is_empty() {
            return "{\"n\": 0}".to_string();
        }
        format!(
            "{{\"p50\": {:.4}, \"p99\": {:.4}, \"max\": {:.4}, \"mean\": {:.4}, \"n\": {}}}",
            percentile(lat, 50.0) * 1e-3,
            percentile(lat, 99.0) * 1e-3,
            f64::from(lat[lat.len() - 1]) * 1e-3,
            lat.iter().map(|v| f64::from(*v)).sum::<f64>() / lat.len() as f64 * 1e-3,
            lat.len()
        )
    };
    let (latency, latency_all) = (stats(&mut lat), stats(&mut lat_all));
    let mut j = String::from("{");
    let mut field = |k: &str, v: String| {
        let _ = write!(j, "{}\"{k}\": {v}", if j.len() > 1 { ", " } else { "" });
    };
    field("targets", n_targets.to_string());
    field("first", args.first.to_string());
    field("rate_hz", format!("{}", args.rate_hz));
    field("seconds", format!("{}", args.seconds));
    field("batching", args.batching.to_string());
    field("poses", rep.poses_due.to_string());
    field("sent", rep.sent.to_string());
    field("skipped", rep.skipped.to_string());
    field("put_errors", rep.put_errors.to_string());
    field("answered", ukf.to_string());
    field("answered_mekf", mekf.to_string());
    field("unanswered", (rep.sent - ukf).to_string());
    field("duplicates", dup.to_string());
    field("unexpected", unexpected.to_string());
    field("final_statuses", finals.to_string());
    for (name, v) in ["received", "rejected", "lost", "missing", "gated_mekf", "gated_ukf", "filter_errors"].iter().zip(st) {
        field(name, v.to_string());
    }
    field("ukf_mean_nis", if updates > 0 { format!("{:.3}", nis_sum / updates as f64) } else { "null".into() });
    field("estimator_outages", outages.to_string());
    field("estimator_down_s", format!("{down_s:.3}"));
    field("estimator_up_at_end", up.to_string());
    field("latency_ms", latency);
    field("warmup_s", format!("{}", args.warmup_s));
    field("latency_all_ms", latency_all);
    field("slot_us", args.slot_us.to_string());
    field("zenoh_runtime", format!("{:?}", std::env::var("ZENOH_RUNTIME").unwrap_or_default()));
    field("late_ticks", rep.late_ticks.to_string());
    field("late_ms", format!("{}", args.late_ms));
    field("max_lateness_ms", format!("{:.3}", rep.max_late_s * 1e3));
    field("send_s", format!("{:.3}", rep.send_s));
    field("wall_s", format!("{:.3}", rep.wall_s));
    field("cpu_s", format!("{:.3}", cpu_s() - c0));
    j.push('}');
    if let Err(e) = session.close().wait() {
        eprintln!("relnav-loadgen: warning: closing the session: {e}");
    }
    Ok(j)
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = args.validate() {
        eprintln!("relnav-loadgen: error: {e}");
        return ExitCode::from(2);
    }
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // Before the first Zenoh call, while this is the only thread.
        std::env::set_var("ZENOH_RUNTIME", DEFAULT_ZENOH_RUNTIME);
    }
    tools::finish("relnav-loadgen", run(&args), args.out.as_deref(), write_atomically)
}
