//! Where a filter step's time goes: the pieces of one 100 Hz MEKF/UKF step timed one by one
//! on the criterion fixture (`benches/common`), coasting and thrusting. Each figure is the
//! fastest of 200 batches of 200 calls (ns per call), taken in ten rounds over all pieces,
//! which on a shared machine is the most repeatable estimate; `cargo run --release -p relnav-core --example step_parts`.
use std::hint::black_box;

use relnav_core::filter::{health_factor, innovation, linear_update, process_noise, transition_and_noise, ProcessNoise};
use relnav_core::propagate::rk4_step;

#[path = "../benches/common/mod.rs"]
mod common;
use common::{coast, config, measurements, p0, thrust, x0};

/// Fastest batch of 200 calls of `f` over `batches`, in ns per call.
fn fastest_ns<F: FnMut()>(batches: usize, mut f: F) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..batches {
        let t0 = std::time::Instant::now();
        for _ in 0..200 {
            f();
        }
        best = best.min(t0.elapsed().as_nanos() as f64 / 200.0);
    }
    best
}

fn main() {
    let c = config();
    let noise = ProcessNoise::from_config(&c);
    let s = x0();
    let p = p0();
    println!(
        "{:<8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "inputs", "Φ+Qd", "Qd", "ΦPΦᵀ+Qd", "RK4", "update", "health", "validate"
    );
    for (name, u) in [("coast", coast()), ("thrust", thrust())] {
        let ms = measurements(&u);
        let m = &ms[0];
        let (phi, qd) = transition_and_noise(&c.body, &s, &u, &noise, 0.01);
        let x = s.to_vector();
        // ten rounds over all pieces, keeping each piece's fastest: a noisy spell then
        // spoils one round of every piece instead of all rounds of one
        let mut best = [f64::INFINITY; 7];
        for _ in 0..10 {
            let batches = 20;
            let times = [
                fastest_ns(batches, || {
                    let _ = black_box(transition_and_noise(&c.body, black_box(&s), &u, &noise, 0.01));
                }),
                fastest_ns(batches, || {
                    let _ = black_box(process_noise(&c.body, black_box(&s), &u, &noise, 0.01));
                }),
                fastest_ns(batches, || {
                    let _ = black_box(phi.propagate_covariance(black_box(&p)) + qd);
                }),
                fastest_ns(batches, || {
                    let _ = black_box(rk4_step(&c.body, black_box(&x), &u, 0.01));
                }),
                fastest_ns(batches, || {
                    let _ = black_box(linear_update(black_box(&p), &innovation(&s, m), &m.cov, None));
                }),
                fastest_ns(batches, || {
                    let _ = black_box(health_factor("P", black_box(&p)));
                }),
                fastest_ns(batches, || {
                    let _ = black_box(black_box(m).validate());
                }),
            ];
            for (b, t) in best.iter_mut().zip(times) {
                *b = b.min(t);
            }
        }
        print!("{name:<8}");
        for t in best {
            print!(" {t:>8.0}");
        }
        println!();
    }
    println!("(ns per call; MEKF step ≈ Φ+Qd + ΦPΦᵀ+Qd + RK4 + update + health + validate + bookkeeping;");
    println!(" UKF step ≈ Qd + 25 RK4 + update + health + validate + sigma points, GRPs, means and Gram sum)");
}
