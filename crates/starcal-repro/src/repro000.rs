//! Reproductions of seed 000 (Sun, Xiao, Geng) on starcal's ray-traced thermal lens: the angle
//! model's fit (sec. 3: RMSE of α - β before and after), the cost of ignoring temperature
//! (Fig. 7) and the conventional polynomial fitted at one temperature.

use serde_json::json;
use starcal::filter::{attitude_errors, run_ekf, EkfFrame};
use starcal::json::pretty;
use starcal::scenario::{
    angle_camera, fit_alphas, fit_temps, geo_scenario, lens_pixel, Geo, GeoOptions, DETECTOR_PX,
    PITCH_MM,
};
use starcal_core::attitude::quest;
use starcal_core::calib::{self, CalibOptions, CalibResult, Frame, StarObs};
use starcal_core::camera::angle;
use starcal_core::catalog::Catalog;
use starcal_core::optics::Lens;
use starcal_core::sim::Rng;
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, Vec2, Vec3, ARCSEC_PER_RAD};
use std::fmt::Write as _;

/// One temperature row of the study.
#[derive(Debug, Clone, Copy)]
pub struct TempRow {
    /// Temperature, °C.
    pub t_c: f64,
    /// RMS field-angle error over the field, arcsec: angle model with thermal terms.
    pub angle_thermal: f64,
    /// Same, angle model fitted at 0 °C without thermal terms.
    pub angle_no_thermal: f64,
    /// Same, conventional polynomial (brown) fitted at 0 °C.
    pub angle_brown: f64,
    /// RMS attitude error over random star fields, arcsec, for the three models.
    pub att_thermal: f64,
    /// Attitude error, no thermal terms.
    pub att_no_thermal: f64,
    /// Attitude error, brown at 0 °C.
    pub att_brown: f64,
}

/// Everything `starcal-repro angle-model` computes.
pub struct AngleStudy {
    /// Number of (α, t) samples of the fit.
    pub n_samples: usize,
    /// RMSE of α - β over the samples, degrees.
    pub rmse_before_deg: f64,
    /// RMSE of α - α̂(β, t) after the thermal angle model, degrees.
    pub rmse_after_deg: f64,
    /// Fitted a1..a7 (with thermal terms).
    pub coefficients: [f64; 7],
    /// Fitted a1..a7 at 0 °C without thermal terms.
    pub coefficients_0c: [f64; 7],
    /// Conventional model fitted at 0 °C.
    pub brown: Camera,
    /// Per-temperature errors.
    pub rows: Vec<TempRow>,
    /// Star fields used for the attitude errors.
    pub fields: usize,
}

/// The conventional polynomial (seed 000 eq. 1-4, [`Model::Brown`]) fitted to the lens at
/// temperature `t_c`: directions on a polar grid (the fit's field angles, 12 azimuths) and their
/// ray-traced images, all parameters free. Returns the fit and the grid.
pub fn conventional_fit(lens: &Lens, t_c: f64) -> Result<(CalibResult, Vec<Vec3>), Error> {
    let alphas = fit_alphas();
    let tl0 = lens.at(t_c);
    let mut grid = Vec::new();
    for &a in alphas.iter().skip(1) {
        for k in 0..12 {
            let (sp, cp) = math::sin_cos(f64::from(k) * std::f64::consts::PI / 6.0 + 0.1);
            let (sa, ca) = math::sin_cos(a);
            grid.push(Vec3::new(sa * cp, sa * sp, ca));
        }
    }
    let mut stars = Vec::new();
    for w in &grid {
        if let Some(px) = lens_pixel(&tl0, w)? {
            stars.push(StarObs { px, inertial: *w });
        }
    }
    let f_px = lens.focal_mm / PITCH_MM;
    let nominal = Camera::new(
        DETECTOR_PX,
        DETECTOR_PX,
        f_px,
        DETECTOR_PX / 2.0,
        DETECTOR_PX / 2.0,
        Model::Brown,
    );
    let frame = [Frame {
        stars,
        temp_c: None,
    }];
    let fit = calib::calibrate_from(
        &nominal,
        &frame,
        &CalibOptions::all_free(&nominal),
        Some(&[Quaternion::IDENTITY]),
    )?;
    Ok((fit, grid))
}

