//! File formats: observations (OBS.csv), camera files (CAMERA.toml) and lens prescriptions.
//!
//! Every problem in an input file is an [`Error::Input`] naming the file, the 1-based line and
//! the field, never a panic.
//!
//! - [`csv`]: the one CSV reader of the input tables, with named columns.
//! - [`obs`]: OBS.csv (observations).
//! - [`camera`]: CAMERA.toml (camera, noise, free list, site, carried effects), read and
//!   written back in place.
//! - [`lens`]: lens prescriptions.

pub mod camera;
pub mod csv;
pub mod lens;
pub mod obs;
mod spanned;

pub use camera::{
    camera_to_toml, effects_to_toml, parse_camera, parse_effects_toml, read_camera, same_camera,
    update_camera_text, CameraFile,
};
pub use lens::{load_lens, parse_lens, parse_prescription, read_prescription};
pub use obs::{dataset_to_obs_csv, parse_obs, read_obs, ObsRow, Observations};

use crate::{Error, Param};
use std::string::String;

pub(crate) fn input_err(file: &str, line: usize, field: &str, message: impl Into<String>) -> Error {
    Error::Input {
        file: file.to_string(),
        line,
        field: field.to_string(),
        message: message.into(),
    }
}

/// The parameter of a name as written in files and on the command line: [`Param::name`], or the
/// same without `_px` (`f`, `x0`, `y0`, `fy`).
pub fn param_from_name(name: &str) -> Option<Param> {
    Param::from_name(name).or_else(|| Param::from_name(&format!("{name}_px")))
}

/// The text of a file; errors name the file (and the line of bytes that are not UTF-8).
pub fn read_text_file(path: &std::path::Path) -> Result<String, Error> {
    let name = path.display().to_string();
    let bytes =
        std::fs::read(path).map_err(|e| input_err(&name, 0, "", format!("cannot read: {e}")))?;
    String::from_utf8(bytes).map_err(|e| {
        let bytes = e.as_bytes();
        let valid = e.utf8_error().valid_up_to();
        #[allow(
            clippy::naive_bytecount,
            reason = "once, on the error path: not worth the bytecount crate"
        )]
        let line = bytes[..valid].iter().filter(|&&b| b == b'\n').count() + 1;
        input_err(&name, line, "", "not valid UTF-8")
    })
}

#[cfg(test)]
mod tests {
    use super::camera::*;
    use super::obs::*;
    use super::*;
    use crate::{Camera, Model};

    const EFFECTS_CAM: &str = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nk1 = -4e-9\nnoise_px = 0.1\n";

    fn carried() -> crate::diagnose::carried::Carried {
        use crate::diagnose::carried::{Carried, Refraction, Refs, Term, Zenith};
        use crate::diagnose::Effect;
        let mut refs = Refs::default_for(510.0, 515.0, 2880.0);
        refs.temp_c = 12.5;
        refs.mag = 5.25;
        refs.time_s = 3600.0;
        refs.t0_s = Some(100.0);
        refs.radial_power = 3;
        Carried {
            refs,
            terms: vec![
                Term {
                    effect: Effect::RadialHighOrder,
                    values: [1e-21, 0.0, 0.0, 0.0],
                },
                Term {
                    effect: Effect::ThermalFocal,
                    values: [2e-6, 1e-5, 0.0, 0.0],
                },
                Term {
                    effect: Effect::CentroidMagnitudeBias,
                    values: [0.01, -0.02, 3e-5, 0.0],
                },
                Term {
                    effect: Effect::PixelPhaseBias,
                    values: [0.02, -0.01, 0.003, 0.0],
                },
                Term {
                    effect: Effect::FocalDriftTime,
                    values: [1e-7, 0.0, 0.0, 0.0],
                },
            ],
            refraction: Some(Refraction {
                a: 2.8e-4,
                zenith: Zenith::Fitted {
                    lat: 0.7,
                    lst0: 2.1,
                },
            }),
        }
    }

