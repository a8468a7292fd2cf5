//! `starcal ekf`: seed 000's on-orbit EKF over the frames of a file ([`starcal::filter`]).

use clap::{Args, ValueEnum};
use starcal::filter::{ekf_files, Settings};
use starcal::json::pretty;
use starcal::options::{count, number};
use starcal_core::ekf::UpdateForm;
use starcal_core::Error;
use std::path::PathBuf;

/// EKF covariance update form.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq, Default)]
pub enum FormArg {
    /// Sequential scalar updates, Joseph form.
    #[default]
    Joseph,
    /// Information form.
    Information,
}

/// Arguments of `starcal ekf`.
#[derive(Debug, Args)]
pub struct EkfArgs {
    /// Observations (OBS.csv with temp_c).
    pub obs: PathBuf,
    /// Camera file with model angle_thermal (its a1..a7 are the filter's start).
    #[arg(long)]
    pub camera: PathBuf,
    /// Truth file (from `starcal scenario`): adds attitude errors.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Process noise, per frame, as a fraction of the initial sigmas.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
    pub q_frac: f64,
    /// Covariance update form.
    #[arg(long, value_enum, default_value_t)]
    pub form: FormArg,
    /// On a detected divergence (running NIS, or most pairs gated for 10 frames), reset the
    /// covariance (escalating from the initial sigmas) and re-acquire.
    #[arg(long)]
    pub auto_reset: bool,
    /// Use at most this many stars of a frame, bright and well spread (default: all; a frame
    /// of more than the filter's 32 is updated in interleaved groups).
    #[arg(long, allow_negative_numbers = true)]
    pub max_stars: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

impl EkfArgs {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        number("--q-frac", self.q_frac, 0.0, 1e6, "")?;
        match self.max_stars {
            Some(k) => count("--max-stars", k, 2, usize::MAX, "stars (one pair) a frame"),
            None => Ok(()),
        }
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let s = Settings {
            q_frac: self.q_frac,
            form: match self.form {
                FormArg::Joseph => UpdateForm::SequentialJoseph,
                FormArg::Information => UpdateForm::Information,
            },
            auto_reset: self.auto_reset,
            max_stars: self.max_stars,
        };
        let r = ekf_files(&self.obs, &self.camera, self.truth.as_deref(), &s)?;
        if self.json {
            outln!("{}", pretty(&r.to_json()));
        } else {
            out!("{}", r.to_text());
        }
        Ok(())
    }
}
