//! Seed 000 (Sun, Xiao, Geng): the thermal lens, the angle model and (later) the EKF scenario.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

use starcal_core::io::load_lens;
#[path = "support/scratch.rs"]
mod scratch;
use scratch::Scratch;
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
    let s = starcal_repro::repro000::angle_study(&l, 60, 2000).unwrap();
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

#[test]
fn geo_scenario_ekf_converges() {
    use starcal::filter::{attitude_errors, run_ekf};
    use starcal::scenario::{geo_scenario, GeoOptions};
    use starcal_core::ekf::EkfConfig;
    let l = lens("sxg_double_gauss_45.toml");
    // every 4th frame (2 s) keeps the test quick; the CLI default is every 0.5 s
    let o = GeoOptions {
        stride: 4,
        noise_px: 0.02,
        ..GeoOptions::default()
    };
    let geo = geo_scenario(&l, &o).unwrap();
    assert_eq!(geo.frames.len(), 721);
    assert!(geo.frames.iter().all(|f| f.stars.len() == 3));
    assert_eq!(geo.frames.last().unwrap().temp_c, -50.0);
    // observations as the CLI reads them from obs.csv
    let obs = geo.observations().unwrap();
    let f_px = geo.camera.fx();
    let cfg = EkfConfig {
        centroid_sigma_rad: o.noise_px / f_px,
        ..EkfConfig::default()
    };
    let run = run_ekf(&geo.camera, &obs, &cfg, None).unwrap();
    // the ground (0 C) model is ~20" off in interstar angles over the sweep; the filter fixes it
    assert!(run.interstar_before > 10.0, "{}", run.interstar_before);
    assert!(
        run.interstar_after < 0.2 * run.interstar_before,
        "{}",
        run.interstar_after
    );
    // consistency: mean NIS per pair near 1
    let nis: f64 = run.frames.iter().map(|f| f.report.nis).sum();
    let pairs: usize = run.frames.iter().map(|f| f.report.pairs_used).sum();
    let m = nis / pairs as f64;
    assert!(m > 0.7 && m < 1.5, "{m}");
    let truth: Vec<_> = geo.frames.iter().map(|f| f.q).collect();
    let e = attitude_errors(&run, &truth).unwrap();
    // cross-boresight axes near the 3-star noise floor (0.02 px = 1.4" per star)
    assert!(e[2] < 2.5 && e[3] < 3.0, "{e:?}");
}

#[test]
fn geo_reproduction_is_consistent_on_model_data() {
    let scr = Scratch::new("seed000-geo_reproduction_is_consistent_on_model_data");
    use starcal::scenario::GeoOptions;
    use starcal_repro::repro000::reproduce_geo;
    let l = lens("sxg_double_gauss_45.toml");
    let dir = scr.path().join("geo");
    let o = GeoOptions {
        stride: 8,
        ..GeoOptions::default()
    };
    let v = reproduce_geo(&l, &dir, &o, 0.0, true).unwrap();
    // data generated through the angle model itself: the filter must be consistent
    let nees = v["model"]["nees_mean"].as_f64().unwrap();
    let nis = v["model"]["nis_mean_per_pair"].as_f64().unwrap();
    assert!(nees > 3.0 && nees < 14.0, "NEES {nees} (7 expected)");
    assert!(nis > 0.8 && nis < 1.25, "NIS {nis}");
    // lens data: the model cannot represent the lens exactly, NEES is far above 7
    assert!(v["lens"]["nees_mean"].as_f64().unwrap() > 50.0);
    for f in [
        "fig5_lens.png",
        "fig6_lens.png",
        "fig7.png",
        "coefficients_model.png",
        "ekf_lens.csv",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
}

#[test]
fn dense_frames_stay_consistent_with_inflated_r() {
    let scr = Scratch::new("seed000-dense_frames_stay_consistent_with_inflated_r");
    use starcal::scenario::GeoOptions;
    use starcal_repro::repro000::reproduce_geo;
    let l = lens("sxg_double_gauss_45.toml");
    let dir = scr.path().join("geo10");
    let o = GeoOptions {
        stride: 8,
        stars: 10,
        ..GeoOptions::default()
    };
    let v = reproduce_geo(&l, &dir, &o, 0.0, true).unwrap();
    let nees = v["model"]["nees_mean"].as_f64().unwrap();
    assert!(nees > 3.5 && nees < 12.0, "NEES {nees}");
    // NIS per pair: (2n - 3) / M = 17 / 45 for ten stars
    let nis = v["model"]["nis_mean_per_pair"].as_f64().unwrap();
    assert!((nis - 17.0 / 45.0).abs() < 0.08, "{nis}");
}
