//! Golden data: the seeded simulator must reproduce `tests/golden/*.csv` byte for byte
//! (regeneration command in `tests/golden/README.md`).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

use starcal_core::catalog::Catalog;
use starcal_core::io;
use starcal_core::sim::SimOptions;

#[test]
fn simulator_reproduces_golden_files() {
    let cf = io::parse_camera(include_str!("golden/camera.toml"), "camera.toml").unwrap();
    let opts = SimOptions {
        mag_limit: 6.5,
        noise_px: cf.noise_px.unwrap(),
        max_stars: Some(12),
        epoch: 2000.0,
        margin_px: 2.0,
    };
    let cat = Catalog::bundled().unwrap();
    let (csv, truth) = starcal::simulate::simulate_csv(
        &cf.camera,
        None,
        starcal_core::sim::Sky::Catalog(&cat),
        &opts,
        3,
        12,
        1,
    )
    .unwrap();
    assert_eq!(csv, include_str!("golden/sim_seed1.csv"));
    assert_eq!(truth, include_str!("golden/sim_seed1_truth.csv"));
}

#[test]
fn golden_observations_calibrate_to_the_truth() {
    let obs = io::parse_obs(include_bytes!("golden/sim_seed1.csv"), "sim_seed1.csv").unwrap();
    let cf = io::parse_camera(include_str!("golden/camera.toml"), "camera.toml").unwrap();
    let nominal = starcal_core::Camera::new(
        1024.0,
        1024.0,
        2886.5,
        512.0,
        512.0,
        starcal_core::Model::Radial3,
    );
    let r = starcal_core::calib::calibrate(
        &nominal,
        &obs.frames(),
        &starcal_core::calib::CalibOptions::all_free(&nominal),
    )
    .unwrap();
    for (i, p) in r.free.iter().enumerate() {
        let err = r.camera.get(*p) - cf.camera.get(*p);
        assert!(
            err.abs() < 4.0 * r.sigma[i],
            "{p:?}: {err} vs sigma {}",
            r.sigma[i]
        );
    }
}
