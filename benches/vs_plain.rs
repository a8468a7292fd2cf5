//! starcal's hot paths beside plain Rust written for the same jobs ([`starcal_benches::plain`]),
//! in one run: `cargo bench -p starcal-benches --bench vs_plain`, then
//! `python3 benches/vs_plain.py` for the table of ratios (benches/README.md). Each group
//! (`vs_plain_quest/10`, `vs_plain_ekf_update/3`, `vs_plain_ekf_update/45`,
//! `vs_plain_calibrate/18`) times `starcal` and `plain` on the same input, the one of the
//! same-named benchmark in `core.rs`.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "a benchmark fails by panicking"
)]

use criterion::{criterion_group, criterion_main, Criterion};
use starcal_benches::plain;
use starcal_benches::{calib_frames, ekf_input, ekf_x0, quest_input};
use starcal_core::attitude::quest;
use starcal_core::calib::{calibrate, CalibOptions};
use starcal_core::ekf::{Ekf, EkfConfig};
use starcal_core::{Camera, Model};
use std::hint::black_box;

fn bench_quest(c: &mut Criterion) {
    let (b, v) = quest_input(10, 7);
    let (pw, pv) = plain_vectors(&b, &v);
    let mut g = c.benchmark_group("vs_plain_quest/10");
    g.bench_function("starcal", |bch| {
        bch.iter(|| quest(black_box(&b), black_box(&v), None));
    });
    g.bench_function("plain", |bch| {
        bch.iter(|| plain::quest(black_box(&pw), black_box(&pv)));
    });
    g.finish();
}

/// The vectors as plain arrays.
fn plain_vectors(
    b: &[starcal_core::Vec3],
    v: &[starcal_core::Vec3],
) -> (Vec<plain::V3>, Vec<plain::V3>) {
    let a = |x: &starcal_core::Vec3| [x.x, x.y, x.z];
    (b.iter().map(a).collect(), v.iter().map(a).collect())
}

fn bench_ekf(c: &mut Criterion) {
    ekf_case::<3>(c);
    ekf_case::<10>(c);
}

/// A frame of `N` stars (`N (N - 1) / 2` pairs), each filter updated from a fresh copy.
fn ekf_case<const N: usize>(c: &mut Criterion) {
    let (cam, stars) = ekf_input();
    let cfg = EkfConfig::default();
    let f0 = Ekf::<N>::new(ekf_x0(), cfg).unwrap();
    let (p0, ps, f, pp) = plain::ekf_case(N);
    let mut g = c.benchmark_group(format!("vs_plain_ekf_update/{}", N * (N - 1) / 2));
    g.bench_function("starcal", |b| {
        b.iter(|| {
            let mut e = f0.clone();
            let r = e.update(&cam, black_box(&stars[..N]), -10.0);
            black_box(&e);
            r
        });
    });
    g.bench_function("plain", |b| {
        b.iter(|| {
            let mut e = p0.clone();
            let r = e.update::<N>(f, pp, black_box(&ps), -10.0);
            black_box(&e);
            r
        });
    });
    g.finish();
}

fn bench_calibrate(c: &mut Criterion) {
    let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
    let opts = CalibOptions::all_free(&nominal);
    let one = calib_frames(1, 18, 3);
    let (stars, cam0) = plain::calib_case();
    let mut g = c.benchmark_group("vs_plain_calibrate/18");
    g.bench_function("starcal", |b| {
        b.iter(|| calibrate(black_box(&nominal), black_box(&one), &opts));
    });
    g.bench_function("plain", |b| {
        b.iter(|| plain::calibrate(black_box(cam0), black_box(&stars)));
    });
    g.finish();
}

criterion_group!(benches, bench_quest, bench_ekf, bench_calibrate);
criterion_main!(benches);
