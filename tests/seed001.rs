//! Seed 001 (Yuan & Zhang 2017) reproduced: ZY-3 Table 1-2 and the simulation study.
//! The same numbers are printed by `starcal-repro zy3|tables|fig2`.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

use starcal_core::Param;
use starcal_repro::repro::{fig2_compute, tables_compute, zy3_compute, FIG2_PARAMS, ZY3_PAPER};

#[test]
fn zy3_before_and_after_match_the_paper() {
    let z = zy3_compute(None).unwrap();
    // "before" 12.246" needs f = 43.3 mm / 15 um = 2886.667 px and eq. 19 over i < j.
    let (f, b) = z.before[1];
    assert!((f - 2886.6667).abs() < 1e-3);
    assert!(
        (b.delta_r_eq19_arcsec - 12.246).abs() < 0.01,
        "{}",
        b.delta_r_eq19_arcsec
    );
    // with the 2886.5 px of the text it is half an arc-second lower
    assert!((z.before[0].1.delta_r_eq19_arcsec - 12.246).abs() > 0.3);
    // the double sum over all ordered (i, j) would be sqrt(2) larger: not the paper's reading
    assert!((b.delta_r_eq19_arcsec * 2f64.sqrt() - 12.246).abs() > 4.0);
    // after: 2.376" in the paper
    assert!(
        (z.after.delta_r_eq19_arcsec - 2.376).abs() < 0.05,
        "{}",
        z.after.delta_r_eq19_arcsec
    );
    assert!(
        (z.after.max_abs_x_px - 0.257).abs() < 0.02,
        "{}",
        z.after.max_abs_x_px
    );
    assert!(
        (z.after.max_abs_y_px - 0.151).abs() < 0.03,
        "{}",
        z.after.max_abs_y_px
    );
    assert!(z.fit.converged && z.fit.iterations <= 10);
    // Table 2: every parameter within one standard error of the paper's value
    for (name, paper) in ZY3_PAPER {
        let p = Param::from_name(name).unwrap();
        let i = z.fit.free.iter().position(|q| *q == p).unwrap();
        let err = z.fit.camera.get(p) - paper;
        assert!(
            err.abs() < z.fit.sigma[i],
            "{name}: {} vs {paper} (sigma {})",
            z.fit.camera.get(p),
            z.fit.sigma[i]
        );
    }
    // The Euler comparator reaches the same minimum from the QUEST start.
    assert!((z.after_euler.delta_r_eq19_arcsec - z.after.delta_r_eq19_arcsec).abs() < 1e-3);
}

#[test]
fn tables_3_4_5_with_200_trials() {
    let t = tables_compute(200, 2017).unwrap();
    let n = t.trials.len() as f64;
    let mean =
        |f: &dyn Fn(&starcal_repro::repro::Trial) -> f64| t.trials.iter().map(f).sum::<f64>() / n;
    // Table 4 (noise-free reading): 0.483", 0.019 px, 0.016 px in the paper
    let dr = mean(&|tr| tr.rod_m.clean.delta_r_eq19_arcsec);
    let mx = mean(&|tr| tr.rod_m.clean.mean_abs_x_px);
    let my = mean(&|tr| tr.rod_m.clean.mean_abs_y_px);
    assert!((dr - 0.483).abs() < 0.1, "{dr}");
    assert!((mx - 0.019).abs() < 0.004, "{mx}");
    assert!((my - 0.016).abs() < 0.006, "{my}");
    // against the noisy positions the statistics are dominated by the 0.05 px noise
    let dro = mean(&|tr| tr.rod_m.observed.delta_r_eq19_arcsec);
    assert!(dro > 1.5 * dr);
    // Table 3: unbiased estimates
    let truth = starcal_repro::repro::table3_truth();
    for p in [Param::F, Param::X0, Param::Y0, Param::K1, Param::K2] {
        let m = mean(&|tr| tr.rod.camera.get(p));
        let sd = (t
            .trials
            .iter()
            .map(|tr| (tr.rod.camera.get(p) - m).powi(2))
            .sum::<f64>()
            / (n - 1.0))
            .sqrt();
        assert!(
            (m - truth.get(p)).abs() < 4.0 * sd / n.sqrt(),
            "{p:?}: mean {m} truth {}",
            truth.get(p)
        );
    }
    let it = mean(&|tr| tr.rod.iterations as f64);
    assert!(it <= 6.0, "{it}");
    // Table 5: applied to other fields it is worse than on its own field (the paper's observation)
    let applied: Vec<f64> = t
        .trials
        .iter()
        .flat_map(|tr| tr.applied.iter().map(|m| m.clean.delta_r_eq19_arcsec))
        .collect();
    let am = applied.iter().sum::<f64>() / applied.len() as f64;
    assert!(am > dr, "{am} {dr}");
}

#[test]
fn fig2_sweep_follows_the_cramer_rao_bound() {
    let rows = fig2_compute(40, 0.25, 99).unwrap();
    assert_eq!(rows.len(), 5);
    assert!(
        rows[0].dr_clean < 1e-3,
        "noise-free calibration is exact: {}",
        rows[0].dr_clean
    );
    for w in rows.windows(2) {
        assert!(w[1].dr_clean > w[0].dr_clean);
    }
    // at small noise the empirical spread sits at the bound (efficient estimator)
    let r = &rows[1];
    for (i, p) in FIG2_PARAMS.iter().enumerate() {
        let ratio = r.rmse[i] / r.crb[i];
        assert!(
            (0.6..1.6).contains(&ratio),
            "{p:?}: rmse {} crb {}",
            r.rmse[i],
            r.crb[i]
        );
    }
}

#[test]
fn rodrigues_needs_no_initial_values_euler_does() {
    // seed 001 sec. 4.2: the traditional (Euler) model needs accurate initial values, the
    // Rodrigues model converges "even when the initial deviation is large".
    let rows = starcal_repro::repro::start_compute(30, 5, &[0.0, 45.0, 135.0]).unwrap();
    let get = |a: f64, m: &str| {
        rows.iter()
            .find(|r| r.start_error_deg == a && r.method == m)
            .unwrap()
            .success
    };
    for m in ["rodrigues/gn", "rodrigues/lm", "euler/gn", "euler/lm"] {
        assert_eq!(get(0.0, m), 1.0, "{m} from the QUEST start");
    }
    assert!(get(45.0, "rodrigues/gn") >= 0.95 && get(135.0, "rodrigues/gn") >= 0.9);
    assert!(get(45.0, "euler/gn") < 0.5, "{}", get(45.0, "euler/gn"));
}
