//! The options of `starcal-repro` that need no file, checked before anything runs: every count
//! against its stated limit (a reproduction of 10^12 trials is refused, not an aborted
//! allocation), every number against its range, with errors that name the option.

use crate::args::{BlindCmd, Command};
use starcal::options::{arg_err, count, number, sim_noise, stability, threads};
use starcal_core::Error;

/// Most seeded trials (or random fields) of one reproduction.
pub const MAX_REPRO_TRIALS: usize = 100_000;

/// Most frames of `starcal-repro thermal-diagnosis`.
pub const MAX_REPRO_FRAMES: usize = 10_000;

/// Checks every option of `cmd` that needs no file.
pub fn command(cmd: &Command) -> Result<(), Error> {
    match cmd {
        Command::Zy3 { .. } => Ok(()),
        Command::Tables { trials, .. } | Command::Start { trials, .. } => {
            count("--trials", *trials, 1, MAX_REPRO_TRIALS, "trials")
        }
        Command::AngleModel { fields, .. } => {
            count("--fields", *fields, 1, MAX_REPRO_TRIALS, "fields")
        }
        Command::Geo { geo, q_frac, .. } => {
            geo.check()?;
            number("--q-frac", *q_frac, 0.0, 1e6, "")
        }
        Command::ThermalDiagnosis {
            frames, noise_px, ..
        } => {
            count("--frames", *frames, 2, MAX_REPRO_FRAMES, "frames")?;
            sim_noise(*noise_px)
        }
        Command::Fig2 { trials, step, .. } => {
            count("--trials", *trials, 1, MAX_REPRO_TRIALS, "trials")?;
            number("--step", *step, 1e-4, 1.0, " px")?;
            let levels = (1.0 / step).floor() + 1.0;
            if levels * (*trials as f64) > 1e7 {
                return Err(arg_err(
                    "--trials, --step",
                    format!("{trials} trials x {levels} noise levels: at most 1e7 calibrations"),
                ));
            }
            Ok(())
        }
        Command::Blind { what } => match what {
            BlindCmd::Generate { .. } | BlindCmd::Score { .. } => Ok(()),
            BlindCmd::Run {
                threads: t,
                stability: st,
                ..
            } => {
                threads(*t)?;
                stability(*st)
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::args::Cli;
    use clap::Parser;

    fn checked(line: &str) -> Result<(), String> {
        let cli = Cli::try_parse_from(line.split_whitespace()).map_err(|e| e.to_string())?;
        command(&cli.command).map_err(|e| e.to_string())
    }

    #[test]
    fn the_command_tree_is_well_formed() {
        // clap's own checks of every subcommand (unique names and groups, defaults that parse)
        <Cli as clap::CommandFactory>::command().debug_assert();
    }

    #[test]
    fn counts_and_numbers_outside_their_limits_are_refused_naming_the_option() {
        for (line, flag) in [
            ("starcal-repro tables --trials 1000000000000", "--trials"),
            ("starcal-repro start --trials 0", "--trials"),
            (
                "starcal-repro angle-model --fields 1000000000000",
                "--fields",
            ),
            (
                "starcal-repro thermal-diagnosis --frames 1000000000000",
                "--frames",
            ),
            (
                "starcal-repro fig2 --out d --trials 100000 --step 0.001",
                "--trials, --step",
            ),
            ("starcal-repro fig2 --out d --step 0", "--step"),
            ("starcal-repro geo --stride 0", "--stride"),
            ("starcal-repro geo --q-frac -1", "--q-frac"),
            ("starcal-repro blind run d --threads 100000", "--threads"),
        ] {
            let e = checked(line).expect_err(line);
            assert!(e.contains(&format!("field '{flag}'")), "{line}: {e}");
            assert!(e.len() < 400, "{line}: {e}");
        }
    }

    #[test]
    fn the_defaults_pass() {
        for line in [
            "starcal-repro zy3",
            "starcal-repro tables",
            "starcal-repro start",
            "starcal-repro angle-model",
            "starcal-repro geo",
            "starcal-repro thermal-diagnosis",
            "starcal-repro fig2 --out d",
            "starcal-repro blind generate d",
            "starcal-repro blind run d",
            "starcal-repro blind score d",
        ] {
            assert_eq!(checked(line), Ok(()), "{line}");
        }
    }
}