    #[test]
    fn a_camera_file_updated_keeps_what_was_not_fitted() {
        let original = "# lab values, 2026-03\nname = \"head 2\"\nmodel = \"angle_thermal\"\nwidth = 1024\nheight = 1024\nfocal_mm = 43.3\npixel_pitch_um = 15\nx0_px = 512   # from the lab\ny0_px = 512\nt_ref_c = -40\na3 = 1.0\na6 = 1e-4\nnoise_px = 0.05\n";
        let f = parse_camera(original, "c.toml").unwrap();
        // read -> write -> read: the same camera and the same other fields
        let same = update_camera_text(original, &f.camera, &[]);
        let g = parse_camera(&same, "c.toml").unwrap();
        assert_eq!(g.camera, f.camera);
        assert_eq!(
            (g.noise_px, g.t_ref_c, g.pixel_pitch_um),
            (f.noise_px, f.t_ref_c, f.pixel_pitch_um)
        );
        assert!(
            same.contains("# lab values")
                && same.contains("name = \"head 2\"")
                && same.contains("# from the lab")
        );
        // new values written in, the rest kept
        let mut c = f.camera;
        c.set(Param::X0, 513.25);
        let text = update_camera_text(original, &c, &[("noise_px", "0.07".into())]);
        let h = parse_camera(&text, "c.toml").unwrap();
        assert_eq!(h.camera.get(Param::X0), 513.25);
        assert_eq!(h.camera.temp_c, -40.0);
        assert_eq!(h.noise_px, Some(0.07));
        assert!(text.contains("x0_px = 5.1325e2   # from the lab"), "{text}");
        // effects tables after the top-level keys stay where they are
        let with = format!("{original}\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\n\n[effects.detector_tilt]\ntau_x = 0.001\ntau_y = 0\n");
        let k = parse_camera(
            &update_camera_text(&with, &c, &[("free", "[\"x0_px\"]".into())]),
            "c.toml",
        )
        .unwrap();
        assert_eq!(k.effects, parse_camera(&with, "c.toml").unwrap().effects);
        assert_eq!(k.free, Some(vec![Param::X0]));
    }

    #[test]
    fn a_camera_file_in_another_toml_spelling_is_edited_in_place() {
        let original = "# head 3\nwidth = 1024\nheight = 1024\n\"f_px\" = 2886.5 # lab\nx0_px = 512\ny0_px = 512\nk1 = 1e-9\n\n[site]\nlat_deg = 40.0\nlon_deg = 116.3\n";
        let f = parse_camera(original, "c.toml").unwrap();
        let mut c = f.camera;
        c.set(Param::F, 2890.0);
        let text = update_camera_text(original, &c, &[("noise_px", "0.07".into())]);
        let g = parse_camera(&text, "c.toml").unwrap();
        assert!(same_camera(&g.camera, &c), "{text}");
        assert_eq!((g.noise_px, g.site_deg), (Some(0.07), f.site_deg));
        assert!(
            text.starts_with("# head 3") && text.contains("\"f_px\" = 2.89e3 # lab"),
            "{text}"
        );
        // the new key goes with the top-level keys, before the tables
        assert!(
            text.find("noise_px").unwrap() < text.find("[site]").unwrap(),
            "{text}"
        );
    }

    #[test]
    fn a_camera_text_that_is_not_toml_is_written_afresh() {
        let c = parse_camera(EFFECTS_CAM, "c.toml").unwrap().camera;
        let text = update_camera_text("width = = 3\n", &c, &[("noise_px", "0.07".into())]);
        assert!(text.starts_with("# written afresh"), "{text}");
        let g = parse_camera(&text, "c.toml").unwrap();
        assert!(
            same_camera(&g.camera, &c) && g.noise_px == Some(0.07),
            "{text}"
        );
    }

    #[test]
    fn effects_tables_round_trip() {
        let c = carried();
        let text = format!("{EFFECTS_CAM}{}", effects_to_toml(&c, &[]));
        let f = parse_camera(&text, "c.toml").unwrap();
        assert_eq!(f.effects, Some(c));
        assert!(f.unknown_keys.is_empty(), "{:?}", f.unknown_keys);
    }

    #[test]
    fn effects_tables_with_a_site_round_trip_on_their_own() {
        use crate::diagnose::carried::Zenith;
        let mut c = carried();
        c.refraction = Some(crate::diagnose::carried::Refraction {
            a: 2.8e-4,
            zenith: Zenith::Site(crate::diagnose::Site {
                lat: crate::math::deg2rad(40.0),
                lon: crate::math::deg2rad(-105.25),
            }),
        });
        let text = effects_to_toml(&c, &[]);
        let back = parse_effects_toml(&text, "e.toml").unwrap();
        let Some(Zenith::Site(s)) = back.refraction.map(|r| r.zenith) else {
            panic!("{back:?}");
        };
        approx::assert_relative_eq!(crate::math::rad2deg(s.lat), 40.0, epsilon = 1e-12);
        approx::assert_relative_eq!(crate::math::rad2deg(s.lon), -105.25, epsilon = 1e-12);
    }

