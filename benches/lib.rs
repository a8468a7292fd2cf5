//! Shared inputs of the starcal benchmarks (the benchmarks are in `core.rs`).
//! Run them with `cargo bench -p starcal-benches`.

pub mod plain;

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

/// A sequence of `n_frames` frames of `n_stars` stars through the EKF benchmark's angle-model
/// camera (random directions within 12° of the boresight, 0.05 px noise, temperatures -50..0 °C),
/// as a 25-degree tracker sees them: `(camera, [(stars, temp_c)])`.
pub fn ekf_sequence(
    n_frames: usize,
    n_stars: usize,
    seed: u64,
) -> (Camera, Vec<(Vec<EkfStar>, f64)>) {
    let (cam, _) = ekf_input();
    let mut rng = Rng::new(seed);
    let frames = (0..n_frames)
        .map(|k| {
            let t = -50.0 + 50.0 * (k % 11) as f64 / 10.0;
            let c = cam.at_temperature(t);
            let q = rng.attitude();
            let stars = (0..n_stars)
                .map(|_| {
                    let r = 0.21 * rng.uniform().sqrt();
                    let ph = rng.uniform_in(0.0, core::f64::consts::TAU);
                    let w = Vec3::new(r * ph.cos(), r * ph.sin(), 1.0).normalize();
                    let px = c.vector_to_pixel(&w).unwrap_or_else(|_| Vec2::zeros())
                        + Vec2::new(rng.normal(), rng.normal()) * 0.05;
                    EkfStar {
                        px,
                        inertial: q.conjugate().rotate(&w),
                    }
                })
                .collect();
            (stars, t)
        })
        .collect();
    (cam, frames)
}

/// Starting coefficients of the EKF benchmark.
pub fn ekf_x0() -> [f64; 7] {
    [0.49, -0.02, 1.0, 0.0, 0.0, 0.0, 0.0]
}

/// Star rows as columns (`frame, x_px, y_px, ra_deg, dec_deg`), the input of
/// `starcal.calibrate` from Python.
pub type CalibColumns = (Vec<i64>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// The rows of `starcal.simulate(TRUTH, n_frames, n_stars=n, noise_px=0.05, seed=seed)` in
/// Python (the Table 3 camera, magnitude limit 6.5, the Python bindings' simulation), so that
/// the Rust and Python benchmarks of a calibration solve the same problem.
pub fn calib_columns(n_frames: usize, n: usize, seed: u64) -> CalibColumns {
    let cat = Catalog::bundled().unwrap_or_default();
    let cam = truth_camera();
    let opts = SimOptions {
        mag_limit: 6.5,
        noise_px: 0.05,
        max_stars: Some(n),
        epoch: 2000.0,
        margin_px: 2.0,
    };
    let mut rng = Rng::new(seed);
    let mut out = CalibColumns::default();
    for k in 0..n_frames {
        let Ok((_, stars)) = random_frame(&cam, &cat, &opts, n, &mut rng) else {
            continue;
        };
        for s in stars {
            let (ra, dec) = starcal_core::vec_to_radec(&s.inertial);
            out.0.push(i64::try_from(k).unwrap_or(i64::MAX));
            out.1.push(s.observed_px.x);
            out.2.push(s.observed_px.y);
            out.3.push(starcal_core::math::rad2deg(ra));
            out.4.push(starcal_core::math::rad2deg(dec));
        }
    }
    out
}
