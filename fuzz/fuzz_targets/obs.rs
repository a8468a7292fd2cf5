//! OBS.csv reader: any bytes give observations or an error naming the file, never a panic;
//! the checks against a camera and the dataset conversion never panic either.
#![no_main]
use libfuzzer_sys::fuzz_target;
use starcal_core::{io, Camera, Error, Model};

fuzz_target!(|data: &[u8]| {
    match io::parse_obs(data, "fuzz") {
        Ok(o) => {
            let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
            let _ = o.check_against(&cam, "fuzz");
            let _ = o.check_scale(&cam, "fuzz");
            let _ = o.dataset();
        }
        Err(e) => assert!(matches!(e, Error::Input { ref file, .. } if file == "fuzz")),
    }
});
