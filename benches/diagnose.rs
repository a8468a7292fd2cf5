//! Speed of the sim-to-real diagnosis (issue 4 and 11 target: a 40-frame, 1500-star dataset
//! diagnosed in under 10 s on a 2-core machine, stability included): the whole `diagnose` (the
//! trusted fit from several starts, the gap test with 20 replicas, the breakdown, every
//! candidate of the library scored with 5-fold held-out frames, the structured and noise
//! phases, 20 stability resamples) on blind-suite datasets with a hidden thin prism, none, and
//! a decentering under anisotropic noise that grows with magnitude.
//!
//! `gross/100000_stars_1_thread` and `_2_threads`: the check for gross wrong identifications
//! that runs before the diagnosis proper (each star's direction, the robust QUEST with its
//! interstar-angle screen, each catalog direction back to the detector) on one frame of 10^5
//! stars, whose screen the threads share.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "a test fails by panicking"
)]

use criterion::{criterion_group, criterion_main, Criterion};
use starcal_core::catalog::Catalog;
use starcal_core::diagnose::inject::{self, Scenario};
use starcal_core::diagnose::select::gross_misidentifications;
use starcal_core::diagnose::{diagnose, DataFrame, DiagnoseOptions, Effect, Star};

fn dataset(effects: Vec<(Effect, f64)>) -> starcal_core::diagnose::Dataset {
    let cat = Catalog::bundled().unwrap();
    let s = Scenario::new("bench", effects, 40, 38, 0.05, 77);
    inject::generate(&s, &cat).unwrap()
}

fn bench_diagnose(c: &mut Criterion) {
    let cam = inject::suite_camera();
    let opts = DiagnoseOptions::new(0.05, inject::SUITE_FREE.to_vec());
    let mut g = c.benchmark_group("diagnose");
    g.sample_size(10);
    for (name, effects) in [
        ("40x1520_thin_prism", vec![(Effect::ThinPrism, 2.5e-7)]),
        ("40x1520_null", Vec::new()),
        // real noise under a structured effect: anisotropic and growing with magnitude, so the
        // structured phase runs again with the noise's weights and the noise phase has work
        (
            "40x1520_decentering_real_noise",
            vec![
                (Effect::Decentering, 1.5e-7),
                (Effect::AnisotropicNoise, 2.0),
                (Effect::NoiseVsMagnitude, 1.0),
            ],
        ),
    ] {
        let data = dataset(effects);
        assert_eq!(data.n_stars(), 40 * 38);
        g.bench_function(name, |b| b.iter(|| diagnose(&cam, &data, &opts).unwrap()));
    }
    g.finish();
}

/// One frame of `n` stars scattered over the suite camera's detector at the identity attitude,
/// one in ten of them a wrong identification (its catalog direction 0.01 rad off).
fn large_frame(n: usize) -> starcal_core::diagnose::Dataset {
    let cam = inject::suite_camera();
    let mut rng = starcal_core::sim::Rng::new(11);
    let stars = (0..n)
        .map(|i| {
            let px = starcal_core::Vec2::new(
                rng.uniform_in(0.0, cam.width),
                rng.uniform_in(0.0, cam.height),
            );
            let v = cam.pixel_to_vector(&px).unwrap();
            let off = if i % 10 == 3 { 0.01 } else { 0.0 };
            Star {
                px,
                inertial: starcal_core::Vec3::new(v.x + off, v.y, v.z).normalize(),
                mag: None,
                label: String::new(),
            }
        })
        .collect();
    starcal_core::diagnose::Dataset {
        frames: vec![DataFrame {
            label: String::from("f"),
            stars,
            temp_c: None,
            time_s: None,
        }],
    }
}

fn bench_gross(c: &mut Criterion) {
    let cam = inject::suite_camera();
    let data = large_frame(100_000);
    // checked before the benchmark, which a filter may skip: no star is gross (the screen
    // leaves the wrong ones out of the attitude, whose catalog directions still land)
    let one = gross_misidentifications(&cam, &data, 1).unwrap();
    assert_eq!(gross_misidentifications(&cam, &data, 2).unwrap(), one);
    assert!(one[0].iter().all(|&g| !g));
    let mut g = c.benchmark_group("gross");
    g.sample_size(10);
    for (name, threads) in [("100000_stars_1_thread", 1), ("100000_stars_2_threads", 2)] {
        g.bench_function(name, |b| {
            b.iter(|| gross_misidentifications(&cam, &data, threads).unwrap());
        });
    }
    g.finish();
}

criterion_group!(benches, bench_diagnose, bench_gross);
criterion_main!(benches);
