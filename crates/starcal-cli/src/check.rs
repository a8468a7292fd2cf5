//! The command-line options that need no file, checked before any file is read: every count
//! against its stated upper limit, every number against its plausible range
//! ([`starcal_core::ranges`]), every name (parameters, effects, models, hold-out kinds) against
//! what starcal knows. [`command`] runs them all for a parsed command line; [`crate::run`] calls
//! it first, and the commands take their typed values from the same converters
//! ([`starcal::options`], shared with Python), so an option is read one way only. The fuzz
//! target `fuzz/fuzz_targets/options.rs` feeds it arbitrary command lines.
//!
//! The library functions behind the commands keep their own checks too (Python calls them
//! without this layer); the limits here are the same constants or tighter.

use crate::args::Command;
use starcal_core::Error;

/// Checks every option of `cmd` that needs no file.
pub fn command(cmd: &Command) -> Result<(), Error> {
    match cmd {
        Command::Diagnose(a) => a.check(),
        Command::Montecarlo(a) => a.check(),
        Command::Calibrate(a) => a.check(),
        Command::Attitude(_) => Ok(()),
        Command::Simulate(a) => a.check(),
        Command::Lens { what } => what.check(),
        Command::FitAngleModel(a) => a.check(),
        Command::Ekf(a) => a.check(),
        Command::Scenario { what } => what.check(),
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
            ("starcal scenario geo --out d --stride 0", "--stride"),
            ("starcal scenario geo --out d --noise-px nan", "--noise-px"),
            ("starcal diagnose o --camera c --folds 1", "--folds"),
            (
                "starcal diagnose o --camera c --threads 1000000000",
                "--threads",
            ),
            (
                "starcal diagnose o --camera c --noise-px 1e-160",
                "--noise-px",
            ),
            ("starcal diagnose o --camera c --alpha 1", "--alpha"),
            ("starcal diagnose o --camera c --free f_px,zz", "--free"),
            ("starcal montecarlo --trials 0", "--trials"),
            ("starcal montecarlo --stars 2", "--stars"),
            ("starcal montecarlo --temps 0:1e9", "--temps"),
            (
                "starcal montecarlo --thermal-ppm-per-c inf",
                "--thermal-ppm-per-c",
            ),
            ("starcal montecarlo --threads 100000", "--threads"),
            ("starcal simulate --camera c --out o --frames 0", "--frames"),
            ("starcal simulate --camera c --out o --epoch 1e9", "--epoch"),
            (
                "starcal simulate --camera c --out o --mag-limit nan",
                "--mag-limit",
            ),
            ("starcal calibrate o --camera c --fix k9", "--fix"),
            (
                "starcal calibrate o --camera c --cross-validate pixels",
                "--cross-validate",
            ),
            ("starcal calibrate o --camera c --effects none", "--effects"),
            ("starcal lens trace p --alpha-deg 95", "--alpha-deg"),
            ("starcal lens trace p --temp-c 1e4", "--temp-c"),
            ("starcal lens trace p --temp-c 0,temp--json", "--temp-c"),
            (
                "starcal fit-angle-model p --alpha-deg 0:10:0.0001 --temp-c -200:300:0.01",
                "--alpha-deg, --temp-c",
            ),
            ("starcal ekf o --camera c --q-frac -1", "--q-frac"),
            ("starcal ekf o --camera c --max-stars 1", "--max-stars"),
        ] {
            let e = checked(line).expect_err(line);
            assert!(
                e.contains(&format!("field '{flag}'")) || e.contains(flag),
                "{line}: {e}"
            );
            assert!(e.len() < 400, "{line}: {e}");
        }
    }

    #[test]
    fn the_defaults_and_the_readme_lines_pass() {
        for line in [
            "starcal diagnose o --camera c",
            "starcal montecarlo",
            "starcal montecarlo --noise-px 0.02,0.05 --stars 10,18 --temps -20:20 --trials 50",
            "starcal simulate --camera c --out o --frames 40",
            "starcal calibrate o --camera c --fix k3,f --free a4,a5,a6 --cross-validate stars",
            "starcal lens trace p --temp-c -50:0:10",
            "starcal fit-angle-model p",
            "starcal ekf o --camera c --max-stars 8",
            "starcal scenario geo --out d",
        ] {
            assert_eq!(checked(line), Ok(()), "{line}");
        }
    }
}
