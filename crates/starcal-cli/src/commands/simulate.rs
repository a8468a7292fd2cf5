//! `starcal simulate`: observations of the bundled Hipparcos-2 catalog through a camera
//! ([`starcal::simulate`]).

use clap::Args;
use starcal::files::{check_output, in_file, warn_unknown, write_file};
use starcal::options::{arg_err, count, number, sim_noise, EPOCH_YR};
use starcal::simulate::simulate_csv;
use starcal_core::catalog::Catalog;
use starcal_core::sim::{SimOptions, Sky};
use starcal_core::{io, ranges, Error};
use std::path::PathBuf;

/// Arguments of `starcal simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Camera file of the simulated sensor (its parameters are the truth).
    #[arg(long)]
    pub camera: PathBuf,
    /// Output OBS.csv.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames (random attitudes).
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub frames: usize,
    /// Stars per frame (the brightest in the field); frames with fewer are redrawn (with
    /// --synthetic: exactly this many).
    #[arg(long, allow_negative_numbers = true, default_value_t = 18)]
    pub stars: usize,
    /// Faintest magnitude (Hipparcos Hp).
    #[arg(long, allow_negative_numbers = true, default_value_t = 6.5)]
    pub mag_limit: f64,
    /// Centroid noise, pixels, 1-sigma per axis (default: the camera's `noise_px`, else 0.05).
    #[arg(long, allow_negative_numbers = true)]
    pub noise_px: Option<f64>,
    /// Random seed.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub seed: u64,
    /// Observation epoch, Julian years.
    #[arg(long, allow_negative_numbers = true, default_value_t = 2000.0)]
    pub epoch: f64,
    /// Also write the true attitudes and noise-free pixels (CSV).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Synthetic stars instead of catalog stars: uniform over the detector, directions through
    /// the camera, magnitudes by the bright-star count law up to --mag-limit, numbered 1..N in
    /// each frame (fields denser than the sky, for scale tests).
    #[arg(long)]
    pub synthetic: bool,
}

impl SimulateArgs {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        starcal_core::sim::check_counts(self.frames, self.stars)
            .map_err(|e| arg_err("--frames, --stars", e.to_string()))?;
        count(
            "--frames",
            self.frames,
            1,
            starcal_core::sim::MAX_FRAMES,
            "frames",
        )?;
        count(
            "--stars",
            self.stars,
            3,
            starcal_core::sim::MAX_STARS_TOTAL,
            "stars per frame",
        )?;
        number(
            "--mag-limit",
            self.mag_limit,
            ranges::MAG.0,
            ranges::MAG.1,
            "",
        )?;
        number(
            "--epoch",
            self.epoch,
            EPOCH_YR.0,
            EPOCH_YR.1,
            " (Julian years)",
        )?;
        match self.noise_px {
            Some(n) => sim_noise(n),
            None => Ok(()),
        }
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let cf = io::read_camera(&self.camera)?;
        warn_unknown(&self.camera, &cf);
        let cat = if self.synthetic {
            None
        } else {
            Some(Catalog::bundled()?)
        };
        let sky = cat.as_ref().map_or(Sky::Synthetic, Sky::Catalog);
        let opts = SimOptions {
            mag_limit: self.mag_limit,
            noise_px: self.noise_px.or(cf.noise_px).unwrap_or(0.05),
            max_stars: Some(self.stars),
            epoch: self.epoch,
            margin_px: 2.0,
        };
        let effects = cf.effects.as_ref().filter(|e| !e.is_empty());
        let (csv, tcsv) = simulate_csv(
            &cf.camera,
            effects,
            sky,
            &opts,
            self.frames,
            self.stars,
            self.seed,
        )
        .map_err(|e| in_file(&self.camera, e))?;
        check_output(&self.out, &[&self.camera])?;
        write_file(&self.out, &csv)?;
        if let Some(t) = &self.truth {
            check_output(t, &[&self.camera, &self.out])?;
            write_file(t, &tcsv)?;
        }
        eprintln!(
            "wrote {} of {} to {}",
            starcal::text::count(self.frames, "frame", "frames"),
            starcal::text::count(self.stars, "star", "stars"),
            self.out.display()
        );
        Ok(())
    }
}
