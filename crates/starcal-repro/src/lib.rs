//! starcal-repro: the reproductions of the papers and the blind suite of the diagnosis,
//! beside the product and not inside it. It depends on the library (`starcal`, `starcal-core`);
//! the `starcal` binary does not depend on it.
//!
//! - [`repro`]: seed 001 (Yuan & Zhang 2017): ZY-3 Tables 1-2, simulation Tables 3-5, Fig. 2,
//!   the start-value study.
//! - [`repro000`]: seed 000 (Sun, Xiao, Geng): the angle model on the ray-traced thermal lens,
//!   the GEO scenario's EKF (Figs. 5-7), the thermal diagnosis.
//! - [`blind`]: the blind suite of the sim-to-real diagnosis.
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        reason = "a test fails by panicking"
    )
)]

/// `println!` onto standard output through [`starcal::files::emit`]: a closed pipe ends
/// quietly, a failed write (a full disk) is an error of the command.
macro_rules! outln {
    ($($t:tt)*) => {
        starcal::files::emit(&format!("{}\n", format_args!($($t)*)))?
    };
}

/// `print!` through [`starcal::files::emit`] (see [`outln!`]).
macro_rules! out {
    ($($t:tt)*) => {
        starcal::files::emit(&format!($($t)*))?
    };
}

pub mod args;
pub mod blind;
pub mod check;
pub mod repro;
pub mod repro000;

use args::{BlindCmd, Cli, Command};
use starcal::files::{claim_folder, load_lens_arg};
use starcal_core::Error;
use std::path::{Path, PathBuf};

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<(), Error> {
    check::command(&cli.command)?;
    match cli.command {
        Command::Zy3 { obs, json } => repro::zy3(obs.as_deref(), json),
        Command::ThermalDiagnosis {
            lens,
            frames,
            noise_px,
            seed,
            out,
            json,
            force,
        } => {
            if let Some(dir) = &out {
                let inputs: Vec<&Path> = lens.iter().map(PathBuf::as_path).collect();
                claim_folder(dir, "--out", &inputs, force)?;
            }
            repro000::thermal_diagnosis(
                lens.as_deref(),
                frames,
                noise_px,
                seed,
                out.as_deref(),
                json,
            )
        }
        Command::Tables { trials, seed, json } => repro::tables(trials, seed, json),
        Command::Start { trials, seed, json } => repro::start(trials, seed, json),
        Command::Geo {
            out,
            geo,
            q_frac,
            json,
            force,
        } => {
            let l = geo.lens()?;
            claim_folder(&out, "--out", &geo.inputs(), force)?;
            let o = geo.options(starcal::scenario::GeoOptions::default().seed);
            repro000::reproduce_geo(&l, &out, &o, q_frac, json).map(|_| ())
        }
        Command::AngleModel {
            lens,
            fields,
            seed,
            json,
        } => {
            let l = load_lens_arg(lens.as_deref())?;
            repro000::angle_model(&l, fields, seed, json)
        }
        Command::Fig2 {
            out,
            trials,
            step,
            seed,
            force,
        } => {
            claim_folder(&out, "--out", &[], force)?;
            repro::fig2(&out, trials, step, seed)
        }
        Command::Blind { what } => match what {
            BlindCmd::Generate { dir, force } => {
                claim_folder(&dir, "DIR", &[], force)?;
                blind::blind_generate(&dir)
            }
            BlindCmd::Run {
                dir,
                threads,
                stability,
            } => blind::blind_run(&dir, threads, stability),
            BlindCmd::Score { dir, json } => blind::blind_score(&dir, json),
        },
    }
}
