//! `starcal-icount OP N`: runs one core operation `N` times on the benchmark inputs, for
//! instruction counting under valgrind (`scripts/icount`): counts do not move with the load of
//! the machine, so a regression shows without timing noise. `N = 0` runs only the setup, which
//! the script subtracts.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "a test fails by panicking"
)]

use starcal_benches::{calib_frames, ekf_input, ekf_x0, plain, quest_input};
use starcal_core::attitude::quest;
use starcal_core::calib::{calibrate, CalibOptions};
use starcal_core::ekf::{Ekf, EkfConfig, UpdateForm};
use starcal_core::{Camera, Model};
use std::hint::black_box;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(op), Some(n)) = (
        args.get(1),
        args.get(2).and_then(|s| s.parse::<usize>().ok()),
    ) else {
        eprintln!("usage: starcal-icount OP N   (OP: quest/3 quest/10 quest/50 ekf_update/3 ekf_update/45 ekf_update_info/3 ekf_update_info/45 calibrate/18, and plain_quest/10 plain_ekf_update/3 plain_ekf_update/45 plain_calibrate/18 of the plain Rust floor)");
        std::process::exit(2);
    };
    match op.as_str() {
        "quest/3" | "quest/10" | "quest/50" => {
            let k: usize = op[6..].parse().unwrap();
            let (b, v) = quest_input(k, 7);
            for _ in 0..n {
                black_box(quest(black_box(&b), black_box(&v), None).unwrap());
            }
        }
        "ekf_update/3" | "ekf_update/45" | "ekf_update_info/3" | "ekf_update_info/45" => {
            let form = if op.starts_with("ekf_update_info") {
                UpdateForm::Information
            } else {
                UpdateForm::SequentialJoseph
            };
            // as the criterion benchmarks: `Ekf<3>` for 3 stars, `Ekf<10>` for 10
            if op.ends_with("/3") {
                ekf_runs::<3>(form, n);
            } else {
                ekf_runs::<10>(form, n);
            }
        }
        "calibrate/18" => {
            let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
            let opts = CalibOptions::all_free(&nominal);
            let one = calib_frames(1, 18, 3);
            for _ in 0..n {
                black_box(calibrate(black_box(&nominal), black_box(&one), &opts).unwrap());
            }
        }
        "plain_quest/10" => {
            let (b, v) = quest_input(10, 7);
            let a = |x: &starcal_core::Vec3| [x.x, x.y, x.z];
            let (w, v): (Vec<plain::V3>, Vec<plain::V3>) =
                (b.iter().map(a).collect(), v.iter().map(a).collect());
            for _ in 0..n {
                black_box(plain::quest(black_box(&w), black_box(&v)));
            }
        }
        "plain_ekf_update/3" => plain_ekf_runs::<3>(n),
        "plain_ekf_update/45" => plain_ekf_runs::<10>(n),
        "plain_calibrate/18" => {
            let (stars, cam0) = plain::calib_case();
            for _ in 0..n {
                black_box(plain::calibrate(black_box(cam0), black_box(&stars)));
            }
        }
        other => {
            eprintln!("unknown operation {other}");
            std::process::exit(2);
        }
    }
}

/// `n` updates of a fresh `Ekf<N>` with the benchmark frame's first `N` stars.
fn ekf_runs<const N: usize>(form: UpdateForm, n: usize) {
    let (cam, stars) = ekf_input();
    let f0 = Ekf::<N>::new(
        ekf_x0(),
        EkfConfig {
            form,
            ..EkfConfig::default()
        },
    )
    .unwrap();
    for _ in 0..n {
        let mut f = f0.clone();
        black_box(f.update(&cam, black_box(&stars[..N]), -10.0).unwrap());
        // the updated filter is used, as in the criterion benchmark: its state is written
        black_box(&f);
    }
}

/// `n` updates of a fresh plain filter ([`plain::Ekf`], the same filter as [`ekf_runs`]'s)
/// with the benchmark frame's first `N` stars.
fn plain_ekf_runs<const N: usize>(n: usize) {
    let (p0, ps, f, c) = plain::ekf_case(N);
    for _ in 0..n {
        let mut e = p0.clone();
        black_box(e.update::<N>(f, c, black_box(&ps), -10.0));
        black_box(&e);
    }
}
