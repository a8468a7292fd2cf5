//! `starcal scenario geo`: seed 000's GEO scenario written as files ([`starcal::scenario`]).

use clap::{Args, Subcommand};
use starcal::files::{claim_folder, load_lens_arg};
use starcal::scenario::{geo_scenario, write_geo, GeoOptions};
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
    /// Lens prescription (default: seed 000's lens, data/lens/sxg_double_gauss_45.toml,
    /// built into the binary).
    #[arg(long)]
    pub lens: Option<PathBuf>,
    /// Target stars per frame (paper: 3).
    #[arg(long, allow_negative_numbers = true, default_value_t = 3)]
    pub stars: usize,
    /// Centroid noise, pixels.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.02)]
    pub noise_px: f64,
    /// Keep every n-th frame (1: a frame every 0.5 s, 2881 frames).
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub stride: usize,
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
            Self::Geo(a) => starcal::options::geo(a.stars, a.noise_px, a.stride),
        }
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        match self {
            Self::Geo(a) => {
                let l = load_lens_arg(a.lens.as_deref())?;
                claim_folder(
                    &a.out,
                    "--out",
                    &a.lens.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
                    a.force,
                )?;
                let o = GeoOptions {
                    stars: a.stars,
                    noise_px: a.noise_px,
                    stride: a.stride,
                    seed: a.seed,
                    ..GeoOptions::default()
                };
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
