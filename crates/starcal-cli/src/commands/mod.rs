//! One module per command: its `#[derive(Args)]` struct, `check` (the options that need no
//! file, [`crate::check`]) and `run` (read, call the library, print).

pub mod attitude;
pub mod calibrate;
pub mod diagnose;
pub mod ekf;
pub mod fit_angle_model;
pub mod lens;
pub mod montecarlo;
pub mod scenario;
pub mod simulate;
