//! Command-line arguments (clap derive): one [`Command`] per subcommand.

use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// starcal: star-sensor calibration from identified stars.
#[derive(Debug, Parser)]
#[command(name = "starcal", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Distortion model names for `--model`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum ModelArg {
    /// No distortion.
    Pinhole,
    /// Seed 001 radial k1 k2 k3.
    Radial3,
    /// Seed 000 conventional polynomial (k1 k2 k3 p1 p2 s1 s2).
    Brown,
}

impl From<ModelArg> for starcal_core::Model {
    fn from(m: ModelArg) -> Self {
        match m {
            ModelArg::Pinhole => Self::Pinhole,
            ModelArg::Radial3 => Self::Radial3,
            ModelArg::Brown => Self::Brown,
        }
    }
}

/// Attitude parameterisation for `--formulation`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq, Default)]
pub enum FormulationArg {
    /// Rodrigues parameters relative to QUEST (seed 001).
    #[default]
    Rodrigues,
    /// Yaw/pitch/roll (traditional comparator).
    Euler,
}

/// Least-squares method for `--solver`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq, Default)]
pub enum SolverArg {
    /// Levenberg-Marquardt.
    #[default]
    Lm,
    /// Gauss-Newton.
    Gn,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Diagnose the gap between real observations and the trusted simulation: is there one,
    /// where it lies, which unmodelled effect causes it, and how far it shrinks on held-out
    /// frames once the effect is modelled.
    Diagnose {
        /// Observations (OBS.csv, many frames; `mag`, `temp_c`, `time_s` used when present).
        obs: PathBuf,
        /// The trusted simulation (CAMERA.toml: model, nominal parameters, `noise_px`, `free`).
        #[arg(long)]
        camera: PathBuf,
        /// Trusted centroid noise, pixels (overrides the camera file's `noise_px`).
        #[arg(long, allow_negative_numbers = true)]
        noise_px: Option<f64>,
        /// Parameters the trusted model calibrates (overrides the camera file's `free`).
        #[arg(long, value_delimiter = ',')]
        free: Vec<String>,
        /// Candidate effects (default: the whole library), comma separated.
        #[arg(long, value_delimiter = ',')]
        effects: Vec<String>,
        /// Cross-validation folds.
        #[arg(long, allow_negative_numbers = true, default_value_t = 5)]
        folds: usize,
        /// Family-wise significance level (of the gap test, of each family of findings, and of
        /// the selection, Bonferroni-corrected over the candidates).
        #[arg(long, allow_negative_numbers = true, default_value_t = 1e-4)]
        alpha: f64,
        /// Worker threads (0: all cores).
        #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
        threads: usize,
        /// Bootstrap resamples measuring each accepted effect's stability (0: not measured).
        #[arg(long, allow_negative_numbers = true, default_value_t = 20)]
        stability: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Write an HTML report with PNG figures into this directory.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Write the final model's camera, carrying the accepted effects (`[effects.NAME]`
        /// tables) that calibrate, attitude, ekf, simulate and Python's Camera apply.
        #[arg(long)]
        write_camera: Option<PathBuf>,
        /// Replace the files of a report folder that is not empty.
        #[arg(long)]
        force: bool,
    },
    /// Error budgets of the calibration over a grid of settings (parallel, seeded per trial).
    Montecarlo {
        /// Centroid noise levels, pixels, comma separated.
        #[arg(
            long,
            allow_negative_numbers = true,
            value_delimiter = ',',
            default_value = "0.05"
        )]
        noise_px: Vec<f64>,
        /// Stars per frame, comma separated.
        #[arg(
            long,
            allow_negative_numbers = true,
            value_delimiter = ',',
            default_value = "18"
        )]
        stars: Vec<usize>,
        /// Temperature ranges lo:hi (degrees C), comma separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "0:0",
            allow_hyphen_values = true
        )]
        temps: Vec<String>,
        /// Calibrated models, comma separated (pinhole, radial3, brown).
        #[arg(long, value_delimiter = ',', default_value = "radial3")]
        models: Vec<String>,
        /// Frames per trial.
        #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
        frames: usize,
        /// Trials per cell.
        #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
        trials: usize,
        /// Seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2017)]
        seed: u64,
        /// Focal-length drift of the truth, ppm per degree C.
        #[arg(long, default_value_t = 19.0, allow_negative_numbers = true)]
        thermal_ppm_per_c: f64,
        /// Worker threads (0: all cores).
        #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
        threads: usize,
        /// Write every trial here: Parquet if the name ends in .parquet, CSV otherwise.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Calibrate a camera on identified stars (one or many frames).
    Calibrate {
        /// Observations (OBS.csv: frame,x_px,y_px,ra_deg,dec_deg[,star,mag,temp_c,time_s]).
        obs: PathBuf,
        /// Camera file (CAMERA.toml): nominal parameters, starting point of the fit.
        #[arg(long)]
        camera: PathBuf,
        /// Distortion model (overrides the camera file's `model`).
        #[arg(long, value_enum)]
        model: Option<ModelArg>,
        /// Attitude parameterisation.
        #[arg(long, value_enum, default_value_t)]
        formulation: FormulationArg,
        /// Least-squares method.
        #[arg(long, value_enum, default_value_t)]
        solver: SolverArg,
        /// Parameters held at their camera-file values, comma separated (e.g. `k3,fy_px`).
        #[arg(long, value_delimiter = ',')]
        fix: Vec<String>,
        /// Parameters to estimate beyond the model's default set, comma separated (e.g. the
        /// angle model's thermal terms `a4,a5,a6`, which need frames at several temperatures).
        #[arg(long, value_delimiter = ',')]
        free: Vec<String>,
        /// Print one JSON object instead of tables.
        #[arg(long)]
        json: bool,
        /// Also write the calibrated camera as CAMERA.toml.
        #[arg(long)]
        write_camera: Option<PathBuf>,
        /// Use every star as given: no screening or gating of wrong identifications.
        #[arg(long)]
        no_robust: bool,
        /// Also cross-validate: leave one frame out (its attitude refitted with the camera held)
        /// or one star out, and report the held-out RMS per axis and 2-D, and per fold.
        #[arg(long, value_name = "frames|stars")]
        cross_validate: Option<String>,
        /// Effects of the diagnosis's library to fit together with the camera, comma separated
        /// (e.g. `pixel_phase_bias,detector_tilt`); `--write-camera` then writes them as
        /// `[effects.NAME]` tables and `--cross-validate` refits them in each fold.
        #[arg(long, value_delimiter = ',')]
        effects: Vec<String>,
    },
    /// QUEST attitude of every frame.
    Attitude {
        /// Observations (OBS.csv).
        obs: PathBuf,
        /// Camera file (CAMERA.toml).
        #[arg(long)]
        camera: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Simulate star observations from the bundled Hipparcos-2 catalog.
    Simulate {
        /// Camera file of the simulated sensor (its parameters are the truth).
        #[arg(long)]
        camera: PathBuf,
        /// Output OBS.csv.
        #[arg(long)]
        out: PathBuf,
        /// Number of frames (random attitudes).
        #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
        frames: usize,
        /// Stars per frame (the brightest in the field); frames with fewer are redrawn.
        #[arg(long, allow_negative_numbers = true, default_value_t = 18)]
        stars: usize,
        /// Faintest magnitude (Hipparcos Hp).
        #[arg(long, allow_negative_numbers = true, default_value_t = 6.5)]
        mag_limit: f64,
        /// Centroid noise, pixels, 1-sigma per axis (default: the camera's `noise_px`, else 0.05).
        #[arg(long, allow_negative_numbers = true)]
        noise_px: Option<f64>,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
        seed: u64,
        /// Observation epoch, Julian years.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2000.0)]
        epoch: f64,
        /// Also write the true attitudes and noise-free pixels (CSV).
        #[arg(long)]
        truth: Option<PathBuf>,
    },
    /// Thermal lens: trace chief rays of a prescription.
    Lens {
        /// What to do with the lens.
        #[command(subcommand)]
        what: LensCmd,
    },
    /// Fit the angle-temperature model (seed 000 eq. 11) to a lens prescription or to (alpha,
    /// beta, t) samples.
    FitAngleModel {
        /// Lens prescription (TOML) to trace, or a CSV with columns alpha_deg,beta_deg,temp_c.
        input: PathBuf,
        /// Field angles to trace, degrees: start:stop:step.
        #[arg(long, default_value = "0:12.5:0.25", allow_hyphen_values = true)]
        alpha_deg: String,
        /// Temperatures to trace, °C: start:stop:step.
        #[arg(long, default_value = "0:-50:-5", allow_hyphen_values = true)]
        temp_c: String,
        /// Fit without the thermal terms a4..a6.
        #[arg(long)]
        no_thermal: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// On-orbit EKF of seed 000: estimate a1..a7 from interstar angles, frame by frame.
    Ekf {
        /// Observations (OBS.csv with temp_c).
        obs: PathBuf,
        /// Camera file with model angle_thermal (its a1..a7 are the filter's start).
        #[arg(long)]
        camera: PathBuf,
        /// Truth file (from `starcal scenario`): adds attitude errors.
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Process noise, per frame, as a fraction of the initial sigmas.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        q_frac: f64,
        /// Covariance update form.
        #[arg(long, value_enum, default_value_t)]
        form: FormArg,
        /// On a detected divergence (running NIS, or most pairs gated for 10 frames), reset the
        /// covariance (escalating from the initial sigmas) and re-acquire.
        #[arg(long)]
        auto_reset: bool,
        /// Use at most this many stars of a frame, bright and well spread (default: all; a frame
        /// of more than the filter's 32 is updated in interleaved groups).
        #[arg(long, allow_negative_numbers = true)]
        max_stars: Option<usize>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Simulated scenarios.
    Scenario {
        /// Which scenario.
        #[command(subcommand)]
        what: ScenarioCmd,
    },
}

/// EKF covariance update form.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq, Default)]
pub enum FormArg {
    /// Sequential scalar updates, Joseph form.
    #[default]
    Joseph,
    /// Information form.
    Information,
}

/// `starcal lens ...`
#[derive(Debug, Subcommand)]
pub enum LensCmd {
    /// Chief-ray image points: alpha, t -> x, y (detector, mm), h and beta of eq. 12.
    Trace {
        /// Lens prescription (TOML).
        prescription: PathBuf,
        /// Field angles, degrees: start:stop:step or a comma list.
        #[arg(long, default_value = "0:12.5:0.5", allow_hyphen_values = true)]
        alpha_deg: String,
        /// Temperatures, °C: start:stop:step or a comma list.
        #[arg(long, default_value = "0", allow_hyphen_values = true)]
        temp_c: String,
        /// Print JSON instead of CSV.
        #[arg(long)]
        json: bool,
    },
}

/// `starcal scenario ...`
#[derive(Debug, Subcommand)]
pub enum ScenarioCmd {
    /// Seed 000 sec. 5: GEO satellite, pitch 10 -> 16 deg at 360 deg/day, 0 to -50 C.
    Geo {
        /// Output directory (obs.csv, camera.toml, truth.csv).
        #[arg(long)]
        out: PathBuf,
        /// Lens prescription (default: seed 000's lens, data/lens/sxg_double_gauss_45.toml,
        /// built into the binary).
        #[arg(long)]
        lens: Option<PathBuf>,
        /// Target stars per frame (paper: 3).
        #[arg(long, allow_negative_numbers = true, default_value_t = 3)]
        stars: usize,
        /// Centroid noise, pixels.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.02)]
        noise_px: f64,
        /// Keep every n-th frame (1: a frame every 0.5 s, 2881 frames).
        #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
        stride: usize,
        /// Random seed.
        #[arg(long, allow_negative_numbers = true, default_value_t = 2000)]
        seed: u64,
        /// Write into a folder that is not empty and was not written by starcal.
        #[arg(long)]
        force: bool,
    },
}
