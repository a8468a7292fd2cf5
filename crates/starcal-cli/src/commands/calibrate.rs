//! `starcal calibrate`: the calibration of files ([`starcal::calibration`]), printed as tables
//! or JSON, and the calibrated camera file.

use clap::{Args, ValueEnum};
use starcal::calibration::{calibrate_files, Settings};
use starcal::files::{check_output, write_file};
use starcal::json::pretty;
use starcal::options::{effects, hold_out, params};
use starcal_core::calib::{Formulation, Solver};
use starcal_core::{io, Error};
use std::path::PathBuf;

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

/// Arguments of `starcal calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Observations (OBS.csv: frame, x_px, y_px, ra_deg, dec_deg; optional star, mag, temp_c, time_s).
    pub obs: PathBuf,
    /// Camera file (CAMERA.toml): nominal parameters, starting point of the fit.
    #[arg(long)]
    pub camera: PathBuf,
    /// Distortion model (overrides the camera file's `model`).
    #[arg(long, value_enum)]
    pub model: Option<ModelArg>,
    /// Attitude parameterisation.
    #[arg(long, value_enum, default_value_t)]
    pub formulation: FormulationArg,
    /// Least-squares method.
    #[arg(long, value_enum, default_value_t)]
    pub solver: SolverArg,
    /// Parameters held at their camera-file values, comma separated (e.g. `k3,fy_px`).
    #[arg(long, value_delimiter = ',')]
    pub fix: Vec<String>,
    /// Parameters to estimate beyond the model's default set, comma separated (e.g. the
    /// angle model's thermal terms `a4,a5,a6`, which need frames at several temperatures).
    #[arg(long, value_delimiter = ',')]
    pub free: Vec<String>,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Also write the calibrated camera as CAMERA.toml.
    #[arg(long)]
    pub write_camera: Option<PathBuf>,
    /// Use every star as given: no screening or gating of wrong identifications.
    #[arg(long)]
    pub no_robust: bool,
    /// Also cross-validate: leave one frame out (its attitude refitted with the camera held)
    /// or one star out, and report the held-out RMS per axis and 2-D, and per fold.
    #[arg(long, value_name = "frames|stars")]
    pub cross_validate: Option<String>,
    /// Effects of the diagnosis's library to fit together with the camera, comma separated
    /// (e.g. `pixel_phase_bias,detector_tilt`); `--write-camera` then writes them as
    /// `[effects.NAME]` tables and `--cross-validate` refits them in each fold.
    #[arg(long, value_delimiter = ',')]
    pub effects: Vec<String>,
}

impl CalibrateArgs {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        self.settings().map(|_| ())
    }

    /// The settings of the calibration, each option read by its converter.
    fn settings(&self) -> Result<Settings, Error> {
        Ok(Settings {
            model: self.model.map(Into::into),
            formulation: match self.formulation {
                FormulationArg::Rodrigues => Formulation::Rodrigues,
                FormulationArg::Euler => Formulation::Euler,
            },
            solver: match self.solver {
                SolverArg::Lm => Solver::LevenbergMarquardt,
                SolverArg::Gn => Solver::GaussNewton,
            },
            fix: params("--fix", &self.fix)?,
            free: params("--free", &self.free)?,
            no_robust: self.no_robust,
            hold_out: self.cross_validate.as_deref().map(hold_out).transpose()?,
            effects: effects(&self.effects)?,
        })
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let c = calibrate_files(&self.obs, &self.camera, &self.settings()?)?;
        if let Some(path) = &self.write_camera {
            check_output(path, &[&self.obs, &self.camera])?;
            // the camera file as it was, with the fitted values written in
            let text = c.camera_toml(&io::read_text_file(&self.camera)?);
            write_file(path, &text)?;
        }
        if self.json {
            outln!("{}", pretty(&c.to_json()));
        } else {
            out!("{}", c.to_text());
        }
        Ok(())
    }
}
