//! The `starcal-repro` binary: parses arguments and dispatches (see `starcal_repro`).

use clap::Parser;

fn main() {
    let cli = starcal_repro::args::Cli::parse();
    if let Err(e) = starcal_repro::run(cli) {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
}
