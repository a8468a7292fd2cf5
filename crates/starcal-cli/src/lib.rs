//! Library behind the `starcal` binary: argument types ([`args`]), the commands, and the
//! reproductions of seed 001 ([`repro`]). `main.rs` only parses and dispatches to [`run`].
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        reason = "a test fails by panicking"
    )
)]

/// `println!` onto standard output through [`emit`]: a closed pipe ends quietly, a failed
/// write (a full disk) is an error of the command (`?` in a function returning `Result<_, Error>`).
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::emit(&format!("{}\n", format_args!($($t)*)))?
    };
}

/// `print!` through [`emit`] (see [`outln!`]).
macro_rules! out {
    ($($t:tt)*) => {
        $crate::emit(&format!($($t)*))?
    };
}

pub mod args;
pub mod check;
pub mod diag;

use starcal::files::{
    check_output, claim_folder, emit, in_file, in_obs, load, load_lens_arg, warn_unknown,
    write_file,
};
use starcal::json::{label_json, metrics_json, params_json, pretty};
use starcal::montecarlo;
use starcal::options::parse_range;

use args::{Cli, Command, FormArg, FormulationArg, LensCmd, ScenarioCmd, SolverArg};
use serde_json::{json, Map, Value};
use starcal_core::calib::{self, CalibOptions, CalibResult, Formulation, Frame, Metrics, Solver};
use starcal_core::catalog::Catalog;
use starcal_core::io::{self, Observations};
use starcal_core::sim::{random_frame, Rng, SimOptions};
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, ARCSEC_PER_RAD};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<(), Error> {
    check::command(&cli.command)?;
    match cli.command {
        Command::Diagnose {
            obs,
            camera,
            noise_px,
            free,
            effects,
            folds,
            alpha,
            threads,
            stability,
            json,
            report,
            write_camera,
            force,
        } => diag::diagnose_cmd(&diag::DiagnoseArgs {
            obs: &obs,
            camera: &camera,
            noise_px,
            free: &free,
            effects: &effects,
            folds,
            alpha,
            threads,
            stability,
            json,
            report: report.as_deref(),
            write_camera: write_camera.as_deref(),
            force,
        }),
        Command::Montecarlo {
            noise_px,
            stars,
            temps,
            models,
            frames,
            trials,
            seed,
            thermal_ppm_per_c,
            threads,
            out,
        } => {
            let grid = montecarlo::cells(
                &noise_px,
                &stars,
                &montecarlo::parse_temps(&temps)?,
                &montecarlo::parse_models(&models)?,
            );
            let s = montecarlo::Settings {
                frames,
                trials,
                seed,
                thermal_ppm_per_c,
            };
            let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
            let t0 = std::time::Instant::now();
            let res = montecarlo::run(&grid, &s, None, threads, progress)?;
            if let Some(path) = out {
                montecarlo::write(&path, &grid, &s, &res)?;
            }
            out!("{}", montecarlo::summary(&grid, &res));
            eprintln!(
                "{} trials in {:.2} s",
                res.len(),
                t0.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Command::Calibrate {
            obs,
            camera,
            model,
            formulation,
            solver,
            fix,
            free,
            json,
            write_camera,
            no_robust,
            cross_validate,
            effects,
        } => {
            let (o, cf) = load(&obs, &camera, model.map(Model::from))?;
            let effects = starcal::options::effects(&effects)?;
            if !effects.is_empty() && cf.effects.as_ref().is_some_and(|e| !e.is_empty()) {
                return Err(Error::input(camera.display().to_string(), 0, "effects", String::from(
                        "the camera already carries effects: fit --effects from a camera file without [effects] tables",
                    )));
            }
            let hold_out = cross_validate
                .as_deref()
                .map(starcal::options::hold_out)
                .transpose()?;
            let all_frames = o.frames();
            let o_all = o.clone();
            let mut opts = CalibOptions::all_free(&cf.camera);
            opts.formulation = match formulation {
                FormulationArg::Rodrigues => Formulation::Rodrigues,
                FormulationArg::Euler => Formulation::Euler,
            };
            opts.solver = match solver {
                SolverArg::Lm => Solver::LevenbergMarquardt,
                SolverArg::Gn => Solver::GaussNewton,
            };
            for (list, flag, value) in [(&free, "--free", true), (&fix, "--fix", false)] {
                for p in starcal::options::params(flag, list)? {
                    if value && !cf.camera.has_param(p) {
                        return Err(diag::arg_err(
                            flag,
                            format!(
                                "the {} model has no parameter {}",
                                cf.camera.model.name(),
                                p.name()
                            ),
                        ));
                    }
                    opts.free[p.index()] = value;
                }
            }
            // wrong identifications: screened and gated, reported by frame, star and line
            let mut rms_all = None;
            let (o, rejected, result) = if no_robust {
                (o, Vec::new(), None)
            } else {
                let rob = calib::calibrate_robust(
                    &cf.camera,
                    &o.frames(),
                    &opts,
                    &calib::RobustOptions::default(),
                )
                .map_err(|e| in_file(&obs, e))?;
                let mut rejected = Vec::new();
                for (k, flags) in rob.rejected.iter().enumerate() {
                    for (i, &r) in flags.iter().enumerate() {
                        if r {
                            rejected.push(o.rows[o.frame_rows[k][i]].clone());
                        }
                    }
                }
                rms_all = Some((rob.rms_accepted_px, rob.rms_all_px));
                (o.without(&rob.rejected), rejected, Some(rob.result))
            };
            // the robust fit is the calibration of the accepted stars: report it, do not redo it
            let mut rep = match result {
                Some(r) => report_from(&cf.camera, &o, &opts, r),
                None => calibrate_report(&cf.camera, &o, &opts),
            }
            .map_err(|e| in_obs(&obs, &o, e))?;
            rep.rejected = rejected;
            rep.rms_accepted_all = rms_all;
            rep.warnings = calib::fit_warnings(&rep.result, &rep.after, cf.noise_px);
            let cv = hold_out
                .map(|by| {
                    let robust = (!no_robust).then(calib::RobustOptions::default);
                    calib::cross_validate(&cf.camera, &all_frames, &opts, robust.as_ref(), by)
                        .map_err(|e| in_file(&obs, e))
                })
                .transpose()?;
            // the camera fitted with chosen effects of the diagnosis's library
            let joint = if effects.is_empty() {
                None
            } else {
                let free: Vec<Param> = Param::ALL
                    .into_iter()
                    .filter(|p| opts.free[p.index()] && cf.camera.has_param(*p))
                    .filter(|p| *p != Param::Fy || !cf.camera.square_pixels)
                    .collect();
                let sigma0 = cf
                    .noise_px
                    .unwrap_or((rep.result.noise_px_estimate()).max(1e-3));
                let site = cf.site_deg.map(|(lat, lon)| starcal_core::diagnose::Site {
                    lat: math::deg2rad(lat),
                    lon: math::deg2rad(lon),
                });
                let data = o.dataset();
                let jf = starcal_core::diagnose::joint::fit(
                    &cf.camera,
                    &data,
                    free.clone(),
                    sigma0,
                    site,
                    &effects,
                )
                .map_err(|e| effect_err(&obs, e))?;
                let jcv = hold_out
                    .map(|by| {
                        starcal_core::diagnose::joint::cross_validate(
                            &cf.camera, &data, free, sigma0, site, &effects, by,
                        )
                        .map_err(|e| effect_err(&obs, e))
                    })
                    .transpose()?;
                Some((jf, jcv))
            };
            if let Some(path) = write_camera {
                check_output(&path, &[&obs, &camera])?;
                // the camera file as it was, with the fitted values written in
                let cam = joint.as_ref().map_or(rep.result.camera, |(j, _)| j.camera);
                let mut text = io::update_camera_text(&io::read_text_file(&camera)?, &cam, &[]);
                if let Some((j, _)) = &joint {
                    for e in &j.not_carried {
                        text.push_str(&format!(
                            "# not carried: {} (not a correction of new frames)\n",
                            e.name()
                        ));
                    }
                    if !j.carried.is_empty() {
                        text.push_str(&io::effects_to_toml(&j.carried, &joint_sigmas(j)));
                    }
                }
                write_file(&path, &text)?;
            }
            if json {
                let mut v = rep.to_json(&o);
                if let Some(cv) = &cv {
                    v["cross_validation"] = cross_json(cv, &o_all);
                }
                if let Some((j, jcv)) = &joint {
                    v["effects"] = joint_json(j, jcv.as_ref(), &o);
                }
                outln!("{}", pretty(&v));
            } else {
                out!("{}", rep.to_text(&o));
                if let Some(cv) = &cv {
                    out!("{}", cross_text(cv, &o_all));
                }
                if let Some((j, jcv)) = &joint {
                    out!("{}", joint_text(j));
                    if let Some(cv) = jcv {
                        out!("{}", cross_text(cv, &o).replacen(
                            "cross-validation",
                            "cross-validation of the camera with the effects (refitted in each fold)",
                            1,
                        ));
                    }
                }
            }
            Ok(())
        }
        Command::Attitude { obs, camera, json } => {
            let (o, cf) = load(&obs, &camera, None)?;
            let frames = o.frames();
            let mut out = Vec::new();
            let mut text = String::from("frame     n_stars   q0            q1            q2            q3            yaw_deg     pitch_deg   roll_deg    sigma_xyz_arcsec\n");
            for (k, (label, fr)) in o.frame_labels.iter().zip(&frames).enumerate() {
                let (w, v): (Vec<_>, Vec<_>) = fr
                    .stars
                    .iter()
                    .enumerate()
                    .map(|(i, s)| {
                        cf.camera
                            .pixel_to_vector(&s.px)
                            .map(|b| (b, s.inertial))
                            .map_err(|e| {
                                Error::input(
                                    obs.display().to_string(),
                                    o.rows[o.frame_rows[k][i]].line,
                                    "x_px",
                                    format!(
                                        "the camera of {} cannot take this pixel: {e}",
                                        camera.display()
                                    ),
                                )
                            })
                    })
                    .collect::<Result<Vec<_>, _>>()?
                    .into_iter()
                    .unzip();
                // wrong identifications are screened out by interstar-angle voting
                let mut wrong = vec![false; w.len()];
                let sol = starcal_core::attitude::quest_robust(&w, &v, None, &mut wrong)
                    .map_err(|e| frame_err(&obs, label, &e))?;
                let used: Vec<_> = w
                    .iter()
                    .zip(&wrong)
                    .filter(|(_, &x)| !x)
                    .map(|(b, _)| *b)
                    .collect();
                let noise = cf.noise_px.unwrap_or(0.05) / cf.camera.fx();
                let cov = starcal_core::attitude::covariance(&used, &vec![noise; used.len()]).ok();
                let rows = &o.frame_rows[out.len()];
                let rejected: Vec<Value> = wrong
                    .iter()
                    .enumerate()
                    .filter(|(_, &x)| x)
                    .map(|(i, _)| {
                        let r = &o.rows[rows[i]];
                        json!({"star": r.star, "line": r.line})
                    })
                    .collect();
                let sig = cov.map(|p| [0, 1, 2].map(|i| p[(i, i)].sqrt() * ARCSEC_PER_RAD));
                let q = sol.quaternion;
                let (y, p, r) = q.to_ypr();
                let _ = writeln!(
                    text,
                    "{:<9} {:<9} {:<13.10} {:<13.10} {:<13.10} {:<13.10} {:<11.6} {:<11.6} {:<11.6} {}",
                    label,
                    fr.stars.len(),
                    q.w,
                    q.x,
                    q.y,
                    q.z,
                    math::rad2deg(y),
                    math::rad2deg(p),
                    math::rad2deg(r),
                    sig.map_or_else(|| "-".into(), |s| format!("{:.3} {:.3} {:.3}", s[0], s[1], s[2]))
                );
                out.push(json!({
                    "frame": label_json(label),
                    "n_stars": fr.stars.len(),
                    "quaternion": q.to_array(),
                    "yaw_deg": math::rad2deg(y),
                    "pitch_deg": math::rad2deg(p),
                    "roll_deg": math::rad2deg(r),
                    "loss": sol.loss,
                    "sigma_arcsec": sig,
                    "rejected": rejected,
                }));
            }
            if json {
                outln!(
                    "{}",
                    pretty(
                        &json!({ "quaternion_convention": "scalar-first q_body_from_inertial", "frames": out })
                    )
                );
            } else {
                out!("{text}");
            }
            Ok(())
        }
        Command::Simulate {
            camera,
            out,
            frames,
            stars,
            mag_limit,
            noise_px,
            seed,
            epoch,
            truth,
        } => {
            let cf = io::read_camera(&camera)?;
            warn_unknown(&camera, &cf);
            let cat = Catalog::bundled()?;
            let opts = SimOptions {
                mag_limit,
                noise_px: noise_px.or(cf.noise_px).unwrap_or(0.05),
                max_stars: Some(stars),
                epoch,
                margin_px: 2.0,
            };
            // the counts and numbers were checked by check::command
            let effects = cf.effects.as_ref().filter(|e| !e.is_empty());
            let (csv, tcsv) = simulate_csv(&cf.camera, effects, &cat, &opts, frames, stars, seed)
                .map_err(|e| in_file(&camera, e))?;
            check_output(&out, &[&camera])?;
            write_file(&out, &csv)?;
            if let Some(t) = truth {
                check_output(&t, &[&camera, &out])?;
                write_file(&t, &tcsv)?;
            }
            eprintln!(
                "wrote {frames} frames of {stars} stars to {}",
                out.display()
            );
            Ok(())
        }
        Command::Lens {
            what:
                LensCmd::Trace {
                    prescription,
                    alpha_deg,
                    temp_c,
                    json,
                },
        } => {
            let lens = io::load_lens(&prescription)?;
            let alphas = parse_range(&alpha_deg, "--alpha-deg")?;
            // the grid's size and values were checked by check::command
            let temps = parse_range(&temp_c, "--temp-c")?;
            let mut rows = Vec::new();
            let mut csv = String::from(
                "alpha_deg,temp_c,x_mm,y_mm,h_mm,beta_deg,alpha_minus_beta_arcsec,exit_angle_deg\n",
            );
            for &t in &temps {
                let tl = lens.at(t);
                for &a in &alphas {
                    let cr = tl.chief_ray(math::deg2rad(a)).map_err(|e| {
                        Error::input(
                            prescription.display().to_string(),
                            0,
                            format!("alpha {a} deg"),
                            e.to_string(),
                        )
                    })?;
                    let beta = lens.beta(cr.h_mm);
                    // a field along +y images at -y on the detector (see the optics docs)
                    let (x, y) = (0.0, -cr.h_mm);
                    let _ = writeln!(
                        csv,
                        "{a},{t},{x:.9},{y:.9},{:.9},{:.9},{:.4},{:.9}",
                        cr.h_mm,
                        math::rad2deg(beta),
                        (math::deg2rad(a) - beta) * ARCSEC_PER_RAD,
                        math::rad2deg(cr.exit_angle)
                    );
                    rows.push(json!({"alpha_deg": a, "temp_c": t, "x_mm": x, "y_mm": y, "h_mm": cr.h_mm,
                        "beta_deg": math::rad2deg(beta), "exit_angle_deg": math::rad2deg(cr.exit_angle)}));
                }
            }
            if json {
                let t0 = lens.at(lens.prescription.t_ref_c);
                outln!(
                    "{}",
                    pretty(
                        &json!({"lens": lens.prescription.name, "focal_mm": lens.focal_mm,
                    "paraxial_efl_mm": t0.paraxial_efl(), "paraxial_bfl_mm": t0.paraxial_bfl(), "rays": rows})
                    )
                );
            } else {
                out!("{csv}");
            }
            Ok(())
        }
        Command::FitAngleModel {
            input,
            alpha_deg,
            temp_c,
            no_thermal,
            json,
        } => fit_angle_model_cmd(&input, &alpha_deg, &temp_c, no_thermal, json),
        Command::Ekf {
            obs,
            camera,
            truth,
            q_frac,
            form,
            auto_reset,
            max_stars,
            json,
        } => ekf_cmd(
            &obs,
            &camera,
            truth.as_deref(),
            q_frac,
            form,
            auto_reset,
            max_stars,
            json,
        ),
        Command::Scenario {
            what:
                ScenarioCmd::Geo {
                    out,
                    lens,
                    stars,
                    noise_px,
                    stride,
                    seed,
                    force,
                },
        } => {
            let l = load_lens_arg(lens.as_deref())?;
            claim_folder(
                &out,
                "--out",
                &lens.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
                force,
            )?;
            let o = starcal::scenario::GeoOptions {
                stars,
                noise_px,
                stride,
                seed,
                ..starcal::scenario::GeoOptions::default()
            };
            let geo = starcal::scenario::geo_scenario(&l, &o)?;
            starcal::scenario::write_geo(&out, &geo, &o, &l)?;
            eprintln!(
                "wrote {} frames to {}/obs.csv, camera.toml, truth.csv",
                geo.frames.len(),
                out.display()
            );
            Ok(())
        }
    }
}

fn fit_angle_model_cmd(
    input: &Path,
    alpha_deg: &str,
    temp_c: &str,
    no_thermal: bool,
    json: bool,
) -> Result<(), Error> {
    let name = input.display().to_string();
    let (al, be, te) = if input.extension().is_some_and(|e| e == "toml") {
        let lens = io::load_lens(input)?;
        let alphas: Vec<f64> = parse_range(alpha_deg, "--alpha-deg")?
            .into_iter()
            .map(math::deg2rad)
            .collect();
        // the grid's size and values were checked by check::command
        let temps = parse_range(temp_c, "--temp-c")?;
        let s = lens
            .sample(&alphas, &temps)
            .map_err(|e| in_file(input, e))?;
        (
            s.iter().map(|x| x.alpha).collect::<Vec<_>>(),
            s.iter().map(|x| x.beta).collect::<Vec<_>>(),
            s.iter().map(|x| x.t_c).collect::<Vec<_>>(),
        )
    } else {
        let text = std::fs::read_to_string(input)
            .map_err(|e| Error::input(name.clone(), 0, "", format!("cannot read: {e}")))?;
        let (mut al, mut be, mut te) = (Vec::new(), Vec::new(), Vec::new());
        let mut header: Option<[usize; 3]> = None;
        for (i, line) in text.lines().enumerate() {
            let l = line.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let f: Vec<&str> = l.split(',').map(str::trim).collect();
            let Some(h) = header else {
                let col = |c: &str| {
                    f.iter().position(|x| *x == c).ok_or_else(|| {
                        Error::input(name.clone(), i + 1, c, "missing required column")
                    })
                };
                header = Some([col("alpha_deg")?, col("beta_deg")?, col("temp_c")?]);
                continue;
            };
            let mut v = [0.0; 3];
            for (k, c) in ["alpha_deg", "beta_deg", "temp_c"].iter().enumerate() {
                v[k] = f
                    .get(h[k])
                    .and_then(|s| s.parse::<f64>().ok())
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| Error::input(name.clone(), i + 1, *c, "not a finite number"))?;
            }
            // field angles of a lens: 0 to 90 degrees; temperatures plausible
            for (k, c) in ["alpha_deg", "beta_deg"].iter().enumerate() {
                if !(0.0..90.0).contains(&v[k]) {
                    return Err(Error::input(
                        name.clone(),
                        i + 1,
                        *c,
                        format!(
                            "{} is outside [0, 90) degrees",
                            starcal_core::error::num_text(v[k])
                        ),
                    ));
                }
            }
            if let Some(what) = starcal_core::ranges::problem("temp_c", v[2]) {
                return Err(Error::input(
                    name.clone(),
                    i + 1,
                    "temp_c",
                    format!("{} is {what}", starcal_core::error::num_text(v[2])),
                ));
            }
            al.push(math::deg2rad(v[0]));
            be.push(math::deg2rad(v[1]));
            te.push(v[2]);
        }
        (al, be, te)
    };
    let (a, rms) = starcal_core::camera::angle::fit(&al, &be, &te, !no_thermal)
        .map_err(|e| in_file(input, e))?;
    let n = al.len() as f64;
    let before = (al
        .iter()
        .zip(&be)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        / n)
        .sqrt();
    if json {
        let names = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];
        let co: Map<String, Value> = names
            .iter()
            .zip(a)
            .map(|(k, v)| ((*k).to_string(), json!(v)))
            .collect();
        outln!(
            "{}",
            pretty(&json!({"samples": al.len(), "coefficients": co,
            "rmse_alpha_minus_beta_deg": {"before": math::rad2deg(before), "after": math::rad2deg(rms)}}))
        );
    } else {
        outln!(
            "{} samples; RMSE of alpha - beta: {:.6} deg before, {:.6} deg after the model",
            al.len(),
            math::rad2deg(before),
            math::rad2deg(rms)
        );
        for (k, v) in a.iter().enumerate() {
            outln!("a{} = {v:.15e}", k + 1);
        }
    }
    Ok(())
}

