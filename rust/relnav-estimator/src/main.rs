//! relnav-estimator: the Zenoh estimator process (see `docs/wire.md`, `docs/distributed.md`).

/// Admission: only a valid configuration earns a target a slot.
mod admission;
/// Rate budgets of the log and of the refusal answers.
mod budget;
/// Command-line arguments and the Zenoh configuration.
mod cli;
/// The bounds every target is held to.
mod limits;
/// Zenoh session, subscribers, publishers, liveliness, transport events.
mod node;
/// What goes in and out of a target, and the outlets that publish it.
mod outlet;
/// Why a payload was refused, with its stable reason code.
mod refusal;
/// The SPHERES mass properties of the Rust test kit (relnav-core's `tests/common`).
#[cfg(test)]
#[path = "../../relnav-core/tests/common/spheres.rs"]
mod spheres;
/// One target's I/O-free state machine: payloads in, estimates and statuses out.
mod target;
/// Fixtures of the unit tests.
#[cfg(test)]
mod testkit;
/// Per-target queues, the worker pool and the timer: targets isolated from each other.
mod workers;

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

fn main() -> ExitCode {
    let args = cli::Args::parse();
    if let Err(e) = args.validate() {
        eprintln!("relnav-estimator: error: {e}");
        return ExitCode::from(2);
    }
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(&args.log));
    use std::io::IsTerminal;
    let ansi = std::io::stderr().is_terminal();
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).init();
    // Zenoh needs the multi-thread runtime (a current-thread one panics inside it).
    let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("relnav-estimator: error: cannot start the tokio runtime: {e}");
            return ExitCode::from(1);
        }
    };
    match rt.block_on(node::serve(args)) {
        Ok((reason, _)) => {
            tracing::info!(?reason, "stopped cleanly");
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!("{e}");
            eprintln!("relnav-estimator: error: {e}");
            ExitCode::from(1)
        }
    }
}
