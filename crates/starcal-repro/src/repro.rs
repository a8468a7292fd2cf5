//! Reproductions of seed 001 (Yuan & Zhang 2017): the ZY-3 calibration (Tables 1-2), the
//! simulation study (Tables 3-5) and the noise sweep of Fig. 2.
//!
//! Readings of the paper that these functions check (see the README's validation section):
//! - eq. 19's double sum runs over pairs `i < j` (both readings are printed);
//! - the 12.246" "before" figure uses `f = 43.3 mm / 15 µm = 2886.667 px`, not the 2886.5 px of the
//!   text (both are printed);
//! - the simulation tables report metrics taken against the *noise-free* star positions (both
//!   noise-free and observed are printed).

use serde_json::{json, Value};
use starcal::files::write_file;
use starcal::json::{metrics_json, params_json, pretty};
use starcal_core::calib::{self, CalibOptions, CalibResult, Formulation, Metrics};
use starcal_core::catalog::Catalog;
use starcal_core::io;
use starcal_core::sim::{random_frame, Rng, SimOptions, SimStar};
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, Vec2, Vec3, ARCSEC_PER_RAD};
use std::fmt::Write as _;
use std::path::Path;

const ZY3_OBS: &str = include_str!("../../../data/zy3/obs.csv");

/// Paper values, Table 2 and sec. 4.1.
pub const ZY3_PAPER: [(&str, f64); 6] = [
    ("k1", -4.656e-09),
    ("k2", -1.444e-14),
    ("k3", 3.546e-20),
    ("x0_px", 526.437),
    ("y0_px", 512.662),
    ("f_px", 2887.444),
];

/// ZY-3 nominal camera with focal length `f`.
pub fn zy3_camera(f: f64) -> Camera {
    Camera::new(1024.0, 1024.0, f, 512.0, 512.0, Model::Radial3)
}

/// Everything `starcal-repro zy3` computes.
pub struct Zy3 {
    /// Calibration from f = 2886.5 (text).
    pub fit: CalibResult,
    /// Same with the Euler formulation.
    pub fit_euler: CalibResult,
    /// Before metrics with f = 2886.5 and f = 2886.667.
    pub before: [(f64, Metrics); 2],
    /// After metrics.
    pub after: Metrics,
    /// After metrics of the Euler fit.
    pub after_euler: Metrics,
}

/// Runs the ZY-3 reproduction on `obs` (default: the bundled Table 1).
pub fn zy3_compute(obs: Option<&Path>) -> Result<Zy3, Error> {
    let o = match obs {
        Some(p) => io::read_obs(p)?,
        None => io::parse_obs(ZY3_OBS.as_bytes(), "data/zy3/obs.csv")?,
    };
    let frames = o.frames();
    let mut before = [(0.0, Metrics::default()); 2];
    for (i, f) in [2886.5, 43.3e-3 / 15e-6].into_iter().enumerate() {
        let cam = zy3_camera(f);
        let att = calib::calibrate(&cam, &frames, &CalibOptions::attitude_only())?;
        before[i] = (f, calib::metrics(&cam, &frames, &att.attitudes, None)?);
    }
    let nominal = zy3_camera(2886.5);
    let fit = calib::calibrate(&nominal, &frames, &CalibOptions::all_free(&nominal))?;
    let after = calib::metrics(&fit.camera, &frames, &fit.attitudes, None)?;
    let mut oe = CalibOptions::all_free(&nominal);
    oe.formulation = Formulation::Euler;
    let fit_euler = calib::calibrate(&nominal, &frames, &oe)?;
    let after_euler = calib::metrics(&fit_euler.camera, &frames, &fit_euler.attitudes, None)?;
    Ok(Zy3 {
        fit,
        fit_euler,
        before,
        after,
        after_euler,
    })
}

