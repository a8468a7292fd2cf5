//! `starcal fit-angle-model`: seed 000's angle-temperature model (eq. 11) fitted to a traced
//! prescription or to a file of samples ([`starcal::lens`]).

use clap::Args;
use starcal::json::pretty;
use starcal::lens::{angle_samples, fit_angle_model};
use starcal::options::trace_grid;
use starcal_core::Error;
use std::path::PathBuf;

/// Arguments of `starcal fit-angle-model`.
#[derive(Debug, Args)]
pub struct FitAngleModelArgs {
    /// Lens prescription (TOML) to trace, or a CSV with columns alpha_deg,beta_deg,temp_c.
    pub input: PathBuf,
    /// Field angles to trace, degrees: start:stop:step.
    #[arg(long, default_value = "0:12.5:0.25", allow_hyphen_values = true)]
    pub alpha_deg: String,
    /// Temperatures to trace, °C: start:stop:step.
    #[arg(long, default_value = "0:-50:-5", allow_hyphen_values = true)]
    pub temp_c: String,
    /// Fit without the thermal terms a4..a6.
    #[arg(long)]
    pub no_thermal: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

impl FitAngleModelArgs {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        trace_grid(&self.alpha_deg, &self.temp_c)
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let s = angle_samples(&self.input, &self.alpha_deg, &self.temp_c)?;
        let fit = fit_angle_model(&self.input, &s, !self.no_thermal)?;
        if self.json {
            outln!("{}", pretty(&fit.to_json()));
        } else {
            out!("{}", fit.to_text());
        }
        Ok(())
    }
}