    #[test]
    fn effects_tables_errors_name_line_and_field() {
        let c = carried();
        let good = format!("{EFFECTS_CAM}{}", effects_to_toml(&c, &[]));
        let err = |t: &str| parse_camera(t, "c.toml").unwrap_err().to_string();
        // an unknown effect, a misspelled parameter, a missing one, a missing reference
        let t = format!("{good}\n[effects.lens_wobble]\na = 1\n");
        let m = err(&t);
        let line = t.lines().position(|l| l.contains("lens_wobble")).unwrap() + 1;
        assert!(
            m.contains(&format!("c.toml:{line}")) && m.contains("lens_wobble"),
            "{m}"
        );
        let t = good.replace("\nax = ", "\naxx = ");
        let m = err(&t);
        let line = t.lines().position(|l| l.starts_with("axx")).unwrap() + 1;
        assert!(
            m.contains(&format!("c.toml:{line}")) && m.contains("axx"),
            "{m}"
        );
        let t = good.replace("\nbr = ", "\n# br = ");
        assert!(err(&t).contains("needs br"), "{}", err(&t));
        let t = good.replace("\nmag_ref = ", "\n# mag_ref = ");
        assert!(err(&t).contains("mag_ref"), "{}", err(&t));
        // the noise is not carried
        let t = format!("{good}\n[effects.centroid_noise]\nsigma = 1\n");
        assert!(err(&t).contains("cannot be carried"), "{}", err(&t));
        // refraction without a zenith or a site
        let t = good
            .replace("\nlat = ", "\n# lat = ")
            .replace("\nlst0 = ", "\n# lst0 = ");
        assert!(err(&t).contains("site_lat_deg"), "{}", err(&t));
        // a phase bias too large to invert
        let t = good.replace("\nax = 0.02", "\nax = 0.2");
        assert!(err(&t).contains("pixel_phase_bias"), "{}", err(&t));
    }

    #[test]
    fn corrected_observations_need_the_columns_their_effects_use() {
        let c = carried();
        let obs = "frame,x_px,y_px,ra_deg,dec_deg,mag,temp_c,time_s\n1,500,500,120,40,5,10,200\n1,600,400,120.5,40.2,6,10,200\n";
        let o = parse_obs(obs.as_bytes(), "o.csv").unwrap();
        let k = o.corrected(&c, "o.csv").unwrap();
        assert!((k.rows[0].px - o.rows[0].px).norm() > 1e-3);
        assert!((k.rows[0].dec_deg - o.rows[0].dec_deg).abs() > 1e-6);
        let obs = "frame,x_px,y_px,ra_deg,dec_deg,temp_c,time_s\n1,500,500,120,40,10,200\n1,600,400,120.5,40.2,10,200\n";
        let o = parse_obs(obs.as_bytes(), "o.csv").unwrap();
        let m = o.corrected(&c, "o.csv").unwrap_err().to_string();
        assert!(
            m.contains("o.csv:2") && m.contains("mag") && m.contains("centroid_magnitude_bias"),
            "{m}"
        );
    }

