//! What the load generator and the attacker share: the bus arguments, the client session
//! they open, the SPHERES configuration they send and the end of their `main` (the JSON
//! result out, the exit code).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use relnav_wire::{Configure, InitMode, MeanPropagation, RmekfNoise, TargetId};
use zenoh::{Session, Wait};

/// The SPHERES satellite the soak flies (the Rust test kit's fixture, the same numbers as
/// tests/bus_support.py `default_setup`).
#[path = "../../relnav-core/tests/common/spheres.rs"]
mod spheres;
pub use spheres::{SPHERES_INERTIA_KG_M2 as INERTIA_KG_M2, SPHERES_MASS_KG as MASS_KG};

/// The bus arguments of both binaries (`#[command(flatten)]`).
#[derive(Debug, clap::Args)]
pub struct BusArgs {
    /// A Zenoh JSON5 configuration to start from (e.g. the camera's mutual-TLS client
    /// config); the session is always a client that listens on nothing, scouting off.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Router endpoint to connect to (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Key prefix of the bus.
    #[arg(long, default_value = "relnav")]
    pub prefix: String,
}

impl BusArgs {
    /// The session's configuration ([`client_config`]).
    pub fn config(&self) -> Result<zenoh::Config, String> {
        client_config(self.zenoh_config.as_ref(), &self.connect)
    }
}

/// A client session's configuration: the file (if any), then client mode, no listening,
/// the endpoints, no scouting (and without a file a quick reconnection schedule).
pub fn client_config(file: Option<&PathBuf>, connect: &[String]) -> Result<zenoh::Config, String> {
    let mut c = match file {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| format!("--zenoh-config {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let mut set =
        |key: &str, value: String| c.insert_json5(key, &value).map_err(|e| format!("zenoh config {key} = {value}: {e}"));
    set("mode", "\"client\"".into())?;
    set("listen/endpoints", "[]".into())?;
    if !connect.is_empty() {
        let list: Vec<String> = connect.iter().map(|e| format!("{e:?}")).collect();
        set("connect/endpoints", format!("[{}]", list.join(",")))?;
    }
    if file.is_none() {
        set("connect/retry", r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#.into())?;
    }
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    Ok(c)
}

/// Open a session with `config`, retrying for `timeout` while the router does not answer.
pub fn open(config: zenoh::Config, timeout: Duration) -> Result<Session, String> {
    let deadline = Instant::now() + timeout;
    loop {
        match zenoh::open(config.clone()).wait() {
            Ok(s) => return Ok(s),
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(200)),
            Err(e) => return Err(format!("cannot open the Zenoh session within {} s: {e}", timeout.as_secs_f64())),
        }
    }
}

/// The SPHERES configuration of one target: both filters, a given start `x0` at t = 0 with
/// `p0 = diag(p0_diag)`, the noise PSDs of the soak, no gate, 10 ms substeps.
pub fn configure(target: TargetId, run_id: u64, x0: [f64; 13], p0_diag: [f64; 12]) -> Configure {
    let d3 = |v: f64| [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v];
    let mut p0 = [0.0; 144];
    for (i, v) in p0_diag.into_iter().enumerate() {
        p0[i * 13] = v;
    }
    Configure {
        target,
        run_id,
        filters: 3,
        init: InitMode::Given,
        mean_propagation: MeanPropagation::Rk4,
        mass_kg: MASS_KG,
        inertia_kg_m2: INERTIA_KG_M2,
        force_psd_n2_s: d3(1e-8),
        torque_psd_n2m2_s: d3(1e-10),
        gate_probability: 0.0,
        max_substep_s: 0.01,
        t0_s: 0.0,
        x0,
        p0_12x12: p0,
        rmekf_dof: relnav_core::filter::config::DEFAULT_STUDENT_T_DOF,
        rmekf_r_is_covariance: false,
        rmekf_max_iterations: relnav_core::filter::config::DEFAULT_STUDENT_T_MAX_ITERATIONS as u8,
        rmekf_tolerance: relnav_core::filter::config::DEFAULT_STUDENT_T_TOLERANCE,
        rmekf_noise: RmekfNoise::StudentT,
        history_len: 0,
        rmekf_outlier_rate: relnav_core::filter::config::DEFAULT_OUTLIER_RATE,
        rmekf_outlier_factor: relnav_core::filter::config::DEFAULT_OUTLIER_FACTOR,
    }
}

/// The end of both binaries' `main`: the run's JSON `result` written by `write` to `out`
/// (each binary's own way of writing a file), or printed to stdout without `out`; exit 0,
/// or 1 after `{program}: error: {e}` on stderr when the run or the write failed.
pub fn finish(
    program: &str,
    result: Result<String, String>,
    out: Option<&Path>,
    write: impl FnOnce(&Path, &[u8]) -> Result<(), String>,
) -> ExitCode {
    let written = result.and_then(|json| match out {
        Some(p) => write(p, format!("{json}\n").as_bytes()),
        None => {
            println!("{json}");
            Ok(())
        }
    });
    match written {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{program}: error: {e}");
            ExitCode::from(1)
        }
    }
}