/// `starcal-repro zy3`.
pub fn zy3(obs: Option<&Path>, as_json: bool) -> Result<(), Error> {
    let z = zy3_compute(obs)?;
    let sqrt2 = std::f64::consts::SQRT_2;
    if as_json {
        let v = json!({
            "paper": { "params": ZY3_PAPER.iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
                       "delta_r_before_arcsec": 12.246, "delta_r_after_arcsec": 2.376,
                       "max_abs_x_px": 0.257, "max_abs_y_px": 0.151 },
            "params": params_json(&z.fit.camera),
            "sigma": z.fit.free.iter().zip(&z.fit.sigma).map(|(p, s)| (p.name().to_string(), json!(s))).collect::<serde_json::Map<_, _>>(),
            "before": z.before.iter().map(|(f, m)| json!({"f_px": f, "metrics": metrics_json(m),
                        "delta_r_eq19_double_sum_arcsec": m.delta_r_eq19_arcsec * sqrt2})).collect::<Vec<_>>(),
            "after": metrics_json(&z.after),
            "after_eq19_double_sum_arcsec": z.after.delta_r_eq19_arcsec * sqrt2,
            "euler": { "params": params_json(&z.fit_euler.camera), "after": metrics_json(&z.after_euler),
                       "iterations": z.fit_euler.iterations, "converged": z.fit_euler.converged },
            "iterations": z.fit.iterations,
            "converged": z.fit.converged,
            "noise_px_estimate": z.fit.noise_px_estimate(),
        });
        outln!("{}", pretty(&v));
        return Ok(());
    }
    let mut t = String::new();
    let _ = writeln!(t, "ZY-3 star sensor, 15 stars of one frame (seed 001 Table 1), model radial3, Rodrigues + LM\n");
    let _ = writeln!(t, "{:<44} {:>14} {:>14}", "quantity", "paper", "starcal");
    for (name, pv) in ZY3_PAPER {
        let p = Param::from_name(name).unwrap_or(Param::F);
        let s = z.fit.sigma_of(p).unwrap_or(0.0);
        let _ = writeln!(
            t,
            "{:<44} {:>14.6e} {:>14.6e}  (± {:.2e})",
            name,
            pv,
            z.fit.camera.get(p),
            s
        );
    }
    let (f0, b0) = z.before[0];
    let (f1, b1) = z.before[1];
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        format!("before, eq. 19 i<j, f = {f1:.3} px (\")"),
        "12.246",
        b1.delta_r_eq19_arcsec
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        format!("before, eq. 19 i<j, f = {f0:.1} px (\")"),
        "",
        b0.delta_r_eq19_arcsec
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        format!("before, eq. 19 all i,j, f = {f1:.3} px (\")"),
        "",
        b1.delta_r_eq19_arcsec * sqrt2
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "after, eq. 19 i<j (\")", "2.376", z.after.delta_r_eq19_arcsec
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "after, eq. 19 all i,j (\")",
        "",
        z.after.delta_r_eq19_arcsec * sqrt2
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        format!("before, RMS over pairs, f = {f1:.3} px (\")"),
        "",
        b1.delta_r_arcsec
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "after, RMS over pairs (\")", "", z.after.delta_r_arcsec
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "after, max |dx| (px)", "0.257", z.after.max_abs_x_px
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "after, max |dy| (px)", "0.151", z.after.max_abs_y_px
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "after, mean |dx|, |dy| (px)", "", z.after.mean_abs_x_px
    );
    let _ = writeln!(t, "{:<44} {:>14} {:>14.3}", "", "", z.after.mean_abs_y_px);
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14.3}",
        "centroid noise estimate (px)",
        "",
        z.fit.noise_px_estimate()
    );
    let _ = writeln!(
        t,
        "{:<44} {:>14} {:>14}",
        "iterations (converged)",
        "",
        format!("{} ({})", z.fit.iterations, z.fit.converged)
    );
    let _ = writeln!(
        t,
        "\nEuler-angle comparator: after eq. 19 {:.3}\", max |dx| {:.3} px, max |dy| {:.3} px, f {:.3} px, {} iterations",
        z.after_euler.delta_r_eq19_arcsec,
        z.after_euler.max_abs_x_px,
        z.after_euler.max_abs_y_px,
        z.fit_euler.camera.fx(),
        z.fit_euler.iterations
    );
    out!("{t}");
    Ok(())
}

/// Paper truth of Table 3.
pub fn table3_truth() -> Camera {
    zy3_camera(2886.5)
        .with(Param::K1, 3e-8)
        .with(Param::K2, 1e-13)
        .with(Param::K3, 1e-20)
}

/// A simulated field: true attitude and stars.
pub struct Field {
    /// True attitude.
    pub q: Quaternion,
    /// Stars (true and observed pixels).
    pub stars: Vec<SimStar>,
}

/// Simulation settings of seed 001 sec. 4.2.
pub fn sim_options(noise_px: f64) -> SimOptions {
    SimOptions {
        mag_limit: 7.0,
        noise_px,
        max_stars: Some(18),
        epoch: 2000.0,
        margin_px: 2.0,
    }
}

