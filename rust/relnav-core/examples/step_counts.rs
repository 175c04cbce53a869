//! A fixed amount of filter work, for instruction counting with callgrind (noise-free on a
//! shared machine, unlike wall time): `cargo build --release -p relnav-core --example
//! step_counts` then `valgrind --tool=callgrind target/release/examples/step_counts mekf 2000`.
//! Runs `steps` 100 Hz steps (predict 10 ms + update) of the chosen filter (`mekf`, `ukf`,
//! `rmekf`), or
//! as many 25-point batches of bare RK4 steps (`rk4x25`), on the criterion benchmark's
//! fixture, coasting or with `thrust` as the third argument, and prints the mean wall time per
//! step and the fastest 200-step cycle's (for quick A/B checks on a noisy machine; criterion
//! gives the reported numbers).
use std::hint::black_box;

use relnav_core::propagate::rk4_step;
use relnav_core::{Filter, Inputs, Mekf, Rmekf, StateVector, Ukf};

/// The shared test kit (the benchmark fixture).
#[path = "../tests/common/mod.rs"]
mod common;
use common::{bench_config, bench_measurements, bench_p0, coast, paper_x0, spheres, thrust};

/// Runs `steps` filter steps from `start` in cycles of one pass over the measurements;
/// returns the fastest cycle's time per step (ns).
fn run<F: Filter>(start: F, u: Inputs, steps: usize) -> f64 {
    let ms = bench_measurements(&u);
    let mut best = f64::INFINITY;
    for _ in 0..steps.div_ceil(ms.len()) {
        let mut f = start.clone();
        let t0 = std::time::Instant::now();
        for m in &ms {
            black_box(f.process(black_box(m), black_box(&u)).unwrap());
        }
        best = best.min(t0.elapsed().as_nanos() as f64 / ms.len() as f64);
        black_box(f.state());
    }
    best
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map(String::as_str).unwrap_or("mekf");
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let u = if args.get(3).is_some_and(|s| s == "thrust") { thrust() } else { coast() };
    let t0 = std::time::Instant::now();
    let best = match what {
        "mekf" => run(Mekf::new(&bench_config(), &paper_x0(), &bench_p0(), 0.0).unwrap(), u, steps),
        "ukf" => run(Ukf::new(&bench_config(), &paper_x0(), &bench_p0(), 0.0).unwrap(), u, steps),
        "rmekf" => run(Rmekf::new(&bench_config(), &paper_x0(), &bench_p0(), 0.0).unwrap(), u, steps),
        "rk4x25" => {
            let b = spheres();
            let xs: [StateVector; 25] = [paper_x0().to_vector(); 25];
            let mut best = f64::INFINITY;
            for _ in 0..steps.div_ceil(200) {
                let t = std::time::Instant::now();
                for _ in 0..200 {
                    let mut out = [StateVector::zeros(); 25];
                    for (o, xi) in out.iter_mut().zip(black_box(&xs).iter()) {
                        *o = rk4_step(&b, xi, black_box(&u), 0.01);
                    }
                    black_box(out);
                }
                best = best.min(t.elapsed().as_nanos() as f64 / 200.0);
            }
            best
        }
        other => {
            eprintln!("unknown workload {other:?}: use mekf, ukf, rmekf or rk4x25");
            std::process::exit(2);
        }
    };
    let steps = steps.div_ceil(200) * 200;
    println!("{what} {} ns/step (mean), {best:.0} ns/step (fastest cycle of 200)", t0.elapsed().as_nanos() as f64 / steps as f64);
}
