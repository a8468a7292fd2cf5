//! criterion benchmarks: `quest/3`, `quest/10`, `quest/50`, `quest_from_profile/10`, `qmethod/3`,
//! `attitude_covariance/3`, `calibrate/18`,
//! `calibrate_multi/40x18`, `ekf_update/3`, `ekf_update/45` (3 and 10 stars, sequential Joseph form) and
//! `ekf_update_info/3`, `ekf_update_info/45` (information form), `screen_pairs/1000` and
//! `screen_pairs/100000` (the interstar-angle screen of one frame), `pair_angles/1000` and
//! `pair_angles/100000` (the interstar statistic's pair angles of one frame against its catalog's).
//! Run: `cargo bench -p starcal-benches` (figures in target/criterion).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use starcal_benches::{calib_columns, calib_frames, quest_input, CalibColumns};
use starcal_core::attitude::quest;
use starcal_core::calib::{calibrate, CalibOptions, Columns};
use starcal_core::{Camera, Model};
use std::hint::black_box;

fn bench_quest(c: &mut Criterion) {
    let mut g = c.benchmark_group("quest");
    for n in [3usize, 10, 50] {
        let (b, v) = quest_input(n, 7);
        assert_eq!(b.len(), n, "not enough stars for quest/{n}");
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
            bch.iter(|| quest(black_box(&b), black_box(&v), None));
        });
    }
    g.finish();
    // The solver alone, on a given attitude profile matrix (no input checks or accumulation).
    let (b, v) = quest_input(10, 7);
    let mut bm = starcal_core::Mat3::zeros();
    for (w, x) in b.iter().zip(&v) {
        bm += w * x.transpose() * 0.1;
    }
    c.bench_function("quest_from_profile/10", |bch| {
        bch.iter(|| starcal_core::attitude::quest::quest_from_profile(black_box(&bm)));
    });
    // the small attitude functions of the Python API, for their call overhead
    let (b, v) = quest_input(3, 7);
    c.bench_function("qmethod/3", |bch| {
        bch.iter(|| starcal_core::attitude::qmethod(black_box(&b), black_box(&v), None));
    });
    let sigma = [1e-5; 3];
    c.bench_function("attitude_covariance/3", |bch| {
        bch.iter(|| starcal_core::attitude::covariance(black_box(&b), black_box(&sigma)));
    });
}

/// The interstar-angle screen of one frame of `n` stars in a 17° field, every tenth star's
/// catalog direction 0.6° off (the frames of 10^5 stars a diagnosis screens twice).
fn bench_screen(c: &mut Criterion) {
    let mut g = c.benchmark_group("screen_pairs");
    g.sample_size(10);
    for n in [1000usize, 100_000] {
        let mut rng = starcal_core::sim::Rng::new(5);
        let (mut body, mut inertial) = (Vec::new(), Vec::new());
        for i in 0..n {
            let b = starcal_core::Vec3::new(
                rng.uniform_in(-0.15, 0.15),
                rng.uniform_in(-0.15, 0.15),
                1.0,
            )
            .normalize();
            let off = if i % 10 == 3 { 0.01 } else { 0.0 };
            body.push(b);
            inertial.push(starcal_core::Vec3::new(b.z, b.x + off, b.y).normalize());
        }
        let mut out = vec![false; n];
        // checked before the benchmark, which a filter may skip
        starcal_core::attitude::screen_pairs(&body, &inertial, &mut out).unwrap();
        assert_eq!(
            out.iter().filter(|&&o| o).count(),
            n / 10,
            "the screen flags the stars moved"
        );
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
            bch.iter(|| {
                starcal_core::attitude::screen_pairs(
                    black_box(&body),
                    black_box(&inertial),
                    &mut out,
                )
                .unwrap()
            });
        });
    }
    g.finish();
}

/// The interstar statistic's inner loop: the angles of a frame's pairs (every pair of 1000
/// stars, 64 partners each of 10^5) summed against the catalog's, as `diagnose` does it for
/// every replica of the gap test.
fn bench_pair_angles(c: &mut Criterion) {
    let mut g = c.benchmark_group("pair_angles");
    g.sample_size(10);
    for n in [1000usize, 100_000] {
        let mut rng = starcal_core::sim::Rng::new(7);
        let dirs: Vec<starcal_core::Vec3> = (0..n)
            .map(|_| {
                starcal_core::Vec3::new(
                    rng.uniform_in(-0.15, 0.15),
                    rng.uniform_in(-0.15, 0.15),
                    1.0,
                )
                .normalize()
            })
            .collect();
        let mut cat = Vec::new();
        starcal_core::calib::pair_angles(&dirs, |_, a| cat.extend_from_slice(a));
        for (i, c) in cat.iter_mut().enumerate() {
            *c += 1e-6 * (i % 7) as f64;
        }
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
            bch.iter(|| {
                let mut sum = 0.0;
                starcal_core::calib::pair_angles(black_box(&dirs), |k, angles| {
                    for (a, b) in angles.iter().zip(&cat[k..]) {
                        sum += (a - b) * (a - b);
                    }
                });
                sum
            });
        });
    }
    g.finish();
}

