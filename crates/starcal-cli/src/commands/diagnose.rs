//! `starcal diagnose`: the diagnosis of files ([`starcal::diagnosis`]), printed, with its
//! HTML report ([`starcal::report`]) and the camera file carrying the accepted effects.

use clap::Args;
use starcal::diagnosis::{carried_camera_toml, diagnose_files, diagnosis_text, DiagnosisJson};
use starcal::files::{check_output, write_file};
use starcal::options::{alpha, effects, folds, params, stability, threads, trusted_noise};
use starcal_core::{io, Error};
use std::path::PathBuf;

/// Arguments of `starcal diagnose`.
#[derive(Debug, Args)]
pub struct DiagnoseArgs {
    /// Observations (OBS.csv, many frames; `mag`, `temp_c`, `time_s` used when present).
    pub obs: PathBuf,
    /// The trusted simulation (CAMERA.toml: model, nominal parameters, `noise_px`, `free`).
    #[arg(long)]
    pub camera: PathBuf,
    /// Trusted centroid noise, pixels (overrides the camera file's `noise_px`).
    #[arg(long, allow_negative_numbers = true)]
    pub noise_px: Option<f64>,
    /// Parameters the trusted model calibrates (overrides the camera file's `free`).
    #[arg(long, value_delimiter = ',')]
    pub free: Vec<String>,
    /// Candidate effects (default: the whole library), comma separated.
    #[arg(long, value_delimiter = ',')]
    pub effects: Vec<String>,
    /// Cross-validation folds.
    #[arg(long, allow_negative_numbers = true, default_value_t = 5)]
    pub folds: usize,
    /// Family-wise significance level (of the gap test, of each family of findings, and of
    /// the selection, Bonferroni-corrected over the candidates).
    #[arg(long, allow_negative_numbers = true, default_value_t = 1e-4)]
    pub alpha: f64,
    /// Worker threads (0: all cores).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub threads: usize,
    /// Bootstrap resamples measuring each accepted effect's stability (0: not measured).
    #[arg(long, allow_negative_numbers = true, default_value_t = 20)]
    pub stability: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write an HTML report with PNG figures into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Embed the figures in the report's index.html (one file to send on).
    #[arg(long, requires = "report")]
    pub self_contained: bool,
    /// Write the final model's camera, carrying the accepted effects (`[effects.NAME]`
    /// tables) that calibrate, attitude, ekf, simulate and Python's Camera apply.
    #[arg(long)]
    pub write_camera: Option<PathBuf>,
    /// Write the report into a folder that is not empty and was not written by starcal.
    #[arg(long)]
    pub force: bool,
}

impl DiagnoseArgs {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        if let Some(n) = self.noise_px {
            trusted_noise(n)?;
        }
        params("--free", &self.free)?;
        effects(&self.effects)?;
        folds(self.folds)?;
        alpha(self.alpha)?;
        threads(self.threads)?;
        stability(self.stability)
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        let (obs, camera) = (self.obs.as_path(), self.camera.as_path());
        // the report's folder claimed before the diagnosis's minutes, not after
        let report = self
            .report
            .as_deref()
            .map(|dir| {
                starcal::report::claim_report_dir(dir, &[obs, camera], self.force)
                    .map(|r| r.self_contained(self.self_contained))
            })
            .transpose()?;
        if let Some(out) = &self.write_camera {
            check_output(out, &[obs, camera])?;
        }
        let (d, opts, data) = diagnose_files(
            obs,
            camera,
            self.noise_px,
            &self.free,
            &self.effects,
            self.folds,
            self.alpha,
            self.threads,
            self.stability,
        )?;
        if let Some(out) = &self.write_camera {
            check_output(out, &[obs, camera])?;
            let cf = io::read_camera(camera)?;
            let text = carried_camera_toml(&d, &cf, obs, camera)?;
            write_file(out, &text)?;
        }
        let json = DiagnosisJson::new(&d, &opts);
        if let Some(dir) = &report {
            starcal::report::write_report(dir, &d, &data, &serde_json::json!(json), obs)?;
        }
        if self.json {
            outln!("{}", serde_json::to_string(&json).unwrap_or_default());
        } else {
            out!("{}", diagnosis_text(&d));
            if let Some(dir) = &report {
                outln!("report: {}", dir.path().join("index.html").display());
            }
        }
        Ok(())
    }
}