use starcal_core::sim::to_frame as frame_of;

/// Metrics of one trial: against the noise-free positions and against the observed ones.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrialMetrics {
    /// Against noise-free positions (the paper's reading).
    pub clean: Metrics,
    /// Against the observed (noisy) positions.
    pub observed: Metrics,
}

/// Evaluates `camera` on a field: attitude fitted on the observed stars, metrics both ways.
pub fn evaluate(
    camera: &Camera,
    attitude: Quaternion,
    stars: &[SimStar],
) -> Result<TrialMetrics, Error> {
    let obs = frame_of(stars, true);
    let clean = frame_of(stars, false);
    Ok(TrialMetrics {
        clean: calib::metrics(camera, &[clean], &[attitude], None)?,
        observed: calib::metrics(camera, &[obs], &[attitude], None)?,
    })
}

/// One calibration trial of Tables 3-4.
pub struct Trial {
    /// Rodrigues result.
    pub rod: CalibResult,
    /// Euler result.
    pub euler: CalibResult,
    /// Metrics of the Rodrigues fit on its own field.
    pub rod_m: TrialMetrics,
    /// Metrics of the Euler fit on its own field.
    pub euler_m: TrialMetrics,
    /// Table 5: the Rodrigues calibration applied to 10 other fields.
    pub applied: Vec<TrialMetrics>,
}

/// Runs trial `k` of the Tables 3-5 campaign.
pub fn table_trial(
    cat: &Catalog,
    seed: u64,
    k: u64,
    noise: f64,
    other_fields: usize,
) -> Result<Trial, Error> {
    let truth = table3_truth();
    let nominal = zy3_camera(2886.5);
    let opts = sim_options(noise);
    let mut rng = Rng::for_trial(seed, k);
    let (_, stars) = random_frame(&truth, cat, &opts, 18, &mut rng)?;
    let fr = [frame_of(&stars, true)];
    let rod = calib::calibrate(&nominal, &fr, &CalibOptions::all_free(&nominal))?;
    let mut oe = CalibOptions::all_free(&nominal);
    oe.formulation = Formulation::Euler;
    let euler = calib::calibrate(&nominal, &fr, &oe)?;
    let rod_m = evaluate(&rod.camera, rod.attitudes[0], &stars)?;
    let euler_m = evaluate(&euler.camera, euler.attitudes[0], &stars)?;
    let mut applied = Vec::with_capacity(other_fields);
    for _ in 0..other_fields {
        let (_, st) = random_frame(&truth, cat, &opts, 18, &mut rng)?;
        let att = calib::calibrate(
            &rod.camera,
            &[frame_of(&st, true)],
            &CalibOptions::attitude_only(),
        )?;
        applied.push(evaluate(&rod.camera, att.attitudes[0], &st)?);
    }
    Ok(Trial {
        rod,
        euler,
        rod_m,
        euler_m,
        applied,
    })
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let s = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    (m, s)
}

/// Aggregated Tables 3-5.
pub struct Tables {
    /// All trials.
    pub trials: Vec<Trial>,
}

/// Runs the Tables 3-5 campaign.
pub fn tables_compute(trials: usize, seed: u64) -> Result<Tables, Error> {
    let cat = Catalog::bundled()?.brighter_than(7.0);
    let mut out = Vec::with_capacity(trials);
    for k in 0..trials {
        out.push(table_trial(&cat, seed, k as u64, 0.05, 10)?);
    }
    Ok(Tables { trials: out })
}

