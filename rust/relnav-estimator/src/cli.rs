//! Command-line arguments and the Zenoh configuration they make.

use std::path::PathBuf;

use clap::{Parser, ValueEnum};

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
    /// Most warnings logged per second (refused payloads, gaps, ...); the rest are counted
    /// and summarised once a second. 0: log every one.
    #[arg(long, default_value_t = 50)]
    pub log_warnings_per_s: u32,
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
        let on = if self.scouting { "true" } else { "false" };
        set(&mut c, "scouting/multicast/enabled", on.into())?;
        set(&mut c, "scouting/gossip/enabled", on.into())?;
        Ok(c)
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
        if !(self.state_timeout_s.is_finite() && self.state_timeout_s >= 0.0) {
            return Err(format!("--state-timeout-s must be >= 0, got {}", self.state_timeout_s));
        }
        if self.max_targets == 0 {
            return Err("--max-targets must be at least 1".into());
        }
        Ok(())
    }
}
