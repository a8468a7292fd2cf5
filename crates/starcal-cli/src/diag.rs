//! `starcal diagnose`: the diagnosis of files, printed, with its report and camera file.

use crate::write_file;
use starcal::diagnosis::{carried_camera_toml, diagnose_files, diagnosis_json, diagnosis_text};
pub use starcal::options::arg_err;
use starcal_core::io;
use starcal_core::Error;
use std::path::Path;

/// Arguments of `starcal diagnose`.
pub struct DiagnoseArgs<'a> {
    /// OBS.csv.
    pub obs: &'a Path,
    /// CAMERA.toml.
    pub camera: &'a Path,
    /// `--noise-px`.
    pub noise_px: Option<f64>,
    /// `--free`.
    pub free: &'a [String],
    /// `--effects`.
    pub effects: &'a [String],
    /// `--folds`.
    pub folds: usize,
    /// `--alpha`.
    pub alpha: f64,
    /// `--threads`.
    pub threads: usize,
    /// `--stability`.
    pub stability: usize,
    /// `--json`.
    pub json: bool,
    /// `--report`.
    pub report: Option<&'a Path>,
    /// `--write-camera`.
    pub write_camera: Option<&'a Path>,
    /// `--force`: replace the files of a non-empty report folder.
    pub force: bool,
}

/// `starcal diagnose`.
pub fn diagnose_cmd(a: &DiagnoseArgs) -> Result<(), Error> {
    if let Some(dir) = a.report {
        starcal::report::check_report_dir(dir, a.force)?;
    }
    if let Some(out) = a.write_camera {
        crate::check_output(out, &[a.obs, a.camera])?;
    }
    let (d, opts, data) = diagnose_files(
        a.obs,
        a.camera,
        a.noise_px,
        a.free,
        a.effects,
        a.folds,
        a.alpha,
        a.threads,
        a.stability,
    )?;
    if let Some(out) = a.write_camera {
        crate::check_output(out, &[a.obs, a.camera])?;
        let cf = io::read_camera(a.camera)?;
        let text = carried_camera_toml(&d, &cf, a.obs, a.camera)?;
        write_file(out, &text)?;
    }
    let v = diagnosis_json(&d, &opts);
    if let Some(dir) = a.report {
        starcal::report::write_report(dir, &d, &data, &v, a.obs, a.force)?;
    }
    if a.json {
        outln!("{v}");
    } else {
        out!("{}", diagnosis_text(&d));
        if let Some(dir) = a.report {
            outln!("report: {}", dir.join("index.html").display());
        }
    }
    Ok(())
}
