//! Library behind the `starcal` binary: the arguments ([`args`]), one module per command
//! ([`commands`]) and the checks of the options ([`check`]). The work is the `starcal`
//! library's; a command reads its options, calls it and prints. `main.rs` only parses and
//! dispatches to [`run`].
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        reason = "a test fails by panicking"
    )
)]

/// `println!` onto standard output through [`emit`]: a closed pipe ends quietly, a failed
/// write (a full disk) is an error of the command (`?` in a function returning `Result<_, Error>`).
macro_rules! outln {
    ($($t:tt)*) => {
        starcal::files::emit(&format!("{}\n", format_args!($($t)*)))?
    };
}

/// `print!` through [`emit`] (see [`outln!`]).
macro_rules! out {
    ($($t:tt)*) => {
        starcal::files::emit(&format!($($t)*))?
    };
}

pub mod args;
pub mod check;
pub mod commands;

use args::{Cli, Command};
use starcal_core::Error;

/// Runs a parsed command line: the options checked ([`check::command`]), then the command.
pub fn run(cli: Cli) -> Result<(), Error> {
    check::command(&cli.command)?;
    match cli.command {
        Command::Diagnose(a) => a.run(),
        Command::Montecarlo(a) => a.run(),
        Command::Calibrate(a) => a.run(),
        Command::Attitude(a) => a.run(),
        Command::Simulate(a) => a.run(),
        Command::Lens { what } => what.run(),
        Command::FitAngleModel(a) => a.run(),
        Command::Ekf(a) => a.run(),
        Command::Scenario { what } => what.run(),
    }
}
