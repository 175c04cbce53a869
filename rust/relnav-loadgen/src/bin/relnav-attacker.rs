//! relnav-attacker: the hostile load of the soak benchmark (issue 15). While legitimate
//! targets run, it mixes everything one camera (on a plain bus: anyone) can throw at an
//! estimator, at a steady `--rate-hz`, each kind in turn:
//!
//! * junk bytes (16–1 600 of them) on the pose and control keys of new target ids,
//!   cycling over `--junk-ids` (more than the estimator's 1 024 slots);
//! * well-formed poses for targets nobody configured;
//! * malformed configurations (a negative mass) for new ids;
//! * for its own `--own-targets` (configured, so served): poses 2 000 s and 1e4 s in the
//!   future, a sequence number of 2⁶⁴ − 1, a torque of 1e6 N·m, between good poses;
//! * end-of-runs with a random (wrong) run id and the shutdown flag on the control keys of
//!   the legitimate targets (`--victim-prefix`, `--victims`);
//! * once a second a 1 MB payload (fragmented by Zenoh) on a pose key.
//!
//! Every put uses blocking congestion control (the attacker wants everything delivered);
//! the messages go out in bursts of `--burst` (20) back to back.
//! Output: one JSON object of counts per kind (stdout or `--out`). Exit 0 once the attack
//! ran, 1 if it could not start, 2 for bad arguments.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use relnav_wire::{CameraPose, Configure, EndOfRun, TargetId};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

/// The client session and the SPHERES configuration, shared with relnav-loadgen.
#[path = "../tools.rs"]
mod tools;

