//! Command-line arguments (clap derive): one [`Command`] per subcommand, each with the
//! `#[derive(Args)]` struct of its module in [`crate::commands`].

use crate::commands::{
    attitude, calibrate, diagnose, ekf, fit_angle_model, lens, montecarlo, scenario, simulate,
};
use clap::{Parser, Subcommand};

/// starcal: star-sensor calibration from identified stars.
#[derive(Debug, Parser)]
#[command(name = "starcal", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Diagnose the gap between real observations and the trusted simulation: is there one,
    /// where it lies, which unmodelled effect causes it, and how far it shrinks on held-out
    /// frames once the effect is modelled.
    Diagnose(diagnose::DiagnoseArgs),
    /// Error budgets of the calibration over a grid of settings (parallel, seeded per trial).
    Montecarlo(montecarlo::MontecarloArgs),
    /// Calibrate a camera on identified stars (one or many frames).
    Calibrate(calibrate::CalibrateArgs),
    /// QUEST attitude of every frame.
    Attitude(attitude::AttitudeArgs),
    /// Simulate star observations from the bundled Hipparcos-2 catalog.
    Simulate(simulate::SimulateArgs),
    /// Thermal lens: trace chief rays of a prescription.
    Lens {
        /// What to do with the lens.
        #[command(subcommand)]
        what: lens::LensCmd,
    },
    /// Fit the angle-temperature model (seed 000 eq. 11) to a lens prescription or to (alpha,
    /// beta, t) samples.
    FitAngleModel(fit_angle_model::FitAngleModelArgs),
    /// On-orbit EKF of seed 000: estimate a1..a7 from interstar angles, frame by frame.
    Ekf(ekf::EkfArgs),
    /// Simulated scenarios.
    Scenario {
        /// Which scenario.
        #[command(subcommand)]
        what: scenario::ScenarioCmd,
    },
}