    fn msg(r: Result<Observations, Error>) -> String {
        match r {
            Ok(_) => String::from("ok"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn parses_comments_extra_columns_and_order() {
        let t = b"# comment\nframe,star,x_px,y_px,ra_deg,dec_deg,extra\n1,a,10,20,30,40,zz\n# mid\n2,b,11,21,31,41,q\n1,c,12,22,32,42,q\n2,d,13,23,33,43,q\n";
        let o = parse_obs(t, "t.csv").unwrap_or_default();
        assert_eq!(o.rows.len(), 4);
        assert_eq!(o.frame_labels, vec!["1", "2"]);
        assert_eq!(o.frame_rows, vec![vec![0, 2], vec![1, 3]]);
        assert_eq!(o.rows[2].line, 6);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let m = msg(parse_obs(b"frame,x_px,y_px,ra_deg\n", "a.csv"));
        assert!(m.contains("a.csv:1") && m.contains("dec_deg"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,abc,3,4\n",
            "b.csv",
        ));
        assert!(
            m.contains("b.csv:2") && m.contains("'y_px'") && m.contains("abc"),
            "{m}"
        );
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,2,3,NaN\n",
            "c.csv",
        ));
        assert!(m.contains("c.csv:2") && m.contains("dec_deg"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,2,400,4\n",
            "d.csv",
        ));
        assert!(
            m.contains("d.csv:2") && m.contains("ra_deg") && m.contains("360"),
            "{m}"
        );
        let m = msg(parse_obs(b"", "e.csv"));
        assert!(m.contains("e.csv") && m.contains("empty"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,\xff,3,4\n",
            "f.csv",
        ));
        assert!(m.contains("f.csv:2") && m.contains("UTF-8"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,2\n",
            "g.csv",
        ));
        assert!(
            m.contains("g.csv:2") && m.contains("expected 5 fields"),
            "{m}"
        );
    }

    #[test]
    fn camera_file_free_list_and_site() {
        let base = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\n";
        let c = parse_camera(
            &format!(
                "{base}free = [\"f\", \"k1\", \"x0_px\"]\nsite_lat_deg = 40\nsite_lon_deg = -105\n"
            ),
            "c.toml",
        )
        .unwrap();
        assert_eq!(c.free, Some(vec![Param::F, Param::K1, Param::X0]));
        assert_eq!(c.site_deg, Some((40.0, -105.0)));
        let m = parse_camera(&format!("{base}\nfree = [\"f\", \"q9\"]\n"), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("c.toml:7") && m.contains("free") && m.contains("q9"),
            "{m}"
        );
        let m = parse_camera(
            &format!("model = \"pinhole\"\n{base}free = [\"k1\"]\n"),
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(m.contains("no parameter k1"), "{m}");
        let m = parse_camera(
            &format!("{base}site_lat_deg = 95\nsite_lon_deg = 0\n"),
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(m.contains("c.toml:6") && m.contains("site_lat_deg"), "{m}");
        let m = parse_camera(&format!("{base}site_lat_deg = 45\n"), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(m.contains("site_lon_deg"), "{m}");
    }

    #[test]
    fn camera_file() {
        let t = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nk1 = -4e-9\nnoise_px = 0.1\nk_1 = 3\n";
        let c = parse_camera(t, "cam.toml");
        let c = c.unwrap_or_else(|_| CameraFile {
            camera: Camera::new(1.0, 1.0, 1.0, 0.0, 0.0, Model::Pinhole),
            noise_px: None,
            pixel_pitch_um: None,
            t_ref_c: None,
            free: None,
            site_deg: None,
            effects: None,
            unknown_keys: Vec::new(),
        });
        assert_eq!(c.camera.model, Model::Radial3);
        assert_eq!(c.camera.get(Param::K1), -4e-9);
        assert_eq!(c.noise_px, Some(0.1));
        assert_eq!(c.unknown_keys, vec!["k_1".to_string()]);
        let e = parse_camera(
            "width = 1\nheight = 1\nf_px = \"x\"\nx0_px = 0\ny0_px = 0\n",
            "c.toml",
        );
        assert!(
            matches!(&e, Err(Error::Input { line: 3, field, .. }) if field == "f_px"),
            "{e:?}"
        );
        let e = parse_camera(
            "width = 1\nheight = 1\nf_px = 1\nx0_px = 0\ny0_px = 0\nmodel = \"fisheye\"\n",
            "c.toml",
        );
        assert!(
            matches!(&e, Err(Error::Input { line: 6, field, .. }) if field == "model"),
            "{e:?}"
        );
        let e = parse_camera("width = 1\nheight = 1\nx0_px = 0\ny0_px = 0\n", "c.toml");
        assert!(
            matches!(&e, Err(Error::Input { field, .. }) if field == "f_px"),
            "{e:?}"
        );
    }
}

/// Fuzzing of the readers with random and mutated inputs (a fixed number of cases, so it runs
/// in CI): they return a value or an `Error::Input` naming the file, never panic.
#[cfg(test)]
mod fuzz {
    use super::camera::*;
    use super::obs::*;
    use super::*;
    use crate::{Camera, Model, Vec2};
    use proptest::prelude::*;

    const OBS: &str = "# c\nframe,star,x_px,y_px,ra_deg,dec_deg,mag,temp_c,time_s\n0,1,100.5,200.25,10.5,20.25,5.1,-10,0\n0,2,300,400,11,21,6,-10,0\n1,3,500,600,12,22,4.5,5,60\n";
    const CAM: &str = "model = \"brown\"\nwidth = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nk1 = 1e-9\nnoise_px = 0.05\nfree = [\"f_px\", \"k1\"]\n";

    const CAM_RICH: &str = "# head 2, lab values\nname = \"head 2\"  # the flight spare\nmodel = \"brown\"\n\"width\" = 1024\nheight = 1024\nfocal_mm = 43.3\npixel_pitch_um = 15\nf_px = 2886.5 # fitted\nx0_px = 512\ny0_px = 512\nk1 = 1e-9\np1 = 1e-7\nt_ref_c = -40\nfree = [\"f_px\", \"k1\"]\n\n[site]\nlat_deg = 40.0\nlon_deg = 116.3\n\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\n\n[effects.detector_tilt]\ntau_x = 0.001 # 1-sigma 1e-4\ntau_y = 0\n";

    fn mutate(base: &[u8], edits: &[(usize, u8)], cut: usize) -> Vec<u8> {
        let mut v = base.to_vec();
        for &(i, b) in edits {
            if !v.is_empty() {
                let k = i % v.len();
                v[k] = b;
            }
        }
        v.truncate(cut.min(v.len()));
        v
    }

    fn named(e: &Error) -> bool {
        matches!(e, Error::Input { file, .. } if file == "fuzz")
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn obs_reader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            if let Err(e) = parse_obs(&bytes, "fuzz") { prop_assert!(named(&e), "{e:?}"); }
        }

        #[test]
        fn mutated_obs_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8), cut in 0usize..400) {
            let b = mutate(OBS.as_bytes(), &edits, cut);
            match parse_obs(&b, "fuzz") {
                Ok(o) => {
                    let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
                    let _ = o.check_against(&cam, "fuzz");
                    let _ = o.check_scale(&cam, "fuzz");
                    let _ = o.dataset();
                }
                Err(e) => prop_assert!(named(&e), "{e:?}"),
            }
        }

        #[test]
        fn mutated_camera_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8), cut in 0usize..300) {
            let b = mutate(CAM.as_bytes(), &edits, cut);
            if let Ok(t) = std::str::from_utf8(&b) {
                if let Err(e) = parse_camera(t, "fuzz") { prop_assert!(named(&e), "{e:?}"); }
            }
        }

