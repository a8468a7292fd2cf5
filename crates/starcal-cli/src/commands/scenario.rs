//! `starcal scenario geo`: seed 000's GEO scenario written as files ([`starcal::scenario`]).

use clap::{Args, Subcommand};
use starcal::files::claim_folder;
use starcal::scenario::{geo_scenario, write_geo};
use starcal_core::Error;
use std::path::PathBuf;

/// `starcal scenario ...`
#[derive(Debug, Subcommand)]
pub enum ScenarioCmd {
    /// Seed 000 sec. 5: GEO satellite, pitch 10 -> 16 deg at 360 deg/day, 0 to -50 C.
    Geo(GeoArgs),
}

/// Arguments of `starcal scenario geo`.
#[derive(Debug, Args)]
pub struct GeoArgs {
    /// Output directory (obs.csv, camera.toml, truth.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// The scenario's lens, stars, noise and stride.
    #[command(flatten)]
    pub geo: starcal::scenario::GeoScenarioArgs,
    /// Random seed.
    #[arg(long, allow_negative_numbers = true, default_value_t = 2000)]
    pub seed: u64,
    /// Write into a folder that is not empty and was not written by starcal.
    #[arg(long)]
    pub force: bool,
}

impl ScenarioCmd {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        match self {
            Self::Geo(a) => a.geo.check(),
        }
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        match self {
            Self::Geo(a) => {
                let l = a.geo.lens()?;
                claim_folder(&a.out, "--out", &a.geo.inputs(), a.force)?;
                let o = a.geo.options(a.seed);
                let geo = geo_scenario(&l, &o)?;
                write_geo(&a.out, &geo, &o, &l)?;
                eprintln!(
                    "wrote {} frames to {}/obs.csv, camera.toml, truth.csv",
                    geo.frames.len(),
                    a.out.display()
                );
                Ok(())
            }
        }
    }
}
