//! Command-line arguments and the Zenoh configuration they make.

use std::path::PathBuf;

use clap::{Parser, ValueEnum};

use crate::limits::Limits;
use crate::workers::Settings;

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    /// Peer: talks directly to the peers it listens for or connects to (default).
    Peer,
    /// Client: goes through a router (`--connect` its endpoint).
    Client,
    /// Router: routes for others too (a one-process bus hub).
    Router,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// The relnav estimator: subscribes to camera poses on `<prefix>/<target>/camera/pose`,
/// runs the MEKF and the UKF of relnav-core for every configured target, and publishes
/// `<prefix>/<target>/estimate/{mekf,ukf,status}`. See docs/wire.md and docs/distributed.md.
#[derive(Debug, Clone, Parser)]
#[command(name = "relnav-estimator", version)]
pub struct Args {
    /// Zenoh mode.
    #[arg(long, value_enum, default_value_t = Mode::Peer)]
    pub mode: Mode,
    /// Endpoint to listen on (repeatable), e.g. `tcp/127.0.0.1:7447`. Peer and router
    /// default to `tcp/127.0.0.1:7447`; a client listens on nothing.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. a router's `tcp/10.0.0.1:7447`.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Turn on multicast and gossip scouting (off by default: only explicit endpoints).
    #[arg(long)]
    pub scouting: bool,
    /// A Zenoh JSON5 configuration file to start from (TLS, access control, ...); the flags
    /// above are applied on top of it.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Key prefix of the bus.
    #[arg(long, default_value = "relnav")]
    pub prefix: String,
    /// Serve only these targets (repeatable); default: every target (`<prefix>/*/...`).
    #[arg(long = "target", value_name = "NAME")]
    pub targets: Vec<String>,
    /// Name of this estimator in its liveliness token `<prefix>/estimator/<id>`.
    #[arg(long, default_value = "0")]
    pub id: String,
    /// Most targets served at once; poses or configurations for more are refused and counted.
    #[arg(long, default_value_t = 1024)]
    pub max_targets: usize,
    /// Longest wait (s) after an end-of-run for poses still in flight before the run is
    /// closed with the difference reported as missing.
    #[arg(long, default_value_t = 2.0)]
    pub end_of_run_wait_s: f64,
    /// How long (s) to keep retrying to open the session when the endpoints to connect to
    /// do not answer yet (a router started after the estimator).
    #[arg(long, default_value_t = 30.0)]
    pub open_timeout_s: f64,
    /// Close and forget a target after this long (s) without any payload for it (its
    /// simulator died or moved on): the final status is published and its state and
    /// publishers are freed. 0: never.
    #[arg(long, default_value_t = 300.0)]
    pub state_timeout_s: f64,
    /// How long (s) a target whose run has ended keeps its slot (a simulator running one
    /// run after another keeps it); then the slot and its publishers are freed.
    #[arg(long, default_value_t = 10.0)]
    pub linger_s: f64,
    /// Most warnings logged per second (refused payloads, gaps, ...); the rest are counted
    /// and summarised once a second. 0: log every one.
    #[arg(long, default_value_t = 50)]
    pub log_warnings_per_s: u32,
    /// Worker threads that run the filters (each target is served by one at a time);
    /// 0: one per core, at least 2.
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
    /// Longest prediction one pose may ask for (s): a pose further than this after its
    /// stream's last one is refused (`gap_too_long`).
    #[arg(long, default_value_t = Limits::default().max_gap_s)]
    pub max_gap_s: f64,
    /// Most substeps one pose may cost a filter (the compute budget; `over_compute_budget`).
    #[arg(long, default_value_t = Limits::default().max_substeps_per_pose)]
    pub max_substeps_per_pose: usize,
    /// Most sequence numbers one pose may skip (`sequence_jump`).
    #[arg(long, default_value_t = Limits::default().max_seq_skip)]
    pub max_seq_skip: u64,
    /// Largest |F| / m of a pose's thruster force (m/s²; `input_out_of_range`).
    #[arg(long, default_value_t = Limits::default().max_accel_m_s2)]
    pub max_accel_m_s2: f64,
    /// Largest |τ| / I_min of a pose's thruster torque (rad/s²; `input_out_of_range`).
    #[arg(long, default_value_t = Limits::default().max_angular_accel_rad_s2)]
    pub max_angular_accel_rad_s2: f64,
    /// Longest late-pose history a configure may ask for (its `history_len`, poses; a longer
    /// one is refused, `out_of_range_or_enum`); at most 1024.
    #[arg(long, default_value_t = Limits::default().max_history_len)]
    pub max_history_len: usize,
    /// Most payloads waiting for one target's worker (`queue_full` beyond).
    #[arg(long, default_value_t = Limits::default().queue_per_target)]
    pub queue_per_target: usize,
    /// Most payload bytes waiting for all workers together (`queue_full` beyond).
    #[arg(long, default_value_t = Limits::default().max_queued_bytes)]
    pub max_queued_bytes: usize,
    /// Let an end of run with the shutdown flag (for the run in progress) stop the process.
    /// Off by default: anyone who can put on a control key could stop it otherwise.
    #[arg(long)]
    pub allow_remote_shutdown: bool,
    /// Most refusals of targets nobody serves answered a second (the rest are counted);
    /// 0: answer every one.
    #[arg(long, default_value_t = 500)]
    pub answers_per_s: u32,
    /// Zenoh's receive limit for one (fragmented) message, bytes
    /// (`transport/link/rx/max_message_size`): a bigger payload is dropped while it is
    /// reassembled, before it is buffered whole. Messages up to one batch (64 KiB) are
    /// not fragmented; the estimator drops those longer than the longest message unread.
    #[arg(long, default_value_t = 65_536)]
    pub max_message_size: usize,
    /// Publish estimates in batches rather than one network message each (throughput over
    /// latency).
    #[arg(long)]
    pub batching: bool,
    /// Log filter (tracing `EnvFilter` syntax); `RUST_LOG` overrides it.
    #[arg(long, default_value = "info,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn")]
    pub log: String,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl Args {
    /// The state timeout, `None` for never.
    pub fn state_timeout(&self) -> Option<std::time::Duration> {
        (self.state_timeout_s > 0.0).then(|| std::time::Duration::from_secs_f64(self.state_timeout_s))
    }

    /// The Zenoh configuration: the file (if any), then mode, endpoints and scouting (and,
    /// without a file, a quick reconnection schedule).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, String> {
        let mut c = match &self.zenoh_config {
            Some(p) => zenoh::Config::from_file(p).map_err(|e| format!("--zenoh-config {}: {e}", p.display()))?,
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| format!("zenoh config {key} = {value}: {e}"))
        };
        set(&mut c, "mode", format!("{:?}", self.mode.name()))?;
        let listen = if self.listen.is_empty() && self.zenoh_config.is_none() {
            match self.mode {
                Mode::Client => vec![],
                _ => vec!["tcp/127.0.0.1:7447".to_string()],
            }
        } else {
            self.listen.clone()
        };
        if !listen.is_empty() || self.zenoh_config.is_none() {
            set(&mut c, "listen/endpoints", json_list(&listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", json_list(&self.connect))?;
        }
        if self.zenoh_config.is_none() {
            // Reconnect soon after a router restart or a link drop (Zenoh's default waits
            // up to 4 s between attempts).
            set(
                &mut c,
                "connect/retry",
                r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#.into(),
            )?;
        }
        set(&mut c, "transport/link/rx/max_message_size", self.max_message_size.to_string())?;
        let on = if self.scouting { "true" } else { "false" };
        set(&mut c, "scouting/multicast/enabled", on.into())?;
        set(&mut c, "scouting/gossip/enabled", on.into())?;
        Ok(c)
    }

    /// The bounds of every target.
    pub fn limits(&self) -> Limits {
        Limits {
            max_gap_s: self.max_gap_s,
            max_substeps_per_pose: self.max_substeps_per_pose,
            max_seq_skip: self.max_seq_skip,
            max_accel_m_s2: self.max_accel_m_s2,
            max_angular_accel_rad_s2: self.max_angular_accel_rad_s2,
            queue_per_target: self.queue_per_target,
            max_queued_bytes: self.max_queued_bytes,
            allow_remote_shutdown: self.allow_remote_shutdown,
            max_history_len: self.max_history_len,
        }
    }

    /// The dispatcher's settings.
    pub fn settings(&self) -> Settings {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        Settings {
            max_targets: self.max_targets,
            end_wait: std::time::Duration::from_secs_f64(self.end_of_run_wait_s),
            state_timeout: self.state_timeout(),
            linger: std::time::Duration::from_secs_f64(self.linger_s),
            warnings_per_s: self.log_warnings_per_s,
            answers_per_s: self.answers_per_s,
            workers: if self.workers == 0 { cores.max(2) } else { self.workers },
            limits: self.limits(),
        }
    }

    /// Check what clap cannot.
    pub fn validate(&self) -> Result<(), String> {
        if self.prefix.is_empty() || self.prefix.contains(['*', '$', '?', '#']) || self.prefix.ends_with('/') {
            return Err(format!("--prefix {:?}: must be a plain key expression without wildcards", self.prefix));
        }
        for t in &self.targets {
            relnav_wire::TargetId::new(t).map_err(|e| format!("--target {t:?}: {e}"))?;
        }
        relnav_wire::TargetId::new(&self.id).map_err(|e| format!("--id {:?}: {e}", self.id))?;
        if !(self.end_of_run_wait_s.is_finite() && self.end_of_run_wait_s >= 0.0) {
            return Err(format!("--end-of-run-wait-s must be >= 0, got {}", self.end_of_run_wait_s));
        }
        if !(self.open_timeout_s.is_finite() && self.open_timeout_s >= 0.0) {
            return Err(format!("--open-timeout-s must be >= 0, got {}", self.open_timeout_s));
        }
        if !(self.linger_s.is_finite() && self.linger_s >= 0.0) {
            return Err(format!("--linger-s must be >= 0, got {}", self.linger_s));
        }
        if !(self.state_timeout_s.is_finite() && self.state_timeout_s >= 0.0) {
            return Err(format!("--state-timeout-s must be >= 0, got {}", self.state_timeout_s));
        }
        if self.max_targets == 0 {
            return Err("--max-targets must be at least 1".into());
        }
        for (name, v) in [
            ("--max-gap-s", self.max_gap_s),
            ("--max-accel-m-s2", self.max_accel_m_s2),
            ("--max-angular-accel-rad-s2", self.max_angular_accel_rad_s2),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be > 0, got {v}"));
            }
        }
        for (name, v) in [
            ("--max-substeps-per-pose", self.max_substeps_per_pose),
            ("--queue-per-target", self.queue_per_target),
            ("--max-queued-bytes", self.max_queued_bytes),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.max_history_len > crate::limits::HISTORY_LEN_CAP {
            return Err(format!(
                "--max-history-len must be at most {}, got {}",
                crate::limits::HISTORY_LEN_CAP,
                self.max_history_len
            ));
        }
        if self.max_message_size < relnav_wire::MAX_MESSAGE_LEN {
            return Err(format!(
                "--max-message-size must be at least the longest message ({} bytes), got {}",
                relnav_wire::MAX_MESSAGE_LEN,
                self.max_message_size
            ));
        }
        Ok(())
    }
}
