//! Criterion benchmarks of late measurements (`filter::late`): a 100 Hz step through a
//! plain `Track` and through a `LateTrack` (history 32: the snapshot each step keeps), side
//! by side, and the cost of one measurement that arrives 1, 5 or 20 images late (it is
//! inserted and the images after it are filtered again), for the MEKF and the UKF.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use nalgebra::Vector3;
use relnav_core::filter::late::LateTrack;
use relnav_core::{FilterKind, Measurement, Track, TrackStart};

/// The shared test kit (the benchmark fixture).
#[path = "../tests/common/mod.rs"]
mod common;
use common::{bench_config, bench_measurements, bench_p0, coast, paper_x0};

const HISTORY: usize = 32;

fn track(kind: FilterKind) -> Track {
    let start = TrackStart::Given { state: paper_x0(), t0_s: 0.0 };
    Track::new(kind, &bench_config(), start, &bench_p0(), Vector3::zeros()).unwrap()
}

fn bench(c: &mut Criterion) {
    let u = coast();
    let ms: Vec<Measurement> = bench_measurements(&u);
    for (kind, name) in [(FilterKind::Mekf, "mekf"), (FilterKind::Ukf, "ukf")] {
        // in order: one step per iteration over the cycle, restarting at its end
        let start = track(kind);
        let mut t = start.clone();
        let mut k = 0usize;
        c.bench_function(&format!("{name}_track_step_in_order"), |b| {
            b.iter(|| {
                if k == ms.len() {
                    t = start.clone();
                    k = 0;
                }
                let r = t.process(black_box(&ms[k]), black_box(&u)).unwrap();
                k += 1;
                r
            })
        });
        let lstart = LateTrack::new(track(kind), HISTORY).unwrap();
        let mut lt = lstart.clone();
        let mut k = 0usize;
        c.bench_function(&format!("{name}_late_track_step_in_order"), |b| {
            b.iter(|| {
                if k == ms.len() {
                    lt = lstart.clone();
                    k = 0;
                }
                let r = lt.process(black_box(&ms[k]), black_box(&u), k as u64).unwrap();
                k += 1;
                r
            })
        });
        // one late measurement: the history holds images 0..=HISTORY except `HISTORY - back`
        for back in [1usize, 5, 20] {
            let missing = HISTORY - back;
            let mut prepared = LateTrack::new(track(kind), HISTORY).unwrap();
            for (i, m) in ms.iter().enumerate().take(HISTORY + 1) {
                if i != missing {
                    prepared.process(m, &u, i as u64).unwrap();
                }
            }
            c.bench_function(&format!("{name}_late_measurement_{back}_back"), |b| {
                b.iter_batched(
                    || prepared.clone(),
                    |mut p| {
                        let r = p.process(black_box(&ms[missing]), black_box(&u), missing as u64).unwrap();
                        assert_eq!(r.0.refiltered, back);
                        (p, r)
                    },
                    BatchSize::SmallInput,
                )
            });
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(std::time::Duration::from_secs(3)).warm_up_time(std::time::Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
