//! A fixed amount of filter work, for instruction counting with callgrind (noise-free on a
//! shared machine, unlike wall time): `cargo build --release -p relnav-core --example
//! step_counts` then `valgrind --tool=callgrind target/release/examples/step_counts mekf 2000`.
//! Runs `steps` 100 Hz steps (predict 10 ms + update) of the chosen filter (`mekf`, `ukf`), or
//! as many 25-point batches of bare RK4 steps (`rk4x25`), on the criterion benchmark's
//! fixture, coasting or with `thrust` as the third argument, and prints the mean wall time per
//! step (for quick A/B checks; criterion gives the reported numbers).
use std::hint::black_box;

use relnav_core::filter::Filter;
use relnav_core::propagate::rk4_step;
use relnav_core::{Inputs, Mekf, StateVector, Ukf};

#[path = "../benches/common/mod.rs"]
mod common;
use common::{body, coast, config, measurements, p0, thrust, x0};

fn run<F: Filter>(u: Inputs, steps: usize) {
    let ms = measurements(&u);
    let start = F::new(&config(), &x0(), &p0(), 0.0).unwrap();
    let mut f = start.clone();
    for i in 0..steps {
        if i % ms.len() == 0 {
            f = start.clone();
        }
        black_box(f.process(black_box(&ms[i % ms.len()]), black_box(&u)).unwrap());
    }
    black_box(f.state());
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map(String::as_str).unwrap_or("mekf");
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let u = if args.get(3).is_some_and(|s| s == "thrust") { thrust() } else { coast() };
    let t0 = std::time::Instant::now();
    match what {
        "mekf" => run::<Mekf>(u, steps),
        "ukf" => run::<Ukf>(u, steps),
        "rk4x25" => {
            let b = body();
            let xs: [StateVector; 25] = [x0().to_vector(); 25];
            for _ in 0..steps {
                let mut out = [StateVector::zeros(); 25];
                for (o, xi) in out.iter_mut().zip(black_box(&xs).iter()) {
                    *o = rk4_step(&b, xi, black_box(&u), 0.01);
                }
                black_box(out);
            }
        }
        other => {
            eprintln!("unknown workload {other:?}: use mekf, ukf or rk4x25");
            std::process::exit(2);
        }
    }
    println!("{what} {} ns/step", t0.elapsed().as_nanos() as f64 / steps as f64);
}
