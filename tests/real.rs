//! The diagnosis on the bundled real frames (`data/real/openstartracker`, three ground cameras of
//! openstartracker, MIT; README there) and on simulated frames with poor nominal values.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

use starcal_core::diagnose::engine::Problem;
use starcal_core::diagnose::inject::{self, Scenario};
use starcal_core::diagnose::select::{calibrate_cost, trusted_start};
use starcal_core::diagnose::Dataset;
use starcal_core::{io, Camera, Param};
use std::path::PathBuf;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A real group: its frames and its nominal camera.
fn group(name: &str) -> (Dataset, Camera) {
    let dir = root().join("data/real/openstartracker").join(name);
    let obs = io::parse_obs(&std::fs::read(dir.join("obs.csv")).unwrap(), "obs.csv").unwrap();
    let text = std::fs::read_to_string(dir.join("camera.toml")).unwrap();
    let cf = io::parse_camera(&text, "camera.toml").unwrap();
    (obs.dataset(), cf.camera)
}

/// Every parameter of the model free, as `starcal diagnose` does without a `free` list.
fn all_free(cam: &Camera) -> Vec<Param> {
    Param::ALL
        .into_iter()
        .filter(|p| cam.has_param(*p) && *p != Param::Fy)
        .collect()
}

fn problem<'a>(data: &'a Dataset, cam: &Camera, free: Vec<Param>) -> Problem<'a> {
    Problem::new(data, *cam, free, 1.0, None)
}

#[test]
fn the_trusted_fit_reaches_at_least_what_calibrate_reaches_on_real_groups() {
    for name in ["sci", "xmas", "feb16"] {
        let (data, cam) = group(name);
        let p = problem(&data, &cam, all_free(&cam));
        let trusted = trusted_start(&p).unwrap();
        let cal = calibrate_cost(&p).unwrap();
        eprintln!("{name}: trusted {} calibrate {cal}", trusted.sum_sq);
        assert!(
            trusted.sum_sq <= cal * (1.0 + 1e-9),
            "{name}: trusted cost {} above calibrate's {cal}",
            trusted.sum_sq
        );
    }
    // xmas: the minimum calibrate finds (x0 near 1039 px), not the one near 556 px that a fit
    // from the nominal centre stops in
    let (data, cam) = group("xmas");
    let p = problem(&data, &cam, all_free(&cam));
    let t = trusted_start(&p).unwrap();
    let rms = (t.sum_sq / (2 * t.n_inliers) as f64).sqrt();
    assert!(rms < 0.85, "{rms}");
    assert!((t.state.camera.get(Param::X0) - 1039.0).abs() < 10.0);
}

#[test]
fn the_trusted_fit_reaches_the_truth_from_poor_nominal_values() {
    let cat = starcal_core::catalog::Catalog::bundled().unwrap();
    let s = Scenario::new("poor-nominal", Vec::new(), 12, 30, 0.05, 77);
    let data = inject::generate(&s, &cat).unwrap();
    let truth = inject::suite_camera();
    let (nominal, free) = inject::poor_nominal();
    let p = problem(&data, &nominal, free);
    let t = trusted_start(&p).unwrap();
    let cal = calibrate_cost(&p).unwrap();
    assert!(t.sum_sq <= cal * (1.0 + 1e-9), "{} > {cal}", t.sum_sq);
    let rms = (t.sum_sq / (2 * t.n_inliers) as f64).sqrt();
    assert!((rms - 0.05).abs() < 0.005, "{rms}");
    assert!((t.state.camera.get(Param::F) - truth.get(Param::F)).abs() < 1.0);
    assert!((t.state.camera.get(Param::X0) - truth.get(Param::X0)).abs() < 1.0);
}