/// `starcal-repro tables`.
pub fn tables(trials: usize, seed: u64, as_json: bool) -> Result<(), Error> {
    let t = tables_compute(trials, seed)?;
    let params = [
        Param::K1,
        Param::K2,
        Param::K3,
        Param::X0,
        Param::Y0,
        Param::F,
    ];
    let truth = table3_truth();
    let col = |f: &dyn Fn(&Trial) -> f64| -> (f64, f64) {
        mean_std(&t.trials.iter().map(f).collect::<Vec<_>>())
    };
    type Pick = fn(&TrialMetrics) -> f64;
    let metrics: [(&str, Pick); 6] = [
        ("delta_r_eq19_clean_arcsec", |m| m.clean.delta_r_eq19_arcsec),
        ("mean_abs_x_clean_px", |m| m.clean.mean_abs_x_px),
        ("mean_abs_y_clean_px", |m| m.clean.mean_abs_y_px),
        ("delta_r_eq19_observed_arcsec", |m| {
            m.observed.delta_r_eq19_arcsec
        }),
        ("mean_abs_x_observed_px", |m| m.observed.mean_abs_x_px),
        ("mean_abs_y_observed_px", |m| m.observed.mean_abs_y_px),
    ];
    let paper4 = [
        ("rodrigues", [0.483, 0.019, 0.016]),
        ("euler", [0.573, 0.025, 0.021]),
    ];
    if as_json {
        let mut v = serde_json::Map::new();
        for (name, rod) in [("rodrigues", true), ("euler", false)] {
            let mut m = serde_json::Map::new();
            for p in params {
                let (a, s) = col(&|tr: &Trial| {
                    if rod {
                        tr.rod.camera.get(p)
                    } else {
                        tr.euler.camera.get(p)
                    }
                });
                m.insert(
                    p.name().into(),
                    json!({"mean": a, "std": s, "truth": truth.get(p)}),
                );
            }
            let (it, _) = col(&|tr: &Trial| {
                (if rod {
                    tr.rod.iterations
                } else {
                    tr.euler.iterations
                }) as f64
            });
            m.insert("iterations_mean".into(), json!(it));
            for (mn, f) in metrics {
                let (a, s) = col(&|tr: &Trial| f(if rod { &tr.rod_m } else { &tr.euler_m }));
                m.insert(mn.into(), json!({"mean": a, "std": s}));
            }
            v.insert(name.into(), Value::Object(m));
        }
        let mut t5 = serde_json::Map::new();
        for (mn, f) in metrics {
            let all: Vec<f64> = t
                .trials
                .iter()
                .flat_map(|tr| tr.applied.iter().map(f))
                .collect();
            let (a, s) = mean_std(&all);
            t5.insert(mn.into(), json!({"mean": a, "std": s}));
        }
        v.insert("table5_applied".into(), Value::Object(t5));
        v.insert("trials".into(), json!(t.trials.len()));
        v.insert(
            "paper_table4".into(),
            json!(paper4
                .iter()
                .map(|(n, x)| (n.to_string(), json!(x)))
                .collect::<serde_json::Map<_, _>>()),
        );
        outln!("{}", pretty(&Value::Object(v)));
        return Ok(());
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Seed 001 simulation, {} seeded trials: 18 stars, 0.05 px noise, truth of Table 3\n",
        t.trials.len()
    );
    let _ = writeln!(s, "Table 3 (mean ± std over trials)");
    let _ = writeln!(
        s,
        "{:<8} {:>12} {:>26} {:>26}",
        "param", "truth", "Rodrigues", "Euler"
    );
    for p in params {
        let (a, sa) = col(&|tr: &Trial| tr.rod.camera.get(p));
        let (b, sb) = col(&|tr: &Trial| tr.euler.camera.get(p));
        let _ = writeln!(
            s,
            "{:<8} {:>12.4e} {:>14.4e} ± {:<9.2e} {:>14.4e} ± {:<9.2e}",
            p.name(),
            truth.get(p),
            a,
            sa,
            b,
            sb
        );
    }
    let (ia, _) = col(&|tr: &Trial| tr.rod.iterations as f64);
    let (ib, _) = col(&|tr: &Trial| tr.euler.iterations as f64);
    let _ = writeln!(s, "{:<8} {:>12} {:>26.2} {:>26.2}", "iter", "", ia, ib);
    let _ = writeln!(
        s,
        "\nTable 4 (paper: Rodrigues 0.483\" 0.019 0.016 px; Euler 0.573\" 0.025 0.021 px)"
    );
    let _ = writeln!(s, "{:<32} {:>20} {:>20}", "metric", "Rodrigues", "Euler");
    for (mn, f) in metrics {
        let (a, sa) = col(&|tr: &Trial| f(&tr.rod_m));
        let (b, sb) = col(&|tr: &Trial| f(&tr.euler_m));
        let _ = writeln!(s, "{mn:<32} {a:>10.4} ± {sa:<7.4} {b:>10.4} ± {sb:<7.4}");
    }
    let _ = writeln!(s, "\nTable 5: calibration applied to 10 other fields (all trials; first trial's fields listed)");
    for (mn, f) in metrics {
        let all: Vec<f64> = t
            .trials
            .iter()
            .flat_map(|tr| tr.applied.iter().map(f))
            .collect();
        let (a, sa) = mean_std(&all);
        let _ = writeln!(s, "{mn:<32} {a:>10.4} ± {sa:<7.4}");
    }
    if let Some(first) = t.trials.first() {
        let _ = writeln!(
            s,
            "{:<4} {:>12} {:>12} {:>12}",
            "No.", "dR eq19 (\")", "mean|x| px", "mean|y| px"
        );
        for (i, m) in first.applied.iter().enumerate() {
            let _ = writeln!(
                s,
                "{:<4} {:>12.3} {:>12.3} {:>12.3}",
                i + 1,
                m.clean.delta_r_eq19_arcsec,
                m.clean.mean_abs_x_px,
                m.clean.mean_abs_y_px
            );
        }
    }
    out!("{s}");
    Ok(())
}