/// Runs the study on `lens` with `fields` random star fields (seeded).
pub fn angle_study(lens: &Lens, fields: usize, seed: u64) -> Result<AngleStudy, Error> {
    let alphas = fit_alphas();
    let temps = fit_temps();
    let samples = lens.sample(&alphas, &temps)?;
    let a_s: Vec<f64> = samples.iter().map(|s| s.alpha).collect();
    let b_s: Vec<f64> = samples.iter().map(|s| s.beta).collect();
    let t_s: Vec<f64> = samples.iter().map(|s| s.t_c).collect();
    let n = samples.len() as f64;
    let rmse_before = (samples
        .iter()
        .map(|s| (s.alpha - s.beta).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let (coefficients, rmse_after) = angle::fit(&a_s, &b_s, &t_s, true)?;
    let at0: Vec<usize> = (0..samples.len())
        .filter(|&i| samples[i].t_c == 0.0)
        .collect();
    let pick = |v: &[f64]| at0.iter().map(|&i| v[i]).collect::<Vec<_>>();
    let (coefficients_0c, _) = angle::fit(&pick(&a_s), &pick(&b_s), &pick(&t_s), false)?;

    // Conventional model fitted at 0 °C: directions on a polar grid, their lens images.
    let (brown, grid) = conventional_fit(lens, 0.0)?;
    let brown_cam = brown.camera;
    let brown_att = brown.attitudes[0];

    let thermal_cam = angle_camera(lens, &coefficients);
    let cold_cam = angle_camera(lens, &coefficients_0c);

    // star fields for the attitude error
    let cat = Catalog::bundled()?.brighter_than(6.0);
    let mut rng = Rng::new(seed);
    let mut field_q = Vec::with_capacity(fields);
    while field_q.len() < fields {
        let q = rng.attitude();
        let n_in = cat
            .stars
            .iter()
            .filter(|s| {
                let w = q.rotate(&s.direction_at(2000.0));
                w.z > math::cos(math::deg2rad(9.0))
            })
            .count();
        if n_in >= 5 {
            field_q.push(q);
        }
    }
    let mut rows = Vec::with_capacity(temps.len());
    for &t in &temps {
        let tl = lens.at(t);
        // field-angle errors on the fit grid (within the detector)
        let (mut e_th, mut e_cold, mut e_br, mut cnt) = (0.0, 0.0, 0.0, 0.0);
        for w in &grid {
            let Some(px) = lens_pixel(&tl, w)? else {
                continue;
            };
            let alpha = math::atan2((w.x * w.x + w.y * w.y).sqrt(), w.z);
            let ang = |c: &Camera| -> Result<f64, Error> {
                let v = c.pixel_to_vector(&px)?;
                Ok(math::atan2((v.x * v.x + v.y * v.y).sqrt(), v.z))
            };
            let th = ang(&thermal_cam.at_temperature(t))? - alpha;
            let cold = ang(&cold_cam)? - alpha;
            let br =
                starcal_core::angle_between(&brown_cam.pixel_to_vector(&px)?, &brown_att.rotate(w));
            e_th += th * th;
            e_cold += cold * cold;
            e_br += br * br;
            cnt += 1.0;
        }
        // attitude errors over the star fields
        let (mut a_th, mut a_cold, mut a_br, mut nf) = (0.0, 0.0, 0.0, 0.0);
        for q in &field_q {
            let (mut pxs, mut vs) = (Vec::new(), Vec::new());
            for s in &cat.stars {
                let v = s.direction_at(2000.0);
                let w = q.rotate(&v);
                if w.z < 0.9 {
                    continue;
                }
                if let Some(px) = lens_pixel(&tl, &w)? {
                    pxs.push(px);
                    vs.push(v);
                }
            }
            if pxs.len() < 3 {
                continue;
            }
            let err = |c: &Camera, rot: Quaternion| -> Result<f64, Error> {
                let b: Vec<Vec3> = pxs
                    .iter()
                    .map(|p| c.pixel_to_vector(p))
                    .collect::<Result<_, _>>()?;
                let est = quest(&b, &vs, None)?.quaternion;
                // the brown fit's frame is rotated by its fitted attitude: undo it
                Ok(rot.conjugate().compose(est).angle_to(*q))
            };
            let x = err(&thermal_cam.at_temperature(t), Quaternion::IDENTITY)?;
            let y = err(&cold_cam, Quaternion::IDENTITY)?;
            let z = err(&brown_cam, brown_att)?;
            a_th += x * x;
            a_cold += y * y;
            a_br += z * z;
            nf += 1.0;
        }
        let rms = |s: f64, n: f64| (s / n.max(1.0)).sqrt() * ARCSEC_PER_RAD;
        rows.push(TempRow {
            t_c: t,
            angle_thermal: rms(e_th, cnt),
            angle_no_thermal: rms(e_cold, cnt),
            angle_brown: rms(e_br, cnt),
            att_thermal: rms(a_th, nf),
            att_no_thermal: rms(a_cold, nf),
            att_brown: rms(a_br, nf),
        });
    }
    Ok(AngleStudy {
        n_samples: samples.len(),
        rmse_before_deg: math::rad2deg(rmse_before),
        rmse_after_deg: math::rad2deg(rmse_after),
        coefficients,
        coefficients_0c,
        brown: brown_cam,
        rows,
        fields: field_q.len(),
    })
}

/// `starcal-repro angle-model`.
pub fn angle_model(lens: &Lens, fields: usize, seed: u64, as_json: bool) -> Result<(), Error> {
    let s = angle_study(lens, fields, seed)?;
    if as_json {
        let rows: Vec<_> = s
            .rows
            .iter()
            .map(|r| {
                json!({"t_c": r.t_c,
                    "angle_rms_arcsec": {"thermal": r.angle_thermal, "no_thermal": r.angle_no_thermal, "brown_0c": r.angle_brown},
                    "attitude_rms_arcsec": {"thermal": r.att_thermal, "no_thermal": r.att_no_thermal, "brown_0c": r.att_brown}})
            })
            .collect();
        let names = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];
        let co = |a: &[f64; 7]| {
            names
                .iter()
                .zip(a)
                .map(|(k, v)| ((*k).to_string(), json!(v)))
                .collect::<serde_json::Map<_, _>>()
        };
        outln!(
            "{}",
            pretty(&json!({
                "lens": lens.prescription.name,
                "samples": s.n_samples,
                "rmse_alpha_minus_beta_deg": {"before": s.rmse_before_deg, "after": s.rmse_after_deg, "paper_before": 0.028, "paper_after": 0.0015},
                "coefficients": co(&s.coefficients),
                "coefficients_0c_no_thermal": co(&s.coefficients_0c),
                "fields": s.fields,
                "temperatures": rows,
            }))
        );
        return Ok(());
    }
    let mut t = String::new();
    let _ = writeln!(t, "Seed 000 angle model on {}", lens.prescription.name);
    let _ = writeln!(
        t,
        "{} samples: field angle 0..12.5 deg every 0.25 deg x temperature 0..-50 C every 5 C\n",
        s.n_samples
    );
    let _ = writeln!(
        t,
        "RMSE of (alpha - beta)           paper 0.028     starcal {:.4} deg  ({:.1}\")",
        s.rmse_before_deg,
        s.rmse_before_deg * 3600.0
    );
    let _ = writeln!(
        t,
        "RMSE after the angle model       paper 0.0015    starcal {:.6} deg ({:.3}\")",
        s.rmse_after_deg,
        s.rmse_after_deg * 3600.0
    );
    let _ = writeln!(
        t,
        "coefficients a1..a7: {}",
        s.coefficients
            .iter()
            .map(|a| format!("{a:.6e}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    let _ = writeln!(
        t,
        "\nField-angle error (RMS over the field, \") and QUEST attitude error (RMS over {} star fields, \")",
        s.fields
    );
    let _ = writeln!(
        t,
        "{:>6} | {:>10} {:>12} {:>10} | {:>10} {:>12} {:>10}",
        "t (C)", "thermal", "no thermal", "brown 0C", "thermal", "no thermal", "brown 0C"
    );
    for r in &s.rows {
        let _ = writeln!(
            t,
            "{:>6.0} | {:>10.3} {:>12.3} {:>10.3} | {:>10.3} {:>12.3} {:>10.3}",
            r.t_c,
            r.angle_thermal,
            r.angle_no_thermal,
            r.angle_brown,
            r.att_thermal,
            r.att_no_thermal,
            r.att_brown
        );
    }
    out!("{t}");
    Ok(())
}

/// `starcal-repro geo`: the scenario, the EKF, figures like seed 000 Figs. 5-7 and the
/// coefficient convergence with 3-sigma bounds, and NEES on a run whose data follow the model.
pub fn reproduce_geo(
    lens: &Lens,
    out: &std::path::Path,
    o: &GeoOptions,
    q_frac: f64,
    as_json: bool,
) -> Result<serde_json::Value, Error> {
    use starcal::plot::{panels_png, Panel, Series};
    use starcal_core::ekf::EkfConfig;
    let mut summary = serde_json::Map::new();
    let mut text = String::new();
    let cfg_for = |geo: &Geo| {
        let mut c = EkfConfig {
            centroid_sigma_rad: o.noise_px.max(1e-3) / geo.camera.fx(),
            ..EkfConfig::default()
        };
        c.q_sigma = core::array::from_fn(|k| c.p0_sigma[k] * q_frac);
        c
    };
    for (tag, through_model) in [("lens", false), ("model", true)] {
        let oo = GeoOptions {
            through_model,
            ..*o
        };
        let geo = geo_scenario(lens, &oo)?;
        let obs = geo.observations()?;
        let run = run_ekf(&geo.camera, &obs, &cfg_for(&geo), None)?;
        let truth: Vec<Quaternion> = geo.frames.iter().map(|f| f.q).collect();
        let e = attitude_errors(&run, &truth)?;
        // NEES against the exact truth (meaningful when the data follow the model)
        let start = run.frames.len() / 5;
        let mut nees = 0.0;
        let mut cnt = 0.0f64;
        let mut csv = String::from("frame,time_s,temp_c,err_total_arcsec,err_yaw_arcsec,err_pitch_arcsec,err_roll_arcsec,nis,pairs");
        for k in 1..=7 {
            let _ = write!(csv, ",a{k},sigma_a{k}");
        }
        csv.push('\n');
        let wrap = |x: f64| {
            (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
        };
        let mut series_err = Vec::new();
        let mut series_ypr: [Vec<(f64, f64)>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut coef: Vec<[Vec<(f64, f64)>; 3]> = (0..7)
            .map(|_| [Vec::new(), Vec::new(), Vec::new()])
            .collect();
        for (k, (f, g)) in run.frames.iter().zip(&geo.frames).enumerate() {
            let (y, p, r) = f.q.to_ypr();
            let (yt, pt, rt) = g.q.to_ypr();
            let ex = [f.q.angle_to(g.q), wrap(y - yt), wrap(p - pt), wrap(r - rt)]
                .map(|v| v * ARCSEC_PER_RAD);
            let _ = write!(
                csv,
                "{k},{},{},{:.6},{:.6},{:.6},{:.6},{:.4},{}",
                g.time_s, g.temp_c, ex[0], ex[1], ex[2], ex[3], f.report.nis, f.report.pairs_used
            );
            for j in 0..7 {
                let _ = write!(csv, ",{:.12e},{:.4e}", f.a[j], f.sigma[j]);
            }
            csv.push('\n');
            series_err.push((g.time_s, ex[0]));
            for j in 0..3 {
                series_ypr[j].push((g.time_s, ex[j + 1]));
            }
            for j in 0..7 {
                let s = f.sigma[j];
                let d = f.a[j] - geo.truth_a[j];
                // in units of the initial sigma, so the seven panels share a scale
                let s0 = cfg_for(&geo).p0_sigma[j];
                coef[j][0].push((g.time_s, d / s0));
                coef[j][1].push((g.time_s, 3.0 * s / s0));
                coef[j][2].push((g.time_s, -3.0 * s / s0));
            }
            if k >= start {
                let c = run_cov(f);
                // scaled inverse: the coefficients span twelve orders of magnitude
                let sc = starcal_core::nalgebra::SVector::<f64, 7>::from_fn(|i, _| {
                    f.sigma[i].max(1e-300)
                });
                let cs = starcal_core::nalgebra::SMatrix::<f64, 7, 7>::from_fn(|i, j| {
                    c[(i, j)] / (sc[i] * sc[j])
                });
                if let Some(inv) = cs.try_inverse() {
                    let inv = starcal_core::nalgebra::SMatrix::<f64, 7, 7>::from_fn(|i, j| {
                        inv[(i, j)] / (sc[i] * sc[j])
                    });
                    let d = nalgebra_vec(&f.a, &geo.truth_a);
                    nees += (d.transpose() * inv * d)[0];
                    cnt += 1.0;
                }
            }
        }
        let nees_mean = nees / cnt.max(1.0);
        starcal::files::write_file(&out.join(format!("ekf_{tag}.csv")), &csv)?;
        let fig5 = [Panel {
            title: format!("attitude error of QUEST with the calibrated model ({tag} data)"),
            x_label: "time (s)".into(),
            y_label: "arcsec".into(),
            series: vec![Series {
                label: "total".into(),
                points: series_err,
                markers: false,
            }],
        }];
        panels_png(&out.join(format!("fig5_{tag}.png")), &fig5, 1200, 500)?;
        let names = ["yaw", "pitch", "roll"];
        let fig6: Vec<Panel> = (0..3)
            .map(|j| Panel {
                title: format!("{} error ({tag} data)", names[j]),
                x_label: "time (s)".into(),
                y_label: "arcsec".into(),
                series: vec![Series {
                    label: names[j].into(),
                    points: std::mem::take(&mut series_ypr[j]),
                    markers: false,
                }],
            })
            .collect();
        panels_png(&out.join(format!("fig6_{tag}.png")), &fig6, 1800, 500)?;
        let coef_panels: Vec<Panel> = coef
            .into_iter()
            .enumerate()
            .map(|(j, [d, up, lo])| Panel {
                title: format!("a{} - truth", j + 1),
                x_label: "time (s)".into(),
                y_label: "units of sigma0".into(),
                series: vec![
                    Series {
                        label: "error".into(),
                        points: d,
                        markers: false,
                    },
                    Series {
                        label: "+3 sigma".into(),
                        points: up,
                        markers: false,
                    },
                    Series {
                        label: "-3 sigma".into(),
                        points: lo,
                        markers: false,
                    },
                ],
            })
            .collect();
        panels_png(
            &out.join(format!("coefficients_{tag}.png")),
            &coef_panels,
            3500,
            500,
        )?;
        let nis: f64 = run.frames.iter().map(|f| f.report.nis).sum();
        let pairs: usize = run.frames.iter().map(|f| f.report.pairs_used).sum();
        summary.insert(tag.into(), json!({
            "frames": run.frames.len(),
            "attitude_error_arcsec": {"total": e[0], "yaw": e[1], "pitch": e[2], "roll": e[3]},
            "interstar_rms_arcsec": {"before": run.interstar_before, "after": run.interstar_after},
            "nis_mean_per_pair": nis / pairs.max(1) as f64,
            "nees_mean": nees_mean,
        }));
        let _ = writeln!(
            text,
            "{tag:>5} data: attitude error total {:.3}\" (yaw {:.3}, pitch {:.3}, roll {:.3}); interstar {:.3}\" -> {:.3}\"; NIS/pair {:.3}; NEES {:.2} (7 expected when the data follow the model)",
            e[0], e[1], e[2], e[3], run.interstar_before, run.interstar_after, nis / pairs.max(1) as f64, nees_mean
        );
    }
    // Fig. 7: the cost of ignoring temperature
    let study = angle_study(lens, 200, o.seed)?;
    let fig7 = [Panel {
        title: "attitude error caused by thermal change (Fig. 7)".into(),
        x_label: "temperature (C)".into(),
        y_label: "arcsec".into(),
        series: vec![
            Series {
                label: "angle model without thermal terms".into(),
                points: study
                    .rows
                    .iter()
                    .map(|r| (r.t_c, r.att_no_thermal))
                    .collect(),
                markers: false,
            },
            Series {
                label: "conventional polynomial at 0 C".into(),
                points: study.rows.iter().map(|r| (r.t_c, r.att_brown)).collect(),
                markers: false,
            },
            Series {
                label: "angle model with thermal terms".into(),
                points: study.rows.iter().map(|r| (r.t_c, r.att_thermal)).collect(),
                markers: false,
            },
        ],
    }];
    panels_png(&out.join("fig7.png"), &fig7, 1200, 500)?;
    summary.insert(
        "paper".into(),
        json!({"total": 0.279, "yaw": 0.208, "pitch": 0.186, "roll": 0.197}),
    );
    summary.insert("stars_per_frame".into(), json!(o.stars));
    summary.insert("noise_px".into(), json!(o.noise_px));
    summary.insert("q_frac".into(), json!(q_frac));
    let v = serde_json::Value::Object(summary);
    if as_json {
        outln!("{}", pretty(&v));
    } else {
        outln!("seed 000 GEO scenario: {} stars per frame, {} px noise, q_frac {q_frac} (paper: 0.279\" total; yaw 0.208, pitch 0.186, roll 0.197)", o.stars, o.noise_px);
        out!("{text}");
        outln!("figures and per-frame CSV in {}", out.display());
    }
    Ok(v)
}

fn run_cov(f: &EkfFrame) -> starcal_core::nalgebra::SMatrix<f64, 7, 7> {
    starcal_core::nalgebra::SMatrix::<f64, 7, 7>::from_fn(|i, j| f.cov[i][j])
}

fn nalgebra_vec(a: &[f64; 7], b: &[f64; 7]) -> starcal_core::nalgebra::SVector<f64, 7> {
    starcal_core::nalgebra::SVector::<f64, 7>::from_fn(|k, _| a[k] - b[k])
}

/// The thermal-lens case of the sim-to-real diagnosis: "real" frames imaged through the
/// ray-traced lens of seed 000 at temperatures swept evenly over -50..0 °C (the GEO range,
/// shuffled), random attitudes, the brightest stars (Hp <= 6.5, at most 40) and Gaussian
/// centroid noise; the trusted simulation is the conventional polynomial fitted to the lens at
/// 0 °C (the ground calibration), without temperature. Returns the data and the trusted camera.
pub fn thermal_lens_dataset(
    lens: &Lens,
    n_frames: usize,
    noise_px: f64,
    seed: u64,
) -> Result<(starcal_core::diagnose::Dataset, Camera), Error> {
    use starcal_core::diagnose::{DataFrame, Dataset, Star};
    let (fit, _) = conventional_fit(lens, 0.0)?;
    let cat = Catalog::bundled()?.brighter_than(6.5);
    let mut rng = Rng::new(seed);
    let mut temps: Vec<f64> = (0..n_frames)
        .map(|k| -50.0 + 50.0 * (k as f64 + 0.5) / n_frames as f64)
        .collect();
    rng.shuffle(&mut temps);
    let mut frames = Vec::with_capacity(n_frames);
    let mut tries = 0usize;
    while frames.len() < n_frames {
        tries += 1;
        if tries > 1000 * n_frames.max(1) {
            return Err(Error::TooFewStars { needed: 8, got: 0 });
        }
        let t = temps[frames.len()];
        let tl = lens.at(t);
        let q = rng.attitude();
        let mut vis: Vec<(f64, u32, Vec3, Vec2)> = Vec::new();
        for s in &cat.stars {
            let v = s.direction_at(2020.0);
            let w = q.rotate(&v);
            if w.z < math::cos(math::deg2rad(13.0)) {
                continue;
            }
            if let Some(px) = lens_pixel(&tl, &w)? {
                vis.push((s.mag, s.hip, v, px));
            }
        }
        if vis.len() < 8 {
            continue;
        }
        vis.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        vis.truncate(40);
        let stars = vis
            .iter()
            .map(|(mag, hip, v, px)| Star {
                px: px + Vec2::new(rng.normal(), rng.normal()) * noise_px,
                inertial: *v,
                mag: Some(*mag),
                label: hip.to_string(),
            })
            .collect();
        frames.push(DataFrame {
            label: format!("{}", frames.len() + 1),
            stars,
            temp_c: Some(t),
            time_s: None,
        });
    }
    Ok((Dataset { frames }, fit.camera))
}

/// The trusted model's free parameters in the thermal-lens case.
pub const THERMAL_FREE: [Param; 5] = [Param::F, Param::X0, Param::Y0, Param::K1, Param::K2];

/// `starcal-repro thermal-diagnosis`.
pub fn thermal_diagnosis(
    lens_path: Option<&std::path::Path>,
    n_frames: usize,
    noise_px: f64,
    seed: u64,
    out: Option<&std::path::Path>,
    as_json: bool,
) -> Result<(), Error> {
    let lens = starcal::files::load_lens_arg(lens_path)?;
    let (data, cam) = thermal_lens_dataset(&lens, n_frames, noise_px, seed)?;
    if let Some(dir) = out {
        starcal::files::write_file(
            &dir.join("obs.csv"),
            &starcal_core::io::dataset_to_obs_csv(
                &data,
                &format!(
                    "seed 000 lens {} ray-traced at -50..0 C, noise {noise_px} px, seed {seed}",
                    lens_path.map_or_else(
                        || String::from("data/lens/sxg_double_gauss_45.toml (bundled)"),
                        |p| p.display().to_string()
                    )
                ),
            ),
        )?;
        let free: Vec<String> = THERMAL_FREE
            .iter()
            .map(|p| format!("\"{}\"", p.name()))
            .collect();
        starcal::files::write_file(
            &dir.join("camera.toml"),
            &format!(
                "# the conventional model fitted to the lens at 0 C, without temperature\n{}noise_px = {noise_px}\nfree = [{}]\n",
                starcal_core::io::camera_to_toml(&cam, None),
                free.join(", ")
            ),
        )?;
    }
    let opts = starcal_core::diagnose::DiagnoseOptions::new(noise_px, THERMAL_FREE.to_vec());
    let d = starcal_core::diagnose::diagnose(&cam, &data, &opts)?;
    if as_json {
        outln!("{}", starcal::diagnosis::diagnosis_json(&d, &opts));
    } else {
        out!("{}", starcal::diagnosis::diagnosis_text(&d));
    }
    Ok(())
}
