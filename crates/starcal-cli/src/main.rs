//! The `starcal` binary: parses arguments and dispatches (see `starcal_cli`).

use clap::Parser;

fn main() {
    let cli = starcal_cli::args::Cli::parse();
    match starcal_cli::run(cli) {
        Ok(()) => {}
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
}