/// Cramér-Rao bound (1-sigma at unit pixel noise) of the free camera parameters and attitude for
/// one field: `F = Σ Jᵢᵀ Jᵢ` with `Jᵢ = ∂(x, y)ᵢ / ∂(θ, δφ)`, pixel noise isotropic.
pub fn crb_unit(
    camera: &Camera,
    q: Quaternion,
    stars: &[SimStar],
    free: &[Param],
) -> Result<Vec<f64>, Error> {
    let n = free.len() + 3;
    let mut f = starcal_core::nalgebra::DMatrix::<f64>::zeros(n, n);
    let a = q.to_dcm();
    for s in stars {
        let b = a * s.inertial;
        let j = camera.vector_to_pixel_jac(&b)?;
        // body direction under a small body-frame rotation δφ: S' = S + S × δφ  =>  ∂S/∂δφ = [S×]
        let ds = starcal_core::quat::skew(&b);
        let jatt = j.dpx_ds * ds;
        let mut row = starcal_core::nalgebra::DMatrix::<f64>::zeros(2, n);
        for (k, p) in free.iter().enumerate() {
            row[(0, k)] = j.dpx_dp[(0, p.index())];
            row[(1, k)] = j.dpx_dp[(1, p.index())];
        }
        for c in 0..3 {
            row[(0, free.len() + c)] = jatt[(0, c)];
            row[(1, free.len() + c)] = jatt[(1, c)];
        }
        f += row.transpose() * row;
    }
    let inv = f
        .try_inverse()
        .ok_or(Error::NotPositiveDefinite("Fisher information"))?;
    Ok((0..free.len())
        .map(|i| inv[(i, i)].max(0.0).sqrt())
        .collect())
}

/// `starcal-repro fig2`: noise sweep with empirical spread and Cramér-Rao bound.
pub fn fig2(out: &Path, trials: usize, step: f64, seed: u64) -> Result<(), Error> {
    let rows = fig2_compute(trials, step, seed)?;
    let mut csv = String::from("noise_px,trials,delta_r_eq19_clean_arcsec,delta_r_eq19_observed_arcsec,delta_r_rms_clean_arcsec,mean_abs_x_clean_px,mean_abs_y_clean_px,mean_abs_x_observed_px,mean_abs_y_observed_px");
    for p in FIG2_PARAMS {
        let _ = write!(csv, ",{0}_rmse,{0}_crb", p.name());
    }
    csv.push('\n');
    for r in &rows {
        let _ = write!(
            csv,
            "{:.4},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            r.noise,
            r.trials,
            r.dr_clean,
            r.dr_obs,
            r.dr_rms_clean,
            r.mx_clean,
            r.my_clean,
            r.mx_obs,
            r.my_obs
        );
        for i in 0..FIG2_PARAMS.len() {
            let _ = write!(csv, ",{:.6e},{:.6e}", r.rmse[i], r.crb[i]);
        }
        csv.push('\n');
    }
    let path = out.join("fig2.csv");
    write_file(&path, &csv)?;
    eprintln!("wrote {}", path.display());
    let png = out.join("fig2.png");
    fig2_png(&png, &rows)?;
    eprintln!("wrote {}", png.display());
    outln!("{}", fig2_summary(&rows).trim_end());
    Ok(())
}

