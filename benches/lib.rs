//! Shared inputs of the starcal benchmarks (the benchmarks are in `core.rs`).
//! Run them with `cargo bench -p starcal-benches`.

use starcal_core::calib::Frame;
use starcal_core::catalog::Catalog;
use starcal_core::ekf::EkfStar;
use starcal_core::sim::{random_frame, to_frame, Rng, SimOptions};
use starcal_core::{Camera, Model, Param, Vec2, Vec3};

/// The seed 001 simulation camera (Table 3 truth).
pub fn truth_camera() -> Camera {
    Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3)
        .with(Param::K1, 3e-8)
        .with(Param::K2, 1e-13)
        .with(Param::K3, 1e-20)
}

/// `n` star pairs (body, inertial) from a seeded wide-field frame of the bundled catalog.
pub fn quest_input(n: usize, seed: u64) -> (Vec<Vec3>, Vec<Vec3>) {
    let cat = Catalog::bundled().unwrap_or_default();
    let cam = Camera::new(2048.0, 2048.0, 1400.0, 1024.0, 1024.0, Model::Pinhole);
    let opts = SimOptions {
        mag_limit: 7.0,
        noise_px: 0.1,
        max_stars: Some(n),
        ..SimOptions::default()
    };
    let mut rng = Rng::new(seed);
    let Ok((_, stars)) = random_frame(&cam, &cat, &opts, n, &mut rng) else {
        return (Vec::new(), Vec::new());
    };
    let body = stars
        .iter()
        .map(|s| {
            cam.pixel_to_vector(&s.observed_px)
                .unwrap_or_else(|_| Vec3::z())
        })
        .collect();
    let inertial = stars.iter().map(|s| s.inertial).collect();
    (body, inertial)
}

/// One simulated frame of `n` stars with 0.05 px noise through the Table 3 camera.
pub fn calib_frames(n_frames: usize, n: usize, seed: u64) -> Vec<Frame> {
    let cat = Catalog::bundled().unwrap_or_default().brighter_than(7.0);
    let cam = truth_camera();
    let opts = SimOptions {
        mag_limit: 7.0,
        noise_px: 0.05,
        max_stars: Some(n),
        ..SimOptions::default()
    };
    let mut rng = Rng::new(seed);
    (0..n_frames)
        .filter_map(|_| random_frame(&cam, &cat, &opts, n, &mut rng).ok())
        .map(|(_, stars)| to_frame(&stars, true))
        .collect()
}

/// The EKF benchmark frame: ten stars imaged through the filter's own starting model
/// `ekf_x0()` (plus 0.3 px of error on the first, within the gate), a consistent frame as on
/// orbit, where every pair is used; and the camera.
pub fn ekf_input() -> (Camera, Vec<EkfStar>) {
    let x0 = ekf_x0();
    let mut cam = Camera::new(1024.0, 1024.0, 3000.0, 512.0, 512.0, Model::AngleThermal);
    for (k, p) in Param::ANGLE.iter().enumerate() {
        cam.set(*p, x0[k]);
    }
    let stars = (0..10)
        .map(|k| {
            let ph = f64::from(k) * 0.6;
            let w = Vec3::new(0.1 * ph.cos(), 0.1 * ph.sin(), 1.0).normalize();
            let err = if k == 0 { 0.3 } else { 0.0 };
            EkfStar {
                px: cam.vector_to_pixel(&w).unwrap_or_else(|_| Vec2::zeros()) + Vec2::new(err, 0.0),
                inertial: w,
            }
        })
        .collect();
    (cam, stars)
}

/// Starting coefficients of the EKF benchmark.
pub fn ekf_x0() -> [f64; 7] {
    [0.49, -0.02, 1.0, 0.0, 0.0, 0.0, 0.0]
}
