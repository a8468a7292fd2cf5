//! Speed of the sim-to-real diagnosis (issue 4 target: a 40-frame, 1500-star dataset diagnosed
//! in under 10 s on a 2-core machine): the whole `diagnose` (gap test with 20 replicas, the
//! breakdown, every candidate of the library scored with 5-fold held-out frames, greedy
//! selection) on a blind-suite dataset with a hidden thin prism, and the null dataset.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{criterion_group, criterion_main, Criterion};
use starcal_core::catalog::Catalog;
use starcal_core::diagnose::inject::{self, Scenario};
use starcal_core::diagnose::{diagnose, DiagnoseOptions, Effect};

fn dataset(effects: Vec<(Effect, f64)>) -> starcal_core::diagnose::Dataset {
    let cat = Catalog::bundled().unwrap();
    let s = Scenario {
        name: String::from("bench"),
        effects,
        n_frames: 40,
        max_stars: 38,
        noise_px: 0.05,
        seed: 77,
    };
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
    ] {
        let data = dataset(effects);
        assert_eq!(data.n_stars(), 40 * 38);
        g.bench_function(name, |b| b.iter(|| diagnose(&cam, &data, &opts).unwrap()));
    }
    g.finish();
}

criterion_group!(benches, bench_diagnose);
criterion_main!(benches);