fn ekf_cmd(
    obs: &Path,
    camera: &Path,
    truth: Option<&Path>,
    q_frac: f64,
    form: FormArg,
    auto_reset: bool,
    max_stars: Option<usize>,
    json: bool,
) -> Result<(), Error> {
    use starcal_core::ekf::{EkfConfig, UpdateForm};
    let (o, cf) = load(obs, camera, None)?;
    let mut cfg = EkfConfig {
        centroid_sigma_rad: cf.noise_px.unwrap_or(0.05) / cf.camera.fx(),
        form: match form {
            FormArg::Joseph => UpdateForm::SequentialJoseph,
            FormArg::Information => UpdateForm::Information,
        },
        auto_reset,
        ..EkfConfig::default()
    };
    cfg.q_sigma = core::array::from_fn(|k| cfg.p0_sigma[k] * q_frac);
    if cf.camera.model != Model::AngleThermal {
        return Err(Error::input(
            camera.display().to_string(),
            0,
            "model",
            format!(
                "is '{}'; the EKF estimates the a1..a7 of model = \"angle_thermal\"",
                cf.camera.model.name()
            ),
        ));
    }
    let run = starcal::filter::run_ekf(&cf.camera, &o, &cfg, max_stars).map_err(|e| match e {
        Error::Input {
            file,
            line,
            field,
            message,
        } if file.is_empty() => Error::Input {
            file: obs.display().to_string(),
            line,
            field,
            message,
        },
        other => in_file(obs, other),
    })?;
    let names = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];
    let errs = match truth {
        Some(t) => Some(
            starcal::filter::attitude_errors(&run, &starcal::filter::read_truth(t)?)
                .map_err(|e| in_file(t, e))?,
        ),
        None => None,
    };
    let nis: f64 = run.frames.iter().map(|f| f.report.nis).sum();
    let pairs: usize = run.frames.iter().map(|f| f.report.pairs_used).sum();
    let divergences = run.frames.iter().filter(|f| f.report.diverged).count();
    let resets = run.frames.iter().filter(|f| f.report.reset).count();
    // what the text must say as well as the JSON
    let mut warnings = Vec::new();
    let untimed = o
        .frame_rows
        .iter()
        .filter(|rows| rows.iter().all(|&i| o.rows[i].temp_c.is_none()))
        .count();
    if untimed > 0 {
        warnings.push(format!(
            "{untimed} of {} frames have no temp_c: they are taken at the camera's t_ref_c = {} C, and the thermal terms a4..a6 are not observed from them",
            o.frame_rows.len(),
            cf.camera.temp_c
        ));
    }
    if divergences > 0 {
        warnings.push(format!(
            "the filter diverged {divergences} times ({resets} covariance resets{}); see --auto-reset",
            if cfg.auto_reset { "" } else { ", --auto-reset is off" }
        ));
    }
    if json {
        let co: Map<String, Value> = names
            .iter()
            .zip(run.a)
            .map(|(k, v)| ((*k).to_string(), json!(v)))
            .collect();
        let sg: Map<String, Value> = names
            .iter()
            .zip(run.sigma)
            .map(|(k, v)| ((*k).to_string(), json!(v)))
            .collect();
        let frames: Vec<Value> = run
            .frames
            .iter()
            .map(|f| {
                let (y, p, r) = f.q.to_ypr();
                json!({"frame": label_json(&f.label), "quaternion": f.q.to_array(), "yaw_deg": math::rad2deg(y),
                    "pitch_deg": math::rad2deg(p), "roll_deg": math::rad2deg(r), "temp_c": f.temp_c,
                    "nis": f.report.nis, "pairs_used": f.report.pairs_used, "pairs_rejected": f.report.pairs_rejected,
                    "stars_rejected": f.report.stars_rejected, "diverged": f.report.diverged, "reset": f.report.reset})
            })
            .collect();
        let mut v = json!({
            "coefficients": co, "sigma": sg, "frames": frames,
            "interstar_rms_arcsec": {"before": run.interstar_before, "after": run.interstar_after},
            "nis_mean_per_pair": nis / pairs.max(1) as f64,
            "divergences": divergences,
            "resets": resets,
            "warnings": warnings,
            "stars_rejected": run.frames.iter().map(|f| f.report.stars_rejected).sum::<usize>(),
        });
        if let Some(e) = errs {
            v["attitude_error_arcsec"] = json!({"total": e[0], "yaw": e[1], "pitch": e[2], "roll": e[3],
                "frames": "RMS over the last 80% of the frames"});
        }
        outln!("{}", pretty(&v));
    } else {
        outln!(
            "starcal ekf: {} frames, {} pairs used; mean NIS per pair {:.3}",
            run.frames.len(),
            pairs,
            nis / pairs.max(1) as f64
        );
        outln!(
            "interstar RMS: {:.4}\" with the initial coefficients, {:.4}\" with the final ones",
            run.interstar_before,
            run.interstar_after
        );
        for (k, n) in names.iter().enumerate() {
            outln!("{n} = {:>22.12e}  ± {:.3e}", run.a[k], run.sigma[k]);
        }
        if let Some(e) = errs {
            outln!("attitude error (RMS over the last 80% of frames): total {:.4}\", yaw {:.4}\", pitch {:.4}\", roll {:.4}\"", e[0], e[1], e[2], e[3]);
        }
        for w in &warnings {
            outln!("warning: {w}");
        }
    }
    Ok(())
}

