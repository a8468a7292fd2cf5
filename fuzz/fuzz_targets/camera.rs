//! CAMERA.toml reader: any UTF-8 text gives a camera or an error naming the file.
#![no_main]
use libfuzzer_sys::fuzz_target;
use starcal_core::{io, Error};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Err(e) = io::parse_camera(text, "fuzz") {
            assert!(matches!(e, Error::Input { ref file, .. } if file == "fuzz"));
        }
    }
});
