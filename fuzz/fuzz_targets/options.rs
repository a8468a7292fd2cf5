//! The option parser: any command line (arguments separated by NUL bytes in the input, any
//! bytes in an argument) is parsed by clap into a command or a clap error, and a parsed command
//! passes `starcal_cli::check::command` (the checks run before any file is read) or gets an
//! error that names the option and stays short. Never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use starcal_cli::args::Cli;
use starcal_core::Error;
use std::ffi::OsString;
use std::os::unix::ffi::OsStringExt;

fuzz_target!(|data: &[u8]| {
    let args: Vec<OsString> = std::iter::once(OsString::from("starcal"))
        .chain(data.split(|&b| b == 0).take(64).map(|a| OsString::from_vec(a.to_vec())))
        .collect();
    match <Cli as clap::Parser>::try_parse_from(args) {
        Err(e) => {
            let _ = e.render().to_string();
        }
        Ok(cli) => {
            if let Err(e) = starcal_cli::check::command(&cli.command) {
                let text = e.to_string();
                assert!(
                    matches!(&e, Error::Input { file, field, .. }
                        if file == "(command line)" && field.starts_with("--")),
                    "{e:?}"
                );
                assert!(text.len() < 600, "{text}");
            }
        }
    }
});