/// `starcal simulate` output: the OBS.csv text and the truth CSV text.
pub fn simulate_csv(
    camera: &Camera,
    effects: Option<&starcal_core::diagnose::carried::Carried>,
    cat: &Catalog,
    opts: &SimOptions,
    frames: usize,
    stars: usize,
    seed: u64,
) -> Result<(String, String), Error> {
    starcal_core::sim::check_counts(frames, stars)?;
    let mut rng = Rng::new(seed);
    // frames at the effects' reference temperature and time, written when an effect needs them
    let (temp_c, time_s) = effects.map_or(
        (None, None),
        starcal_core::diagnose::carried::Carried::simulation_conditions,
    );
    let mut header = String::from("frame,star,x_px,y_px,ra_deg,dec_deg,mag");
    if temp_c.is_some() {
        header.push_str(",temp_c");
    }
    if time_s.is_some() {
        header.push_str(",time_s");
    }
    let carried = effects.map_or(String::new(), |e| {
        format!(", the camera's effects {}", e.names().join(" + "))
    });
    let mut csv = format!(
        "# simulated by starcal (seed {seed}, noise {} px, Hp <= {}, epoch {}{carried})\n{header}\n",
        opts.noise_px, opts.mag_limit, opts.epoch
    );
    let mut tcsv = String::from("frame,star,x_true_px,y_true_px,q0,q1,q2,q3\n");
    for f in 0..frames {
        let (q, mut st) = random_frame(camera, cat, opts, stars, &mut rng)?;
        if let Some(e) = effects {
            starcal_core::sim::apply_effects(camera, q, &mut st, e, temp_c, time_s)?;
        }
        for s in &st {
            let (ra, dec) = starcal_core::vec_to_radec(&s.inertial);
            let _ = write!(
                csv,
                "{f},{},{:.6},{:.6},{:.9},{:.9},{:.3}",
                s.hip,
                s.observed_px.x,
                s.observed_px.y,
                math::rad2deg(ra),
                math::rad2deg(dec),
                s.mag
            );
            if let Some(t) = temp_c {
                let _ = write!(csv, ",{t}");
            }
            if let Some(t) = time_s {
                let _ = write!(csv, ",{t}");
            }
            csv.push('\n');
            let _ = writeln!(
                tcsv,
                "{f},{},{:.9},{:.9},{:.15},{:.15},{:.15},{:.15}",
                s.hip, s.true_px.x, s.true_px.y, q.w, q.x, q.y, q.z
            );
        }
    }
    Ok((csv, tcsv))
}