/// Hostile load for the soak benchmark (see the module doc).
#[derive(Debug, Parser)]
#[command(name = "relnav-attacker", version)]
struct Args {
    #[command(flatten)]
    bus: tools::BusArgs,
    /// How long to attack (s).
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Hostile messages per second (all kinds together).
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Messages sent back to back per wake-up (a flood comes in bursts; fewer wake-ups of
    /// this process, which shares the machine with what it attacks in the benchmark).
    #[arg(long, default_value_t = 20)]
    burst: u32,
    /// New target ids the junk cycles over.
    #[arg(long, default_value_t = 2000)]
    junk_ids: u32,
    /// The attacker's own configured targets (`evil<i>`).
    #[arg(long, default_value_t = 4)]
    own_targets: u32,
    /// Names of the legitimate targets: `<victim-prefix><i>`, i < `--victims`.
    #[arg(long, default_value = "soak")]
    victim_prefix: String,
    /// How many legitimate targets to send wrong-run-id shutdowns to.
    #[arg(long, default_value_t = 50)]
    victims: u32,
    /// Seed of the junk.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only these kinds (comma-separated names of the output's counts); default: all.
    #[arg(long, value_delimiter = ',')]
    kinds: Vec<String>,
    /// Seconds between two 1 MB payloads; 0: none.
    #[arg(long, default_value_t = 1.0)]
    big_every_s: f64,
    /// Write the JSON counts here instead of stdout.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

/// splitmix64: deterministic junk without another dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

fn id(s: &str) -> TargetId {
    TargetId::new(s).expect("a valid generated target id")
}

fn configure(target: TargetId, run_id: u64) -> Configure {
    let mut x0 = [0.0; 13];
    x0[0] = 1.0;
    x0[6] = 1.0;
    x0[12] = 0.5;
    tools::configure(target, run_id, x0, [1e-3; 12])
}

fn pose(target: TargetId, seq: u64, t_s: f64) -> CameraPose {
    let mut cov = [0.0; 36];
    for i in 0..6 {
        cov[i * 7] = if i < 3 { 1e-6 } else { 1e-4 };
    }
    CameraPose {
        target,
        seq,
        t_s,
        r_m: [1.0, 0.0, 0.0],
        q_obs_from_body: [1.0, 0.0, 0.0, 0.0],
        cov_6x6: cov,
        force_body_n: [0.0; 3],
        torque_body_nm: [0.0; 3],
        cov_observer_frame: false,
    }
}

fn session(args: &Args) -> Result<Session, String> {
    tools::open(args.bus.config()?, Duration::from_secs(10))
}

/// The hostile kinds, in the order they take turns.
const KINDS: [&str; 10] = [
    "junk_pose",
    "junk_control",
    "unconfigured_pose",
    "bad_configure",
    "far_future_2000s",
    "far_future_1e4s",
    "huge_seq",
    "huge_torque",
    "own_good_pose",
    "wrong_run_shutdown",
];

fn run(args: &Args) -> Result<String, String> {
    let s = session(args)?;
    let put = |key: String, bytes: Vec<u8>| s.put(key, bytes).congestion_control(CongestionControl::Block).wait().is_ok();
    let p = &args.bus.prefix;
    let mut rng = Rng(args.seed ^ 0xA77A_C4E5);
    // own targets: configured (repeated a few times; the estimator answers each)
    let own: Vec<TargetId> = (0..args.own_targets).map(|i| id(&format!("evil{i}"))).collect();
    for _ in 0..5 {
        for (i, t) in own.iter().enumerate() {
            put(format!("{p}/{t}/control"), configure(*t, 1000 + i as u64).encode());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut own_seq = vec![0u64; own.len()];
    let mut own_t = vec![0.0f64; own.len()];
    let mut counts = [0u64; KINDS.len()];
    let (mut failed, mut big) = (0u64, 0u64);
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let t0 = Instant::now();
    let mut next_big = t0;
    let kinds: Vec<usize> = if args.kinds.is_empty() {
        (0..KINDS.len()).collect()
    } else {
        args.kinds.iter().filter_map(|n| KINDS.iter().position(|k| k == n)).collect()
    };
    if !args.kinds.is_empty() && kinds.len() != args.kinds.len() {
        return Err(format!("--kinds {:?}: each must be one of {KINDS:?}", args.kinds));
    }
    let mut k = 0usize;
    while t0.elapsed().as_secs_f64() < args.seconds {
        if k % args.burst.max(1) as usize == 0 {
            let due = t0 + period.mul_f64(k as f64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let kind = kinds[k % kinds.len()];
        let junk = id(&format!("junk{}", rng.next() % u64::from(args.junk_ids.max(1))));
        let o = (k / KINDS.len()) % own.len().max(1);
        let ok = match KINDS[kind] {
            "junk_pose" => {
                let n = 16 + (rng.next() % 1584) as usize;
                put(format!("{p}/{junk}/camera/pose"), rng.bytes(n))
            }
            "junk_control" => {
                let n = 16 + (rng.next() % 1584) as usize;
                put(format!("{p}/{junk}/control"), rng.bytes(n))
            }
            "unconfigured_pose" => put(format!("{p}/{junk}/camera/pose"), pose(junk, 0, 0.01).encode()),
            "bad_configure" => {
                let mut c = configure(junk, rng.next());
                c.mass_kg = -1.0;
                put(format!("{p}/{junk}/control"), c.encode())
            }
            name if !own.is_empty() => {
                let t = own[o];
                let (seq, t_s, torque) = match name {
                    "far_future_2000s" => (own_seq[o] + 1, own_t[o] + 2000.0, 0.0),
                    "far_future_1e4s" => (own_seq[o] + 1, own_t[o] + 1e4, 0.0),
                    "huge_seq" => (u64::MAX, own_t[o] + 0.01, 0.0),
                    "huge_torque" => (own_seq[o] + 1, own_t[o] + 0.01, 1e6),
                    "own_good_pose" => {
                        own_seq[o] += 1;
                        own_t[o] += 0.01;
                        (own_seq[o], own_t[o], 0.0)
                    }
                    _ => {
                        // a wrong run id, shutdown flag, on a legitimate target's control key
                        let v = id(&format!("{}{}", args.victim_prefix, rng.next() % u64::from(args.victims.max(1))));
                        let e = EndOfRun { target: v, run_id: rng.next(), sent: 0, shutdown: true };
                        counts[kind] += 1;
                        failed += u64::from(!put(format!("{p}/{v}/control"), e.encode()));
                        k += 1;
                        continue;
                    }
                };
                let mut m = pose(t, seq, t_s);
                m.torque_body_nm[2] = torque;
                put(format!("{p}/{t}/camera/pose"), m.encode())
            }
            _ => true,
        };
        counts[kind] += 1;
        failed += u64::from(!ok);
        if args.big_every_s > 0.0 && Instant::now() >= next_big {
            // a payload far above the longest message, fragmented on the way
            failed += u64::from(!put(format!("{p}/{junk}/camera/pose"), vec![0x5A; 1 << 20]));
            big += 1;
            next_big += Duration::from_secs_f64(args.big_every_s);
        }
        k += 1;
    }
    let wall = t0.elapsed().as_secs_f64();
    let mut j = format!(
        "{{\"seconds\": {wall:.3}, \"messages\": {}, \"payloads_1mb\": {big}, \"put_errors\": {failed}",
        counts.iter().sum::<u64>()
    );
    for (name, c) in KINDS.iter().zip(counts) {
        j.push_str(&format!(", \"{name}\": {c}"));
    }
    j.push('}');
    let _ = s.close().wait();
    Ok(j)
}

fn main() -> ExitCode {
    let args = Args::parse();
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.seconds.is_finite() && args.seconds > 0.0) {
        eprintln!("relnav-attacker: error: --rate-hz and --seconds must be > 0");
        return ExitCode::from(2);
    }
    if args.bus.zenoh_config.is_none() && args.bus.connect.is_empty() {
        eprintln!("relnav-attacker: error: give --connect ENDPOINT or --zenoh-config FILE");
        return ExitCode::from(2);
    }
    tools::finish("relnav-attacker", run(&args), args.out.as_deref(), |p, bytes| {
        std::fs::write(p, bytes).map_err(|e| format!("cannot write {}: {e}", p.display()))
    })
}