/// A few rows of the sweep (the noise levels nearest 0.01, 0.1, 0.2, 0.33, 0.5 and 1 px): the
/// interstar statistic against the noise-free and the observed positions, and for each
/// parameter the empirical RMS error over its Cramér-Rao bound (1: an efficient estimator).
pub fn fig2_summary(rows: &[Fig2Row]) -> String {
    let mut t = format!(
        "Fig. 2 sweep: {} noise levels, {} trials each (the same fields at every level)\n\n{:>9} {:>12} {:>12}",
        rows.len(),
        rows.first().map_or(0, |r| r.trials),
        "noise px",
        "eq19 clean\"",
        "eq19 obs\""
    );
    for p in FIG2_PARAMS {
        let _ = write!(
            t,
            " {:>9}",
            format!("{}/crb", p.name().trim_end_matches("_px"))
        );
    }
    t.push('\n');
    let mut shown: Vec<usize> = Vec::new();
    for want in [0.01, 0.1, 0.2, 0.33, 0.5, 1.0] {
        let Some(i) = (0..rows.len())
            .filter(|&i| rows[i].noise > 0.0)
            .min_by(|&a, &b| {
                (rows[a].noise - want)
                    .abs()
                    .total_cmp(&(rows[b].noise - want).abs())
            })
        else {
            continue;
        };
        if shown.contains(&i) {
            continue;
        }
        shown.push(i);
        let r = &rows[i];
        let _ = write!(
            t,
            "{:>9.2} {:>12.3} {:>12.3}",
            r.noise, r.dr_clean, r.dr_obs
        );
        for k in 0..FIG2_PARAMS.len() {
            let _ = write!(t, " {:>9.2}", r.rmse[k] / r.crb[k]);
        }
        t.push('\n');
    }
    t
}

/// Draws Fig. 2: (a) interstar statistic, (b) mean |residual|, (c) parameter error against the
/// Cramér-Rao bound, all against the centroid noise.
pub fn fig2_png(path: &Path, rows: &[Fig2Row]) -> Result<(), Error> {
    use starcal::plot::{panels_png, Panel, Series};
    let s = |label: &str, f: &dyn Fn(&Fig2Row) -> f64, markers: bool| Series {
        label: label.into(),
        points: rows.iter().map(|r| (r.noise, f(r))).collect(),
        markers,
    };
    let panels = [
        Panel {
            title: "(a) interstar angle, eq. 19".into(),
            x_label: "centroid noise (px)".into(),
            y_label: "dR (arcsec)".into(),
            series: vec![
                s("vs noise-free positions", &|r| r.dr_clean, false),
                s("vs observed positions", &|r| r.dr_obs, false),
            ],
        },
        Panel {
            title: "(b) mean |residual|".into(),
            x_label: "centroid noise (px)".into(),
            y_label: "px".into(),
            series: vec![
                s("x, noise-free", &|r| r.mx_clean, false),
                s("y, noise-free", &|r| r.my_clean, false),
                s("x, observed", &|r| r.mx_obs, false),
                s("y, observed", &|r| r.my_obs, false),
            ],
        },
        Panel {
            title: "(c) empirical RMS error / Cramer-Rao bound".into(),
            x_label: "centroid noise (px)".into(),
            y_label: "ratio (1 = efficient)".into(),
            series: FIG2_PARAMS
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    s(
                        p.name(),
                        &|r| {
                            if r.crb[i] > 0.0 {
                                r.rmse[i] / r.crb[i]
                            } else {
                                f64::NAN
                            }
                        },
                        true,
                    )
                })
                .chain(core::iter::once(Series {
                    label: "bound".into(),
                    points: vec![(0.0, 1.0), (1.0, 1.0)],
                    markers: false,
                }))
                .collect(),
        },
    ];
    panels_png(path, &panels, 1800, 560)
}

/// Parameters tracked in Fig. 2.
pub const FIG2_PARAMS: [Param; 6] = [
    Param::F,
    Param::X0,
    Param::Y0,
    Param::K1,
    Param::K2,
    Param::K3,
];

/// One noise level of Fig. 2.
#[derive(Debug, Clone)]
pub struct Fig2Row {
    /// Centroid noise, px.
    pub noise: f64,
    /// Trials that converged and were counted.
    pub trials: usize,
    /// Mean eq. 19 against noise-free positions, arcsec.
    pub dr_clean: f64,
    /// Mean eq. 19 against observed positions, arcsec.
    pub dr_obs: f64,
    /// Mean RMS-over-pairs against noise-free positions, arcsec.
    pub dr_rms_clean: f64,
    /// Mean |dx| against noise-free, px.
    pub mx_clean: f64,
    /// Mean |dy| against noise-free, px.
    pub my_clean: f64,
    /// Mean |dx| against observed, px.
    pub mx_obs: f64,
    /// Mean |dy| against observed, px.
    pub my_obs: f64,
    /// Empirical RMS error of each [`FIG2_PARAMS`] over trials.
    pub rmse: Vec<f64>,
    /// RMS over trials of the Cramér-Rao bound of each parameter.
    pub crb: Vec<f64>,
}