/// Rows to frames, detector and units checks, calibration and before/after metrics: the Rust work of
/// `starcal.calibrate(..., robust=False)`.
fn calibrate_columns(
    nominal: &Camera,
    cols: &CalibColumns,
    opts: &CalibOptions,
) -> Result<starcal_core::calib::Report, starcal_core::Error> {
    let g = Columns {
        frame: &cols.0,
        x_px: &cols.1,
        y_px: &cols.2,
        ra_deg: &cols.3,
        dec_deg: &cols.4,
        temp_c: None,
    }
    .group()?;
    g.check_detector(nominal)?;
    g.check_scale(nominal)?;
    starcal_core::calib::calibrate_report(nominal, &g.frames, opts)
}

fn bench_calibrate(c: &mut Criterion) {
    let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
    let opts = CalibOptions::all_free(&nominal);
    let one = calib_frames(1, 18, 3);
    let mut g = c.benchmark_group("calibrate");
    g.bench_function("18", |b| {
        b.iter(|| calibrate(black_box(&nominal), black_box(&one), &opts));
    });
    // what `starcal.calibrate(..., robust=False)` does in Rust: the calibration, the nominal
    // camera's best attitudes and the before/after metrics
    g.bench_function("report_18", |b| {
        b.iter(|| {
            starcal_core::calib::calibrate_report(black_box(&nominal), black_box(&one), &opts)
        });
    });
    // the whole of `starcal.calibrate(..., robust=False)` in Rust, from the same rows as the
    // Python benchmark: grouping the rows into frames, the units check and the report
    let cols = calib_columns(1, 18, 3);
    g.bench_function("columns_18", |b| {
        b.iter(|| calibrate_columns(black_box(&nominal), black_box(&cols), &opts));
    });
    g.finish();
    let many = calib_frames(40, 18, 4);
    let mut g = c.benchmark_group("calibrate_multi");
    g.bench_function("40x18", |b| {
        b.iter(|| calibrate(black_box(&nominal), black_box(&many), &opts));
    });
    g.bench_function("report_40x18", |b| {
        b.iter(|| {
            starcal_core::calib::calibrate_report(black_box(&nominal), black_box(&many), &opts)
        });
    });
    let cols = calib_columns(40, 18, 4);
    g.bench_function("columns_40x18", |b| {
        b.iter(|| calibrate_columns(black_box(&nominal), black_box(&cols), &opts));
    });
    g.finish();
}

fn bench_ekf(c: &mut Criterion) {
    use starcal_core::ekf::UpdateForm;
    for (form, name) in [
        (UpdateForm::SequentialJoseph, "ekf_update"),
        (UpdateForm::Information, "ekf_update_info"),
    ] {
        let mut g = c.benchmark_group(name);
        // named by the number of star pairs: 3 stars -> 3 pairs (`Ekf<3>`, a filter sized for
        // three-star frames), 10 stars -> 45 pairs (`Ekf<10>`)
        ekf_case::<3>(&mut g, form);
        ekf_case::<10>(&mut g, form);
        g.finish();
    }
}

fn ekf_case<const N: usize>(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    form: starcal_core::ekf::UpdateForm,
) {
    use starcal_core::ekf::{Ekf, EkfConfig};
    let (cam, stars) = starcal_benches::ekf_input();
    let f0 = Ekf::<N>::new(
        starcal_benches::ekf_x0(),
        EkfConfig {
            form,
            ..EkfConfig::default()
        },
    )
    .unwrap();
    // a frame of N stars, named by its N (N - 1) / 2 pairs
    g.bench_function(BenchmarkId::from_parameter(N * (N - 1) / 2), |b| {
        // each iteration updates a fresh copy of the same filter (hot in L1, included in the
        // time); a batch of copies made beforehand (`iter_batched_ref`) would time cache
        // misses on them instead
        b.iter(|| {
            let mut f = f0.clone();
            let r = f.update(&cam, black_box(&stars[..N]), -10.0);
            black_box(&f);
            r
        });
    });
}

/// A 300-frame sequence of 90-star frames (a 25-degree tracker): the CLI's and Python's filter
/// (`Ekf<32>`, three interleaved groups of 30 stars a frame, `update_many`) and one that takes
/// every pair at once (`Ekf<96>`, 4005 pairs a frame), both forms.
fn bench_ekf_sequence(c: &mut Criterion) {
    use starcal_core::ekf::{Ekf, EkfConfig, UpdateForm};
    let (cam, frames) = starcal_benches::ekf_sequence(300, 90, 5);
    let mut g = c.benchmark_group("ekf_sequence");
    g.sample_size(10);
    for (form, name) in [
        (UpdateForm::SequentialJoseph, "joseph"),
        (UpdateForm::Information, "info"),
    ] {
        let cfg = EkfConfig {
            centroid_sigma_rad: 0.05 / 3000.0,
            form,
            ..EkfConfig::default()
        };
        g.bench_function(format!("300x90_groups32_{name}"), |b| {
            b.iter(|| {
                let mut f = Ekf::<32>::new(starcal_benches::ekf_x0(), cfg).unwrap();
                for (stars, t) in &frames {
                    black_box(f.update_many(&cam, black_box(stars), *t).unwrap());
                }
                f.x
            });
        });
        g.bench_function(format!("300x90_all_{name}"), |b| {
            b.iter(|| {
                let mut f = Ekf::<96>::new(starcal_benches::ekf_x0(), cfg).unwrap();
                for (stars, t) in &frames {
                    black_box(f.update_many(&cam, black_box(stars), *t).unwrap());
                }
                f.x
            });
        });
    }
    g.finish();
}

criterion_group!(
    benches,
    bench_quest,
    bench_calibrate,
    bench_ekf,
    bench_ekf_sequence,
    bench_screen,
    bench_pair_angles
);
criterion_main!(benches);
