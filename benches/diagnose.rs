//! Speed of the sim-to-real diagnosis (issue 4 and 11 target: a 40-frame, 1500-star dataset
//! diagnosed in under 10 s on a 2-core machine, stability included): the whole `diagnose` (the
//! trusted fit from several starts, the gap test with 20 replicas, the breakdown, every
//! candidate of the library scored with 5-fold held-out frames, the structured and noise
//! phases, 20 stability resamples) on blind-suite datasets with a hidden thin prism, none, and
//! a decentering under anisotropic noise that grows with magnitude.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "a test fails by panicking"
)]

use criterion::{criterion_group, criterion_main, Criterion};
use starcal_core::catalog::Catalog;
use starcal_core::diagnose::inject::{self, Scenario};
use starcal_core::diagnose::{diagnose, DiagnoseOptions, Effect};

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

criterion_group!(benches, bench_diagnose);
criterion_main!(benches);