fn frame_err(obs: &Path, label: &str, e: &Error) -> Error {
    Error::Input {
        file: obs.display().to_string(),
        line: 0,
        field: format!("frame {label}"),
        message: e.to_string(),
    }
}

/// A calibration with its before/after metrics and the options used.
pub struct CalibReport {
    /// Nominal camera.
    pub nominal: Camera,
    /// Best attitudes with the nominal camera.
    pub before_attitudes: Vec<Quaternion>,
    /// Metrics of the nominal camera.
    pub before: Metrics,
    /// The calibration.
    pub result: CalibResult,
    /// Metrics of the calibrated camera.
    pub after: Metrics,
    /// Options used.
    pub options: CalibOptions,
    /// Rows left out as wrong identifications.
    pub rejected: Vec<io::ObsRow>,
    /// With the robust screen: the 2-D RMS over the accepted stars and over all stars, pixels.
    pub rms_accepted_all: Option<(f64, f64)>,
    /// What the fit may hide ([`calib::fit_warnings`]).
    pub warnings: Vec<String>,
}

/// Calibrates and evaluates before/after ([`calib::calibrate_report`]).
pub fn calibrate_report(
    nominal: &Camera,
    o: &Observations,
    opts: &CalibOptions,
) -> Result<CalibReport, Error> {
    let frames: Vec<Frame> = o.frames();
    Ok(wrap_report(
        nominal,
        opts,
        calib::calibrate_report(nominal, &frames, opts)?,
    ))
}

