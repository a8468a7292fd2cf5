//! Deterministic scalar math.
//!
//! Every transcendental function in starcal goes through this module, which forwards to the
//! pure-Rust `libm` crate. The platform C library may differ in the last bit between machines;
//! `libm` does not, so the same input gives bit-identical output everywhere (the idea of parry's
//! `enhanced-determinism`). `sqrt` is correctly rounded in IEEE 754 and is the same either way.

/// Square root.
#[inline]
pub fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}
/// Sine.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}
/// Cosine.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}
/// Sine and cosine together.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}
/// Tangent.
#[inline]
pub fn tan(x: f64) -> f64 {
    libm::tan(x)
}
/// Four-quadrant arc tangent of `y / x`.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}
/// Arc tangent.
#[inline]
pub fn atan(x: f64) -> f64 {
    libm::atan(x)
}
/// Arc sine.
#[inline]
pub fn asin(x: f64) -> f64 {
    libm::asin(x)
}
/// Arc cosine.
#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}
/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}
/// Exponential.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}
/// Absolute value.
#[inline]
pub fn abs(x: f64) -> f64 {
    libm::fabs(x)
}
/// `x` raised to the power `y`.
#[inline]
pub fn powf(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}
/// Degrees to radians.
#[inline]
pub fn deg2rad(x: f64) -> f64 {
    x * (core::f64::consts::PI / 180.0)
}
/// Radians to degrees.
#[inline]
pub fn rad2deg(x: f64) -> f64 {
    x * (180.0 / core::f64::consts::PI)
}