        /// The camera writer: any camera text that reads, written with new values, reads back
        /// as the new camera with everything else as it was, in place (never afresh); written
        /// with its own camera it reads back the same.
        #[test]
        fn camera_write_round_trip(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in 0usize..600, scale in -1e-4..1e-4f64) {
            let b = mutate(CAM_RICH.as_bytes(), &edits, cut);
            let Ok(text) = std::str::from_utf8(&b) else { return Ok(()) };
            let Ok(f) = parse_camera(text, "fuzz") else { return Ok(()) };
            let same = parse_camera(&update_camera_text(text, &f.camera, &[]), "fuzz");
            prop_assert_eq!(same.as_ref().ok(), Some(&f), "{}", text);
            let mut c = f.camera;
            for p in Param::ALL.into_iter().filter(|p| f.camera.has_param(*p)) {
                c.set(p, c.get(p) * (1.0 + scale));
            }
            if parse_camera(&camera_to_toml(&c, None), "").is_err() {
                return Ok(());
            }
            let out = update_camera_text(text, &c, &[("noise_px", "0.07".into())]);
            prop_assert!(!out.starts_with("# written afresh"), "{}", out);
            let g = parse_camera(&out, "fuzz");
            prop_assert!(g.as_ref().is_ok_and(|g| same_camera(&g.camera, &c)), "{:?}\n{}", g, out);
            let g = g.unwrap();
            prop_assert_eq!(g.noise_px, Some(0.07));
            prop_assert_eq!(
                (&g.free, g.site_deg, &g.effects, g.pixel_pitch_um, g.t_ref_c, &g.unknown_keys),
                (&f.free, f.site_deg, &f.effects, f.pixel_pitch_um, f.t_ref_c, &f.unknown_keys)
            );
        }

        /// The model inverses: any finite parameters and pixel give a value or an error, and a
        /// value maps back.
        #[test]
        fn model_inverses_never_panic(
            model in 0usize..3, k1 in -1e-7..1e-7f64, k2 in -1e-13..1e-13f64, p1 in -1e-6..1e-6f64,
            s1 in -1e-6..1e-6f64, x in -2000.0..3000.0f64, y in -2000.0..3000.0f64,
        ) {
            let m = [Model::Pinhole, Model::Radial3, Model::Brown][model];
            let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, m)
                .with(Param::K1, k1).with(Param::K2, k2).with(Param::P1, p1).with(Param::S1, s1);
            if let Ok(v) = cam.pixel_to_vector(&Vec2::new(x, y)) {
                if let Ok(px) = cam.vector_to_pixel(&v) {
                    prop_assert!((px - Vec2::new(x, y)).norm() < 1e-6 * (1.0 + x.abs() + y.abs()));
                }
            }
        }
    }
}