/// The report of a calibration `result` already made on the frames of `o`
/// ([`calib::report_from`]).
pub fn report_from(
    nominal: &Camera,
    o: &Observations,
    opts: &CalibOptions,
    result: CalibResult,
) -> Result<CalibReport, Error> {
    Ok(wrap_report(
        nominal,
        opts,
        calib::report_from(nominal, &o.frames(), result)?,
    ))
}

fn wrap_report(nominal: &Camera, opts: &CalibOptions, r: calib::Report) -> CalibReport {
    CalibReport {
        nominal: *nominal,
        before_attitudes: r.before_attitudes,
        before: r.before,
        result: r.result,
        after: r.after,
        options: *opts,
        rejected: Vec::new(),
        rms_accepted_all: None,
        warnings: Vec::new(),
    }
}

/// JSON object of a cross-validation (`frame`: the input's frame label; `star`: the star's
/// `star` column or its line, for leave-one-star-out).
pub fn cross_json(cv: &calib::CrossValidation, o: &Observations) -> Value {
    json!({
        "by": cv.by.name(),
        "n_stars": cv.n_stars,
        "n_rejected": cv.n_rejected,
        "rms_x_px": cv.rms_x_px,
        "rms_y_px": cv.rms_y_px,
        "rms_px": cv.rms_px,
        "folds": cv.folds.iter().map(|f| {
            let star = f.star.map(|i| {
                let row = &o.rows[o.frame_rows[f.frame][i]];
                json!({"star": row.star, "line": row.line})
            });
            json!({
                "frame": label_json(&o.frame_labels[f.frame]),
                "held_out_star": star,
                "n_stars": f.n_stars,
                "n_rejected": f.n_rejected,
                "rms_x_px": f.rms_x_px,
                "rms_y_px": f.rms_y_px,
                "rms_px": f.rms_px,
            })
        }).collect::<Vec<_>>(),
    })
}