/// Computes the Fig. 2 sweep: the same `trials` star fields at every noise level (common random
/// numbers), fresh noise per level and trial.
pub fn fig2_compute(trials: usize, step: f64, seed: u64) -> Result<Vec<Fig2Row>, Error> {
    if !(step > 0.0 && step <= 1.0) {
        return Err(Error::InvalidParameter {
            name: "step",
            reason: "must be in (0, 1] px",
        });
    }
    let cat = Catalog::bundled()?.brighter_than(7.0);
    let truth = table3_truth();
    let nominal = zy3_camera(2886.5);
    let opts0 = sim_options(0.0);
    let mut fields = Vec::with_capacity(trials);
    let mut crb1 = Vec::with_capacity(trials);
    let free: Vec<Param> = FIG2_PARAMS.to_vec();
    for k in 0..trials {
        let mut rng = Rng::for_trial(seed, k as u64);
        let (q, stars) = random_frame(&truth, &cat, &opts0, 18, &mut rng)?;
        crb1.push(crb_unit(&truth, q, &stars, &free)?);
        fields.push(Field { q, stars });
    }
    let levels = (1.0 / step).round() as usize;
    let mut rows = Vec::with_capacity(levels + 1);
    for l in 0..=levels {
        let noise = l as f64 * step;
        let mut acc = [0.0f64; 7];
        let mut se = vec![0.0; free.len()];
        let mut used = 0usize;
        for (k, fld) in fields.iter().enumerate() {
            let mut rng = Rng::for_trial(seed ^ 0x5eed_f162, (l * trials + k) as u64);
            let stars: Vec<SimStar> = fld
                .stars
                .iter()
                .map(|s| {
                    let n = Vec2::new(rng.normal(), rng.normal()) * noise;
                    SimStar {
                        observed_px: s.true_px + n,
                        ..*s
                    }
                })
                .collect();
            let fr = [frame_of(&stars, true)];
            let Ok(r) = calib::calibrate(&nominal, &fr, &CalibOptions::all_free(&nominal)) else {
                continue;
            };
            let m = evaluate(&r.camera, r.attitudes[0], &stars)?;
            used += 1;
            for (i, v) in [
                m.clean.delta_r_eq19_arcsec,
                m.observed.delta_r_eq19_arcsec,
                m.clean.delta_r_arcsec,
                m.clean.mean_abs_x_px,
                m.clean.mean_abs_y_px,
                m.observed.mean_abs_x_px,
                m.observed.mean_abs_y_px,
            ]
            .into_iter()
            .enumerate()
            {
                acc[i] += v;
            }
            for (i, p) in free.iter().enumerate() {
                let e = r.camera.get(*p) - truth.get(*p);
                se[i] += e * e;
            }
        }
        let u = used.max(1) as f64;
        let crb: Vec<f64> = (0..free.len())
            .map(|i| {
                (crb1.iter().map(|c| c[i] * c[i]).sum::<f64>() / crb1.len().max(1) as f64).sqrt()
                    * noise
            })
            .collect();
        rows.push(Fig2Row {
            noise,
            trials: used,
            dr_clean: acc[0] / u,
            dr_obs: acc[1] / u,
            dr_rms_clean: acc[2] / u,
            mx_clean: acc[3] / u,
            my_clean: acc[4] / u,
            mx_obs: acc[5] / u,
            my_obs: acc[6] / u,
            rmse: se.iter().map(|s| (s / u).sqrt()).collect(),
            crb,
        });
    }
    Ok(rows)
}

/// Start-value study (seed 001 sec. 4.2: "the traditional model needs accurate initial values").
#[derive(Debug, Clone)]
pub struct StartRow {
    /// Error of the starting attitude, degrees.
    pub start_error_deg: f64,
    /// `(formulation, solver)` name.
    pub method: &'static str,
    /// Fraction of trials that reached the reference solution.
    pub success: f64,
    /// Mean iterations of the successful trials.
    pub iterations: f64,
}

