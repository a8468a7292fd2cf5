//! Seed 000 (Sun, Xiao, Geng): the thermal lens, the angle model and (later) the EKF scenario.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use starcal_core::io::load_lens;
use std::path::Path;

fn lens(name: &str) -> starcal_core::optics::Lens {
    load_lens(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data/lens")
            .join(name),
    )
    .unwrap()
}

#[test]
fn published_double_gauss_is_paraxially_focused() {
    // The Zemax sample was designed with its detector at the paraxial focus: our indices (Sellmeier
    // in air at 20 C) and paraxial trace must put the focus at the published last thickness.
    let l = lens("double_gauss_28.toml");
    let t = l.at(20.0);
    assert!(
        (t.paraxial_bfl() - 61.487536).abs() < 1e-3,
        "{}",
        t.paraxial_bfl()
    );
    assert!(
        (t.paraxial_efl() - 100.0).abs() < 0.05,
        "{}",
        t.paraxial_efl()
    );
    assert!((t.paraxial_efl() - t.abcd_efl()).abs() < 1e-9);
}

#[test]
fn seed000_lens_is_45mm_at_0c_and_barrel() {
    let l = lens("sxg_double_gauss_45.toml");
    let t0 = l.at(0.0);
    assert!((t0.paraxial_efl() - 45.0).abs() < 1e-9);
    assert!((t0.abcd_efl() - 45.0).abs() < 1e-9);
    // detector at the paraxial focus at the design temperature
    let last = t0.z.last().copied().unwrap();
    assert!((t0.z_image - last - t0.paraxial_bfl()).abs() < 1e-9);
    // small field: the real chief ray agrees with the paraxial focal length
    let a = 1e-4f64;
    let cr = t0.chief_ray(a).unwrap();
    assert!((cr.h_mm / a.tan() - 45.0).abs() < 1e-4);
    // across the 25 deg field the image is compressed (alpha > beta) and monotonic
    let mut prev = 0.0;
    for deg in [2.0f64, 4.0, 6.0, 8.0, 10.0, 12.5] {
        let cr = t0.chief_ray(deg.to_radians()).unwrap();
        let beta = l.beta(cr.h_mm);
        assert!(cr.h_mm > prev);
        assert!(deg.to_radians() > beta);
        prev = cr.h_mm;
    }
    // cooling changes the image scale: at 9 deg tens of arc-seconds between 0 and -50 C
    let h0 = t0.chief_ray(9f64.to_radians()).unwrap().h_mm;
    let h50 = l.at(-50.0).chief_ray(9f64.to_radians()).unwrap().h_mm;
    let dbeta_arcsec = (l.beta(h0) - l.beta(h50)).abs() * 206264.806;
    assert!(dbeta_arcsec > 5.0, "{dbeta_arcsec}");
}

#[test]
fn angle_model_fit_and_the_cost_of_ignoring_temperature() {
    let l = lens("sxg_double_gauss_45.toml");
    let s = starcal_cli::repro000::angle_study(&l, 60, 2000).unwrap();
    // sec. 3: the model cuts the RMSE of alpha - beta by more than an order of magnitude
    // (paper: 0.028 -> 0.0015 deg); ours: 0.091 -> 0.0012 deg
    assert!(
        s.rmse_after_deg < 0.02 * s.rmse_before_deg,
        "{} {}",
        s.rmse_before_deg,
        s.rmse_after_deg
    );
    assert!(s.rmse_after_deg < 0.0015);
    // Fig. 7: ignoring temperature costs more than 1" of attitude 20 C or more from the design point
    for r in &s.rows {
        if r.t_c <= -20.0 {
            assert!(r.att_no_thermal > 1.0, "{}: {}", r.t_c, r.att_no_thermal);
            assert!(r.att_thermal < r.att_no_thermal);
            assert!(
                r.att_brown > 1.0,
                "the conventional model at 0 C degrades alike"
            );
        }
        if r.t_c == 0.0 {
            assert!(r.att_no_thermal < 1.0 && r.att_brown < 0.1);
        }
    }
}
