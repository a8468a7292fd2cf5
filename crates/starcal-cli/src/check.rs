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

use crate::args::{Command, LensCmd, ScenarioCmd};
use starcal::options::{
    alpha, arg_err, count, effects, folds, geo, hold_out, number, params, sim_noise, stability,
    threads, trace_grid, trusted_noise, EPOCH_YR,
};
use starcal_core::{ranges, Error};

/// Checks every option of `cmd` that needs no file.
pub fn command(cmd: &Command) -> Result<(), Error> {
    match cmd {
        Command::Diagnose {
            noise_px,
            free,
            effects: e,
            folds: f,
            alpha: a,
            threads: t,
            stability: st,
            ..
        } => {
            if let Some(n) = noise_px {
                trusted_noise(*n)?;
            }
            params("--free", free)?;
            effects(e)?;
            folds(*f)?;
            alpha(*a)?;
            threads(*t)?;
            stability(*st)
        }
        Command::Montecarlo {
            noise_px,
            stars,
            temps,
            models,
            frames,
            trials,
            thermal_ppm_per_c,
            threads: t,
            ..
        } => {
            for n in noise_px {
                sim_noise(*n)?;
            }
            for s in stars {
                count(
                    "--stars",
                    *s,
                    3,
                    starcal::montecarlo::MAX_STARS_PER_FRAME,
                    "stars per frame",
                )?;
            }
            starcal::montecarlo::parse_temps(temps)?;
            starcal::montecarlo::parse_models(models)?;
            count(
                "--frames",
                *frames,
                1,
                starcal::montecarlo::MAX_FRAMES_PER_TRIAL,
                "frames per trial",
            )?;
            let cells = noise_px
                .len()
                .saturating_mul(stars.len())
                .saturating_mul(temps.len())
                .saturating_mul(models.len());
            if cells == 0 {
                return Err(arg_err(
                    "--noise-px, --stars, --temps, --models",
                    String::from("a campaign needs at least one value of each"),
                ));
            }
            let all = cells.saturating_mul(*trials);
            if *trials == 0 || all > starcal::montecarlo::MAX_TRIALS {
                return Err(arg_err(
                    "--trials",
                    format!(
                        "{cells} cells x {trials} trials: at least 1 and at most {} trials in all",
                        starcal::montecarlo::MAX_TRIALS
                    ),
                ));
            }
            number(
                "--thermal-ppm-per-c",
                *thermal_ppm_per_c,
                -1e4,
                1e4,
                " ppm/C",
            )?;
            threads(*t)
        }
        Command::Calibrate {
            fix,
            free,
            cross_validate,
            effects: e,
            ..
        } => {
            params("--fix", fix)?;
            params("--free", free)?;
            if let Some(v) = cross_validate {
                hold_out(v)?;
            }
            effects(e).map(|_| ())
        }
        Command::Attitude { .. } => Ok(()),
        Command::Simulate {
            frames,
            stars,
            mag_limit,
            noise_px,
            epoch,
            ..
        } => {
            starcal_core::sim::check_counts(*frames, *stars)
                .map_err(|e| arg_err("--frames, --stars", e.to_string()))?;
            count(
                "--frames",
                *frames,
                1,
                starcal_core::sim::MAX_FRAMES,
                "frames",
            )?;
            count(
                "--stars",
                *stars,
                3,
                starcal_core::sim::MAX_STARS_TOTAL,
                "stars per frame",
            )?;
            number("--mag-limit", *mag_limit, ranges::MAG.0, ranges::MAG.1, "")?;
            number("--epoch", *epoch, EPOCH_YR.0, EPOCH_YR.1, " (Julian years)")?;
            match noise_px {
                Some(n) => sim_noise(*n),
                None => Ok(()),
            }
        }
        Command::Lens {
            what: LensCmd::Trace {
                alpha_deg, temp_c, ..
            },
        }
        | Command::FitAngleModel {
            alpha_deg, temp_c, ..
        } => trace_grid(alpha_deg, temp_c),
        Command::Ekf {
            q_frac, max_stars, ..
        } => {
            number("--q-frac", *q_frac, 0.0, 1e6, "")?;
            match max_stars {
                Some(k) => count("--max-stars", *k, 2, usize::MAX, "stars (one pair) a frame"),
                None => Ok(()),
            }
        }
        Command::Scenario {
            what:
                ScenarioCmd::Geo {
                    stars,
                    noise_px,
                    stride,
                    ..
                },
        } => geo(*stars, *noise_px, *stride),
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
