//! The starcal library: the work both front ends share, over the engine in `starcal-core`.
//!
//! `starcal-cli` (the `starcal` binary) parses arguments and prints; `starcal-py` converts
//! arrays and wraps. Neither holds logic the other needs: it lives here.
//!
//! - [`options`]: the options of the commands, checked and converted one way
//!   (counts, plausible ranges, parameter and effect names).
//! - [`calibration`]: the calibration of files, with its cross-validation, joint fit of
//!   effects, JSON and text tables.
//! - [`attitude`]: the QUEST attitude of every frame of a file.
//! - [`simulate`]: simulated observations as OBS.csv and truth CSV text.
//! - [`lens`]: chief-ray tables of a prescription and the fit of the angle model.
//! - [`files`]: reading an OBS.csv with its CAMERA.toml, the bundled lens, and writing outputs
//!   safely (never onto an input, atomically, into a user's folder only when asked).
//! - [`json`]: JSON pieces of the outputs (frame labels, parameters, metrics).
//! - [`diagnosis`]: the sim-to-real diagnosis of files, its JSON, text and verdict.
//! - [`report`]: the diagnosis's HTML report with its figures ([`plot`] draws the charts).
//! - [`montecarlo`]: error budgets of the calibration over a grid of settings.
//! - [`scenario`]: seed 000's sensor and its GEO scenario.
//! - [`filter`]: the on-orbit EKF over the frames of a file.
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        reason = "a test fails by panicking"
    )
)]

pub mod attitude;
pub mod calibration;
pub mod diagnosis;
pub mod files;
pub mod filter;
pub mod json;
pub mod lens;
pub mod montecarlo;
pub mod options;
pub mod plot;
pub mod report;
pub mod scenario;
pub mod simulate;
pub mod text;
