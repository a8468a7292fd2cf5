//! Command-line arguments of `starcal-repro` (clap derive): one [`Command`] per reproduction.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// starcal-repro: the papers' tables and figures reproduced with starcal, and the blind suite
/// of the sim-to-real diagnosis.
#[derive(Debug, Parser)]
#[command(name = "starcal-repro", version, about, long_about = None)]
pub struct Cli {
    /// What to reproduce.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands: the reproductions and the blind suite.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// ZY-3 real frame: Table 1 -> Table 2 and the 12.246" / 2.376" figures.
    Zy3 {
        /// Observations (default: the bundled data/zy3/obs.csv).
        #[arg(long)]
        obs: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Simulation Tables 3-5: 18 stars, 0.05 px noise, the paper's truth.
    Tables {
        /// Seeded trials.
        #[arg(long, allow_negative_numbers = true, default_value_t = 200)]
        trials: usize,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2017)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Start-value study: every formulation and solver from poor initial attitudes.
    Start {
        /// Seeded trials per start error.
        #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
        trials: usize,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2017)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Seed 000 sec. 3 and Fig. 7: the angle model fitted to the ray-traced thermal lens.
    AngleModel {
        /// Lens prescription (default: seed 000's lens, data/lens/sxg_double_gauss_45.toml,
        /// built into the binary).
        #[arg(long)]
        lens: Option<PathBuf>,
        /// Random star fields for the attitude errors.
        #[arg(long, allow_negative_numbers = true, default_value_t = 200)]
        fields: usize,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2000)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Seed 000 sec. 5: GEO scenario, EKF, attitude errors, Figs. 5-7, NEES/NIS.
    Geo {
        /// Output directory for the figures and CSV.
        #[arg(long, default_value = "out/geo")]
        out: PathBuf,
        /// The scenario's lens, stars, noise and stride.
        #[command(flatten)]
        geo: starcal::scenario::GeoScenarioArgs,
        /// Process noise per frame as a fraction of the initial sigmas.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        q_frac: f64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Write into a folder that is not empty and was not written by starcal.
        #[arg(long)]
        force: bool,
    },
    /// The diagnosis on the ray-traced thermal lens (as "real") against the conventional model
    /// fitted at 0 °C without temperature (as "sim").
    ThermalDiagnosis {
        /// Lens prescription (default: seed 000's lens, data/lens/sxg_double_gauss_45.toml,
        /// built into the binary).
        #[arg(long)]
        lens: Option<PathBuf>,
        /// Frames (temperatures swept over -50..0 °C).
        #[arg(long, allow_negative_numbers = true, default_value_t = 40)]
        frames: usize,
        /// Centroid noise, pixels.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.02)]
        noise_px: f64,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2000)]
        seed: u64,
        /// Also write obs.csv and camera.toml here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Write into a folder that is not empty and was not written by starcal.
        #[arg(long)]
        force: bool,
    },
    /// Fig. 2: noise sweep 0..1 px with the Cramér-Rao bound, CSV (and PNG).
    Fig2 {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Trials per noise level.
        #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
        trials: usize,
        /// Noise step, pixels.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.01)]
        step: f64,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2017)]
        seed: u64,
        /// Write into a folder that is not empty and was not written by starcal.
        #[arg(long)]
        force: bool,
    },
    /// The blind suite of the diagnosis: datasets with one hidden effect each.
    Blind {
        /// What to do.
        #[command(subcommand)]
        what: BlindCmd,
    },
}

/// Blind-suite subcommands.
#[derive(Debug, Subcommand)]
pub enum BlindCmd {
    /// Write every dataset (DIR/NAME/obs.csv, camera.toml) and the answer key (DIR/key.json).
    Generate {
        /// Output directory.
        dir: PathBuf,
        /// Write into a folder that is not empty and was not written by starcal.
        #[arg(long)]
        force: bool,
    },
    /// Diagnose every dataset of DIR without reading the key (writes DIR/NAME/diagnosis.json).
    Run {
        /// Suite directory.
        dir: PathBuf,
        /// Worker threads per diagnosis (0: all cores).
        #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
        threads: usize,
        /// Bootstrap resamples of each diagnosis's stability (0: not measured).
        #[arg(long, allow_negative_numbers = true, default_value_t = 20)]
        stability: usize,
    },
    /// Compare the diagnoses with the key: the confusion matrix.
    Score {
        /// Suite directory.
        dir: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}
