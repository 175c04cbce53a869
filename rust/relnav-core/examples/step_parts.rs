//! Where a filter step's time goes: the pieces of one 100 Hz MEKF/UKF step timed one by one
//! on the benchmark fixture (`tests/common`), coasting and thrusting; then the hand-written
//! Cholesky factor and solve of `relnav_core::linalg` side by side with nalgebra's
//! `Cholesky` on the same matrices (the filters' 12×12 P and 6×6 S). Each figure is the
//! fastest of 20 batches of 200 calls (ns per call), taken in ten rounds over all pieces,
//! which on a shared machine is the most repeatable estimate:
//! `cargo run --release -p relnav-core --example step_parts`.
use std::hint::black_box;

use nalgebra::Cholesky;
use relnav_core::filter::discretize::{process_noise, transition_and_noise, ProcessNoise};
use relnav_core::filter::health::health_factor;
use relnav_core::filter::update::{innovation, linear_update};
use relnav_core::linalg::{cholesky, cholesky_solve};
use relnav_core::propagate::rk4_step;
use relnav_core::{ErrorMatrix, ErrorVector, Matrix6, Vector6};

/// The shared test kit (the benchmark fixture).
#[path = "../tests/common/mod.rs"]
mod common;
use common::{bench_config, bench_measurements, bench_p0, coast, paper_x0, thrust};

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

/// Ten rounds over all `pieces`, keeping each piece's fastest: a noisy spell then spoils one
/// round of every piece instead of all rounds of one.
fn best_of_rounds(pieces: &mut [&mut dyn FnMut()]) -> Vec<f64> {
    let mut best = vec![f64::INFINITY; pieces.len()];
    for _ in 0..10 {
        for (b, piece) in best.iter_mut().zip(pieces.iter_mut()) {
            *b = b.min(fastest_ns(20, &mut **piece));
        }
    }
    best
}

fn print_row(name: &str, times: &[f64]) {
    print!("{name:<8}");
    for t in times {
        print!(" {t:>8.0}");
    }
    println!();
}

fn main() {
    let c = bench_config();
    let noise = ProcessNoise::from_config(&c);
    let s = paper_x0();
    let p = bench_p0();
    println!(
        "{:<8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "inputs", "Φ+Qd", "Qd", "ΦPΦᵀ+Qd", "RK4", "update", "health", "validate"
    );
    for (name, u) in [("coast", coast()), ("thrust", thrust())] {
        let ms = bench_measurements(&u);
        let m = &ms[0];
        let (phi, qd) = transition_and_noise(&c.body, &s, &u, &noise, 0.01);
        let x = s.to_vector();
        let times = best_of_rounds(&mut [
            &mut || {
                black_box(transition_and_noise(&c.body, black_box(&s), &u, &noise, 0.01));
            },
            &mut || {
                black_box(process_noise(&c.body, black_box(&s), &u, &noise, 0.01));
            },
            &mut || {
                black_box(phi.propagate_covariance(black_box(&p)) + qd);
            },
            &mut || {
                black_box(rk4_step(&c.body, black_box(&x), &u, 0.01));
            },
            &mut || {
                let _ = black_box(linear_update(black_box(&p), &innovation(&s, m), &m.cov, None));
            },
            &mut || {
                let _ = black_box(health_factor("P", black_box(&p)));
            },
            &mut || {
                let _ = black_box(black_box(m).validate());
            },
        ]);
        print_row(name, &times);
    }
    println!("(ns per call; MEKF step ≈ Φ+Qd + ΦPΦᵀ+Qd + RK4 + update + health + validate + bookkeeping;");
    println!(" UKF step ≈ Qd + 25 RK4 + update + health + validate + sigma points, GRPs, means and Gram sum)");

    // The hand-written kernels against nalgebra's on the filters' own matrices: a predicted
    // P (12×12, after one coasting step) and the innovation covariance S = H P Hᵀ + R (6×6).
    let (phi, qd) = transition_and_noise(&c.body, &s, &coast(), &noise, 0.01);
    let p12: ErrorMatrix = phi.propagate_covariance(&p) + qd;
    let r = bench_measurements(&coast())[0].cov;
    let s6: Matrix6 = Matrix6::from_fn(|i, j| {
        let rows = relnav_core::filter::measurement::POSE_ROWS;
        p12[(rows[i], rows[j])] + r[(i, j)]
    });
    let b12 = ErrorVector::from_fn(|i, _| (i as f64 * 0.7).sin());
    let b6 = Vector6::from_fn(|i, _| (i as f64 * 0.7).cos());
    let (l12, l6) = (cholesky(&p12).unwrap(), cholesky(&s6).unwrap());
    let (n12, n6) = (Cholesky::new(p12).unwrap(), Cholesky::new(s6).unwrap());
    // the two must agree (to rounding) for the comparison to mean anything
    let d_l = (l12 - n12.l()).abs().max().max((l6 - n6.l()).abs().max());
    let d_x = (cholesky_solve(&l12, &b12) - n12.solve(&b12)).abs().max() / n12.solve(&b12).abs().max();
    assert!(d_l < 1e-12 && d_x < 1e-12, "hand-written and nalgebra Cholesky disagree: factor {d_l:.1e}, solve {d_x:.1e}");
    println!();
    println!("{:<8} {:>8} {:>8} {:>8} {:>8}", "", "chol 12", "solve 12", "chol 6", "solve 6");
    let ours = best_of_rounds(&mut [
        &mut || {
            black_box(cholesky(black_box(&p12)));
        },
        &mut || {
            black_box(cholesky_solve(black_box(&l12), black_box(&b12)));
        },
        &mut || {
            black_box(cholesky(black_box(&s6)));
        },
        &mut || {
            black_box(cholesky_solve(black_box(&l6), black_box(&b6)));
        },
    ]);
    let theirs = best_of_rounds(&mut [
        &mut || {
            black_box(Cholesky::new(black_box(p12)));
        },
        &mut || {
            black_box(black_box(&n12).solve(black_box(&b12)));
        },
        &mut || {
            black_box(Cholesky::new(black_box(s6)));
        },
        &mut || {
            black_box(black_box(&n6).solve(black_box(&b6)));
        },
    ]);
    print_row("linalg", &ours);
    print_row("nalgebra", &theirs);
    println!("(ns per call; factor and solve agree to {d_l:.0e} / {d_x:.0e} relative)");
}
