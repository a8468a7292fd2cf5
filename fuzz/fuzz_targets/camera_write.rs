//! CAMERA.toml writer (`update_camera_text`, behind `calibrate`/`diagnose --write-camera`): any
//! camera text that reads, written with its own camera, reads back the same; written with new
//! values, it reads back as the new camera with everything else as it was, edited in place
//! (never written afresh). The first byte of the input sets the change of the parameters.
#![no_main]
use libfuzzer_sys::fuzz_target;
use starcal_core::{io, Param};

fuzz_target!(|data: &[u8]| {
    let Some((&k, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    let Ok(f) = io::parse_camera(text, "fuzz") else {
        return;
    };
    let same = io::parse_camera(&io::update_camera_text(text, &f.camera, &[]), "fuzz");
    assert_eq!(same.as_ref().ok(), Some(&f), "{text}");
    let scale = (f64::from(k) - 127.5) * 1e-6;
    let mut c = f.camera;
    for p in Param::ALL.into_iter().filter(|p| f.camera.has_param(*p)) {
        c.set(p, c.get(p) * (1.0 + scale));
    }
    // only a camera that a file may hold (a change can push a value past its plausible range)
    if io::parse_camera(&io::camera_to_toml(&c, None), "").is_err() {
        return;
    }
    let out = io::update_camera_text(text, &c, &[("noise_px", "0.07".into())]);
    // edited in place: the output begins as the input does (an input may itself begin with the
    // comment a fresh file starts with; the fuzzer found one)
    const FRESH: &str = "# written afresh: the camera file's keys could not be edited in place\n";
    assert!(
        !out.starts_with(FRESH) || text.starts_with(FRESH),
        "{text}\n->\n{out}"
    );
    let g = io::parse_camera(&out, "fuzz").unwrap_or_else(|e| panic!("{e}\n{out}"));
    assert!(io::same_camera(&g.camera, &c), "{out}");
    assert_eq!(g.noise_px, Some(0.07));
    assert_eq!(
        (&g.free, g.site_deg, &g.effects, g.pixel_pitch_um, g.t_ref_c, &g.unknown_keys),
        (&f.free, f.site_deg, &f.effects, f.pixel_pitch_um, f.t_ref_c, &f.unknown_keys),
        "{out}"
    );
});
