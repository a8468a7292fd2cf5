//! Model inverses: any parameters and pixel give a direction or an error, and a direction maps
//! back to its pixel (the fold bug of radial3 was found by the proptest version of this).
#![no_main]
use libfuzzer_sys::fuzz_target;
use starcal_core::{Camera, Model, Param, Vec2};

fuzz_target!(|v: [f64; 7]| {
    if !v.iter().all(|x| x.is_finite()) {
        return;
    }
    let model = [Model::Pinhole, Model::Radial3, Model::Brown][(v[0].abs() as usize) % 3];
    let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, model)
        .with(Param::K1, (v[1] % 1.0) * 1e-7)
        .with(Param::K2, (v[2] % 1.0) * 1e-13)
        .with(Param::P1, (v[3] % 1.0) * 1e-6)
        .with(Param::S1, (v[4] % 1.0) * 1e-6);
    let px = Vec2::new(v[5] % 4000.0, v[6] % 4000.0);
    if let Ok(d) = cam.pixel_to_vector(&px) {
        if let Ok(back) = cam.vector_to_pixel(&d) {
            assert!((back - px).norm() < 1e-6 * (1.0 + px.x.abs() + px.y.abs()));
        }
    }
});
