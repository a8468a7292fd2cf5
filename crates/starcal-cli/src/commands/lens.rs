//! `starcal lens trace`: the chief rays of a thermal lens prescription
//! ([`starcal::lens::trace_table`]).

use clap::{Args, Subcommand};
use starcal::json::pretty;
use starcal::lens::trace_table;
use starcal::options::trace_grid;
use starcal_core::{io, Error};
use std::path::PathBuf;

/// `starcal lens ...`
#[derive(Debug, Subcommand)]
pub enum LensCmd {
    /// Chief-ray image points: alpha, t -> x, y (detector, mm), h and beta of eq. 12.
    Trace(TraceArgs),
}

/// Arguments of `starcal lens trace`.
#[derive(Debug, Args)]
pub struct TraceArgs {
    /// Lens prescription (TOML).
    pub prescription: PathBuf,
    /// Field angles, degrees: start:stop:step or a comma list.
    #[arg(long, default_value = "0:12.5:0.5", allow_hyphen_values = true)]
    pub alpha_deg: String,
    /// Temperatures, °C: start:stop:step or a comma list [default: the prescription's
    /// reference temperature, t_ref_c].
    #[arg(long, allow_hyphen_values = true)]
    pub temp_c: Option<String>,
    /// Print JSON instead of CSV.
    #[arg(long)]
    pub json: bool,
}

impl LensCmd {
    /// Checks the options that need no file.
    pub fn check(&self) -> Result<(), Error> {
        match self {
            // without --temp-c, the one temperature is the lens's (read with the file)
            Self::Trace(a) => trace_grid(&a.alpha_deg, a.temp_c.as_deref().unwrap_or("0")),
        }
    }

    /// Runs the command.
    pub fn run(self) -> Result<(), Error> {
        match self {
            Self::Trace(a) => {
                let lens = io::load_lens(&a.prescription)?;
                let (csv, v) =
                    trace_table(&lens, &a.prescription, &a.alpha_deg, a.temp_c.as_deref())?;
                if a.json {
                    outln!("{}", pretty(&v));
                } else {
                    out!("{csv}");
                }
                Ok(())
            }
        }
    }
}
