//! `starcal montecarlo`: error budgets of the calibration over a grid of settings
//! ([`starcal::montecarlo`]), parallel and seeded per trial.

use clap::Args;
use starcal::montecarlo;
use starcal_core::Error;
use std::path::PathBuf;

/// Arguments of `starcal montecarlo`.
#[derive(Debug, Args)]
pub struct MontecarloArgs {
    /// Centroid noise levels, pixels, comma separated.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_delimiter = ',',
        default_value = "0.05"
    )]
    pub noise_px: Vec<f64>,
    /// Stars per frame, comma separated.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_delimiter = ',',
        default_value = "18"
    )]
    pub stars: Vec<usize>,
    /// Temperature ranges lo:hi (degrees C), comma separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0:0",
        allow_hyphen_values = true
    )]
    pub temps: Vec<String>,
    /// Calibrated models, comma separated (pinhole, radial3, brown).
    #[arg(long, value_delimiter = ',', default_value = "radial3")]
    pub models: Vec<String>,
    /// Frames per trial.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub frames: usize,
    /// Trials per cell.
    #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
    pub trials: usize,
    /// Seed.
    #[arg(long, allow_negative_numbers = true, default_value_t = 2017)]
    pub seed: u64,
    /// Focal-length drift of the truth, ppm per degree C.
    #[arg(long, default_value_t = 19.0, allow_negative_numbers = true)]
    pub thermal_ppm_per_c: f64,
    /// Worker threads (0: all cores).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub threads: usize,
    /// Write every trial here, one row per trial: Parquet if the name ends in .parquet, CSV
    /// otherwise (`--help` lists the columns).
    #[arg(long, long_help = montecarlo::columns_help())]
    pub out: Option<PathBuf>,
}

impl MontecarloArgs {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        let (grid, s) = self.campaign()?;
        montecarlo::check(&grid, &s, self.threads)
    }

    /// The campaign's cells and settings.
    fn campaign(&self) -> Result<(Vec<montecarlo::Cell>, montecarlo::Settings), Error> {
        let grid = montecarlo::cells(
            &self.noise_px,
            &self.stars,
            &montecarlo::parse_temps(&self.temps)?,
            &montecarlo::parse_models(&self.models)?,
        )?;
        let s = montecarlo::Settings {
            frames: self.frames,
            trials: self.trials,
            seed: self.seed,
            thermal_ppm_per_c: self.thermal_ppm_per_c,
        };
        Ok((grid, s))
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let (grid, s) = self.campaign()?;
        let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let t0 = std::time::Instant::now();
        let res = montecarlo::run(&grid, &s, None, self.threads, progress)?;
        if let Some(path) = &self.out {
            montecarlo::write(path, &grid, &s, &res)?;
            let names: Vec<&str> = montecarlo::COLUMNS.iter().map(|c| c.0).collect();
            eprintln!(
                "wrote {} to {} ({}), one row per trial: {} (`starcal montecarlo --help` says what each holds)",
                starcal::text::count(res.len(), "trial", "trials"),
                path.display(),
                if path.extension().is_some_and(|e| e == "parquet") { "Parquet" } else { "CSV" },
                names.join(", ")
            );
        }
        out!("{}", montecarlo::summary(&grid, &res));
        eprintln!(
            "{} in {:.2} s",
            starcal::text::count(res.len(), "trial", "trials"),
            t0.elapsed().as_secs_f64()
        );
        Ok(())
    }
}
