//! `starcal attitude`: the QUEST attitude of every frame ([`starcal::attitude`]).

use clap::Args;
use starcal::attitude::{attitude_files, attitudes_json, attitudes_text};
use starcal::json::pretty;
use starcal_core::Error;
use std::path::PathBuf;

/// Arguments of `starcal attitude`.
#[derive(Debug, Args)]
pub struct AttitudeArgs {
    /// Observations (OBS.csv).
    pub obs: PathBuf,
    /// Camera file (CAMERA.toml).
    #[arg(long)]
    pub camera: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

impl AttitudeArgs {
    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let frames = attitude_files(&self.obs, &self.camera)?;
        if self.json {
            outln!("{}", pretty(&attitudes_json(&frames)));
        } else {
            out!("{}", attitudes_text(&frames));
        }
        Ok(())
    }
}