/// An error of the joint fit: an effect that does not apply names the option.
fn effect_err(obs: &Path, e: Error) -> Error {
    match e {
        Error::InvalidParameter { name, reason } => Error::input(
            "(command line)",
            0,
            "--effects",
            format!("{name}: {reason} ({})", obs.display()),
        ),
        other => in_file(obs, other),
    }
}

fn joint_sigmas(
    j: &starcal_core::diagnose::joint::JointFit,
) -> Vec<(starcal_core::diagnose::Effect, Vec<(String, f64)>)> {
    j.params
        .iter()
        .map(|(e, ps)| (*e, ps.iter().map(|p| (p.name.clone(), p.sigma)).collect()))
        .collect()
}

/// JSON of a joint fit (`calibrate --effects`).
pub fn joint_json(
    j: &starcal_core::diagnose::joint::JointFit,
    cv: Option<&calib::CrossValidation>,
    o: &Observations,
) -> Value {
    let mut v = json!({
        "names": j.effects.iter().map(|e| e.name()).collect::<Vec<_>>(),
        "params": j.params.iter().map(|(e, ps)| json!({
            "effect": e.name(),
            "params": ps.iter().map(|p| json!({"name": p.name, "value": p.value, "sigma": p.sigma})).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "camera": params_json(&j.camera),
        "rms_px": j.rms_px,
        "rms_px_without": j.rms_trusted_px,
        "dispersion": j.dispersion,
        "not_carried": j.not_carried.iter().map(|e| e.name()).collect::<Vec<_>>(),
    });
    if let Some(cv) = cv {
        v["cross_validation"] = cross_json(cv, o);
    }
    v
}

/// Text of a joint fit (`calibrate --effects`).
pub fn joint_text(j: &starcal_core::diagnose::joint::JointFit) -> String {
    let mut t = String::new();
    let names: Vec<&str> = j.effects.iter().map(|e| e.name()).collect();
    let _ = writeln!(
        t,
        "\nwith the effects {} fitted together with the camera: residual RMS per axis {:.4} px (camera alone {:.4} px), chi2/nu {:.3}",
        names.join(" + "),
        j.rms_px,
        j.rms_trusted_px,
        j.dispersion
    );
    for (e, ps) in &j.params {
        let vals: Vec<String> = ps
            .iter()
            .map(|p| format!("{} = {:.4e} +- {:.2e}", p.name, p.value, p.sigma))
            .collect();
        let _ = writeln!(t, "  {}: {}", e.name(), vals.join(", "));
    }
    let _ = writeln!(
        t,
        "  camera: {}",
        Param::ALL
            .into_iter()
            .filter(|p| j.camera.has_param(*p))
            .map(|p| format!("{} = {:.6e}", p.name(), j.camera.get(p)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    t
}

/// The text table of a cross-validation.
pub fn cross_text(cv: &calib::CrossValidation, o: &Observations) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "\ncross-validation, leave one {} out: held-out RMS {:.4} px (x {:.4}, y {:.4}) over {} stars{}",
        if cv.by == calib::HoldOut::Frames { "frame" } else { "star" },
        cv.rms_px,
        cv.rms_x_px,
        cv.rms_y_px,
        cv.n_stars,
        if cv.n_rejected > 0 {
            format!(", {} held-out stars rejected as wrong identifications", cv.n_rejected)
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        t,
        "{:<12} {:<14} {:>6} {:>9} {:>10} {:>10} {:>10}",
        "frame", "held out", "stars", "rejected", "rms px", "rms x", "rms y"
    );
    for f in &cv.folds {
        let held = f.star.map_or_else(
            || String::from("frame"),
            |i| {
                let row = &o.rows[o.frame_rows[f.frame][i]];
                row.star
                    .clone()
                    .unwrap_or_else(|| format!("line {}", row.line))
            },
        );
        let _ = writeln!(
            t,
            "{:<12} {:<14} {:>6} {:>9} {:>10.4} {:>10.4} {:>10.4}",
            o.frame_labels[f.frame],
            held,
            f.n_stars,
            f.n_rejected,
            f.rms_px,
            f.rms_x_px,
            f.rms_y_px
        );
    }
    t
}

impl CalibReport {
    /// The `--json` object of `starcal calibrate`.
    pub fn to_json(&self, o: &Observations) -> Value {
        let r = &self.result;
        let mut sigma = Map::new();
        for p in Param::ALL {
            if r.camera.has_param(p) {
                let s = r
                    .free
                    .iter()
                    .position(|q| *q == p)
                    .map_or(0.0, |i| r.sigma[i]);
                sigma.insert(p.name().into(), json!(s));
            }
        }
        let n = r.free.len();
        let corr: Vec<Vec<f64>> = (0..n)
            .map(|i| r.correlation[i * n..(i + 1) * n].to_vec())
            .collect();
        let frames: Vec<Value> = o
            .frame_labels
            .iter()
            .enumerate()
            .map(|(i, label)| {
                let q = r.attitudes[i];
                let (y, p, rr) = q.to_ypr();
                json!({
                    "frame": label_json(label),
                    "quaternion": q.to_array(),
                    "n_stars": o.frame_rows[i].len(),
                    "yaw_deg": math::rad2deg(y),
                    "pitch_deg": math::rad2deg(p),
                    "roll_deg": math::rad2deg(rr),
                    "attitude_sigma_arcsec": [r.attitude_sigma_arcsec[i].x, r.attitude_sigma_arcsec[i].y, r.attitude_sigma_arcsec[i].z],
                })
            })
            .collect();
        json!({
            "model": r.camera.model.name(),
            "formulation": match self.options.formulation { Formulation::Rodrigues => "rodrigues", Formulation::Euler => "euler" },
            "solver": match self.options.solver { Solver::LevenbergMarquardt => "lm", Solver::GaussNewton => "gn" },
            "quaternion_convention": "scalar-first q_body_from_inertial",
            "params": params_json(&r.camera),
            "nominal": params_json(&self.nominal),
            "sigma": sigma,
            "free": r.free.iter().map(|p| p.name()).collect::<Vec<_>>(),
            "correlation": { "names": r.free.iter().map(|p| p.name()).collect::<Vec<_>>(), "matrix": corr },
            "frames": frames,
            "metrics": { "before": metrics_json(&self.before), "after": metrics_json(&self.after) },
            "sigma0_eq18_arcsec": r.sigma0_eq18 * ARCSEC_PER_RAD,
            "sigma0_arcsec": r.sigma0 * ARCSEC_PER_RAD,
            "noise_px_estimate": r.noise_px_estimate(),
            "dof": r.dof,
            "n_stars": self.after.n_stars,
            "iterations": r.iterations,
            "converged": r.converged,
            "rejected": self.rejected.iter().map(|row| json!({
                "frame": label_json(&row.frame), "star": row.star, "line": row.line,
            })).collect::<Vec<_>>(),
            "n_rejected": self.rejected.len(),
            "warnings": self.warnings,
            "rms_px_all_stars": self.rms_accepted_all.map(|r| r.1),
        })
    }

    /// Human-readable tables.
    pub fn to_text(&self, o: &Observations) -> String {
        let r = &self.result;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "starcal calibrate: {} frame(s), {} stars, model {}, {:?} / {:?}",
            o.frame_labels.len(),
            self.after.n_stars,
            r.camera.model.name(),
            self.options.formulation,
            self.options.solver
        );
        let _ = writeln!(
            t,
            "{} after {} iterations; unit-weight error (eq. 18) {:.4}\"; centroid noise estimate {:.4} px\n",
            if r.converged { "converged" } else { "NOT converged" },
            r.iterations,
            r.sigma0_eq18 * ARCSEC_PER_RAD,
            r.noise_px_estimate()
        );
        for w in &self.warnings {
            let _ = writeln!(t, "warning: {w}");
        }
        if !self.warnings.is_empty() {
            let _ = writeln!(t);
        }
        if !self.rejected.is_empty() {
            let list: Vec<String> = self
                .rejected
                .iter()
                .map(|r| {
                    format!(
                        "frame {} star {} (line {})",
                        r.frame,
                        r.star.as_deref().unwrap_or("-"),
                        r.line
                    )
                })
                .collect();
            let _ = writeln!(
                t,
                "left out as wrong identifications ({} of {} stars): {}",
                list.len(),
                list.len() + self.after.n_stars,
                list.join(", ")
            );
            if let Some((acc, all)) = self.rms_accepted_all {
                let _ = writeln!(
                    t,
                    "residual RMS {acc:.4} px over the accepted stars, {all:.4} px over all the stars the camera images"
                );
            }
            let _ = writeln!(t);
        }
        let _ = writeln!(
            t,
            "{:<10} {:>16} {:>18} {:>12}",
            "parameter", "nominal", "calibrated", "1-sigma"
        );
        for p in Param::ALL {
            if !r.camera.has_param(p) {
                continue;
            }
            let s = r
                .free
                .iter()
                .position(|q| *q == p)
                .map_or_else(|| "fixed".to_string(), |i| format!("{:.4e}", r.sigma[i]));
            let _ = writeln!(
                t,
                "{:<10} {:>16.6e} {:>18.9e} {:>12}",
                p.name(),
                self.nominal.get(p),
                r.camera.get(p),
                s
            );
        }
        let _ = writeln!(t, "\n{:<36} {:>12} {:>12}", "metric", "before", "after");
        type Pick = fn(&Metrics) -> f64;
        let rows: [(&str, Pick); 7] = [
            ("interstar RMS over pairs (\")", |m| m.delta_r_arcsec),
            ("interstar eq. 19, i<j (\")", |m| m.delta_r_eq19_arcsec),
            ("pixel residual RMS (px)", |m| m.rms_px),
            ("mean |dx| (px)", |m| m.mean_abs_x_px),
            ("mean |dy| (px)", |m| m.mean_abs_y_px),
            ("max |dx| (px)", |m| m.max_abs_x_px),
            ("max |dy| (px)", |m| m.max_abs_y_px),
        ];
        for (name, f) in rows {
            let _ = writeln!(
                t,
                "{:<36} {:>12.4} {:>12.4}",
                name,
                f(&self.before),
                f(&self.after)
            );
        }
        let _ = writeln!(t, "\n{:<9} {:>7}  quaternion q_body_from_inertial (scalar first)          sigma x y z (\")", "frame", "stars");
        for (i, label) in o.frame_labels.iter().enumerate() {
            let q = r.attitudes[i];
            let s = r.attitude_sigma_arcsec[i];
            let _ = writeln!(
                t,
                "{:<9} {:>7}  {:>12.9} {:>12.9} {:>12.9} {:>12.9}   {:.2} {:.2} {:.2}",
                label,
                o.frame_rows[i].len(),
                q.w,
                q.x,
                q.y,
                q.z,
                s.x,
                s.y,
                s.z
            );
        }
        if r.free.len() > 1 {
            let n = r.free.len();
            let _ = write!(t, "\ncorrelation\n{:<8}", "");
            for p in &r.free {
                let _ = write!(t, "{:>8}", p.name());
            }
            let _ = writeln!(t);
            for i in 0..n {
                let _ = write!(t, "{:<8}", r.free[i].name());
                for j in 0..n {
                    let _ = write!(t, "{:>8.3}", r.correlation[i * n + j]);
                }
                let _ = writeln!(t);
            }
        }
        t
    }
}