/// Runs each formulation and solver from starting attitudes `angle` away from QUEST's (random
/// axis), on the Table 3 setting; success = converged to the QUEST-started solution (attitude
/// within 0.1", f within 5% of its standard error).
pub fn start_compute(trials: usize, seed: u64, angles_deg: &[f64]) -> Result<Vec<StartRow>, Error> {
    let cat = Catalog::bundled()?.brighter_than(7.0);
    let truth = table3_truth();
    let nominal = zy3_camera(2886.5);
    let methods: [(&'static str, Formulation, calib::Solver); 4] = [
        (
            "rodrigues/gn",
            Formulation::Rodrigues,
            calib::Solver::GaussNewton,
        ),
        (
            "rodrigues/lm",
            Formulation::Rodrigues,
            calib::Solver::LevenbergMarquardt,
        ),
        ("euler/gn", Formulation::Euler, calib::Solver::GaussNewton),
        (
            "euler/lm",
            Formulation::Euler,
            calib::Solver::LevenbergMarquardt,
        ),
    ];
    let mut cases = Vec::with_capacity(trials);
    for k in 0..trials {
        let mut rng = Rng::for_trial(seed, k as u64);
        let (_, stars) = random_frame(&truth, &cat, &sim_options(0.05), 18, &mut rng)?;
        let fr = [frame_of(&stars, true)];
        let reference = calib::calibrate(&nominal, &fr, &CalibOptions::all_free(&nominal))?;
        let q0 = calib::initial_attitudes(&nominal, &fr)?[0];
        let axis = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
        cases.push((fr, reference, q0, axis));
    }
    let mut rows = Vec::new();
    for &a in angles_deg {
        for (name, formulation, solver) in methods {
            let (mut ok, mut it) = (0usize, 0usize);
            for (fr, reference, q0, axis) in &cases {
                let start = q0.perturb(&(axis * math::deg2rad(a)));
                let mut o = CalibOptions::all_free(&nominal);
                o.formulation = formulation;
                o.solver = solver;
                o.max_iterations = 50;
                if let Ok(r) = calib::calibrate_from(&nominal, fr, &o, Some(&[start])) {
                    // the same minimum, to a small fraction of the statistical uncertainty
                    let sf = reference.sigma[reference
                        .free
                        .iter()
                        .position(|p| *p == Param::F)
                        .unwrap_or(0)];
                    let same = r.attitudes[0].angle_to(reference.attitudes[0]) * ARCSEC_PER_RAD
                        < 0.1
                        && (r.camera.fx() - reference.camera.fx()).abs() < 0.05 * sf;
                    if r.converged && same {
                        ok += 1;
                        it += r.iterations;
                    }
                }
            }
            rows.push(StartRow {
                start_error_deg: a,
                method: name,
                success: ok as f64 / cases.len().max(1) as f64,
                iterations: if ok > 0 {
                    it as f64 / ok as f64
                } else {
                    f64::NAN
                },
            });
        }
    }
    Ok(rows)
}

/// Start-error angles of `starcal-repro start`, degrees.
pub const START_ANGLES_DEG: [f64; 9] = [0.0, 1.0, 5.0, 10.0, 20.0, 45.0, 90.0, 135.0, 170.0];

/// `starcal-repro start`.
pub fn start(trials: usize, seed: u64, as_json: bool) -> Result<(), Error> {
    let rows = start_compute(trials, seed, &START_ANGLES_DEG)?;
    if as_json {
        let v: Vec<Value> = rows
            .iter()
            .map(|r| json!({"start_error_deg": r.start_error_deg, "method": r.method, "success": r.success, "iterations": r.iterations}))
            .collect();
        outln!("{}", pretty(&json!({ "trials": trials, "rows": v })));
        return Ok(());
    }
    let mut s = String::new();
    let _ = writeln!(s, "Start-value study: {trials} trials (18 stars, 0.05 px), attitude started this far from QUEST's");
    let _ = writeln!(s, "success rate (mean iterations of the successes)\n");
    let _ = write!(s, "{:>10}", "start (deg)");
    for m in ["rodrigues/gn", "rodrigues/lm", "euler/gn", "euler/lm"] {
        let _ = write!(s, " {m:>16}");
    }
    let _ = writeln!(s);
    for a in START_ANGLES_DEG {
        let _ = write!(s, "{a:>10.0} ");
        for r in rows.iter().filter(|r| r.start_error_deg == a) {
            let _ = write!(s, " {:>8.0}% ({:>4.1})", 100.0 * r.success, r.iterations);
        }
        let _ = writeln!(s);
    }
    out!("{s}");
    Ok(())
}
