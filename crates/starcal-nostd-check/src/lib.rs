//! Proves that `starcal-core` with default features off builds for a `no_std` target: this crate
//! defines its own panic handler, so if anything in the dependency graph links `std`, the
//! build fails with a duplicate `panic_impl` lang item. With the feature `alloc` it builds the
//! core's heap-backed part too (`--features alloc`), still without std.
#![no_std]
#![forbid(unsafe_code)]

use starcal_core::attitude::quest;
use starcal_core::ekf::{Ekf, EkfConfig, EkfStar};
use starcal_core::{Camera, Model, Vec2, Vec3};

/// Exercises the heap-free core API: camera projection and QUEST.
pub fn attitude_of(pixels: &[Vec2; 3], inertial: &[Vec3; 3]) -> Option<[f64; 4]> {
    let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
    let mut body = [Vec3::zeros(); 3];
    for (b, p) in body.iter_mut().zip(pixels) {
        *b = cam.pixel_to_vector(p).ok()?;
    }
    quest(&body, inertial, None)
        .ok()
        .map(|s| s.quaternion.to_array())
}

/// One heap-free EKF update of the angle-model coefficients.
pub fn ekf_step(stars: &[EkfStar], temp_c: f64) -> Option<[f64; 7]> {
    let cam = Camera::new(1024.0, 1024.0, 3000.0, 512.0, 512.0, Model::AngleThermal);
    let mut f = Ekf::<10>::new([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], EkfConfig::default()).ok()?;
    f.update(&cam, stars, temp_c).ok()?;
    Some(f.x)
}

/// Exercises the core's `alloc` part: a batch calibration of the focal length.
#[cfg(feature = "alloc")]
pub fn focal_of(frames: &[starcal_core::calib::Frame]) -> Option<f64> {
    use starcal_core::calib::{calibrate, CalibOptions};
    let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
    let mut opts = CalibOptions::attitude_only();
    opts.free[starcal_core::Param::F.index()] = true;
    calibrate(&cam, frames, &opts)
        .ok()
        .map(|r| r.camera.get(starcal_core::Param::F))
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}
