//! Runs the real `starcal` binary: bad input gives one clear error naming file, line and field,
//! exit code 2 and no panic; good input gives the documented JSON.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

/// The binary under test (for the harness).
const BIN: &str = env!("CARGO_BIN_EXE_starcal");

#[path = "../../../tests/support/harness.rs"]
mod harness;
#[path = "../../../tests/support/scratch.rs"]
mod scratch;
use harness::{bin, expect_error, root, run};
use scratch::Scratch;
use std::path::{Path, PathBuf};

const CAMERA: &str = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\n";

/// `starcal simulate --camera truth --out out --frames F --stars S --seed SEED`, which must succeed.
fn simulate(truth: &Path, out: &Path, frames: usize, stars: usize, seed: u64) {
    let (f, s, seed) = (frames.to_string(), stars.to_string(), seed.to_string());
    let (code, _, err) = run(&[
        "simulate",
        "--camera",
        truth.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--frames",
        &f,
        "--stars",
        &s,
        "--seed",
        &seed,
    ]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn bad_observations() {
    let scr = Scratch::new("cli-bad_observations");
    let cam = scr.file("cam.toml", CAMERA.as_bytes());
    let cam = cam.to_str().unwrap();
    let cases: [(&str, &[u8], &[&str]); 7] = [
        (
            "missing.csv",
            b"frame,x_px,y_px,ra_deg\n0,1,2,3\n",
            &["missing.csv:1", "dec_deg", "missing required column"],
        ),
        (
            "nonnum.csv",
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,100,200,30,40\n0,abc,200,31,40\n",
            &["nonnum.csv:3", "x_px", "not a number"],
        ),
        (
            "nan.csv",
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,100,200,30,40\n0,100,NaN,31,40\n",
            &["nan.csv:3", "y_px", "finite"],
        ),
        (
            "ra.csv",
            b"# c\nframe,x_px,y_px,ra_deg,dec_deg\n0,100,200,361,40\n",
            &["ra.csv:3", "ra_deg", "[0, 360)"],
        ),
        (
            "dec.csv",
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,100,200,30,91\n",
            &["dec.csv:2", "dec_deg"],
        ),
        ("empty.csv", b"", &["empty.csv", "empty"]),
        (
            "offchip.csv",
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,100,2000,30,40\n0,100,200,30,41\n",
            &["offchip.csv:2", "y_px", "outside the detector"],
        ),
    ];
    for (name, content, needles) in cases {
        let p = scr.file(name, content);
        expect_error(
            &["calibrate", p.to_str().unwrap(), "--camera", cam],
            needles,
        );
    }
}

#[test]
fn too_few_stars_and_bad_camera() {
    let scr = Scratch::new("cli-too_few_stars_and_bad_camera");
    let cam = scr.file("cam2.toml", CAMERA.as_bytes());
    let obs = scr.file(
        "few.csv",
        b"frame,x_px,y_px,ra_deg,dec_deg\n0,100,200,37.135975205,79.849185748\n0,300,400,27.847578260,85.251638210\n0,500,600,277.765166018,88.237628239\n0,700,100,114.527720480,81.083482294\n",
    );
    expect_error(
        &[
            "calibrate",
            obs.to_str().unwrap(),
            "--camera",
            cam.to_str().unwrap(),
        ],
        &["few.csv", "too few stars"],
    );
    let bad = scr.file(
        "badmodel.toml",
        format!("{CAMERA}model = \"fisheye\"\n").as_bytes(),
    );
    expect_error(
        &[
            "calibrate",
            obs.to_str().unwrap(),
            "--camera",
            bad.to_str().unwrap(),
        ],
        &["badmodel.toml:6", "model", "unknown model"],
    );
    let nof = scr.file(
        "nof.toml",
        b"width = 1024\nheight = 1024\nx0_px = 512\ny0_px = 512\n",
    );
    expect_error(
        &[
            "calibrate",
            obs.to_str().unwrap(),
            "--camera",
            nof.to_str().unwrap(),
        ],
        &["nof.toml", "f_px", "missing"],
    );
    // unknown --model value: clap's usage error, also exit 2
    let (code, _, err) = run(&[
        "calibrate",
        obs.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--model",
        "fisheye",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("fisheye") && !err.contains("panicked"));
    expect_error(
        &[
            "calibrate",
            "/nonexistent/obs.csv",
            "--camera",
            cam.to_str().unwrap(),
        ],
        &["/nonexistent/obs.csv", "cannot read"],
    );
}

#[test]
fn calibrate_zy3_json_contract() {
    let r = root();
    let (code, out, err) = run(&[
        "calibrate",
        r.join("data/zy3/obs.csv").to_str().unwrap(),
        "--camera",
        r.join("data/zy3/camera.toml").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["f_px", "x0_px", "y0_px", "k1", "k2", "k3"] {
        assert!(v["params"][k].is_f64(), "params.{k}");
        assert!(v["sigma"][k].as_f64().unwrap() > 0.0, "sigma.{k}");
    }
    let f = &v["frames"][0];
    assert_eq!(f["frame"], 0);
    assert_eq!(f["n_stars"], 15);
    let q: Vec<f64> = f["quaternion"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12 && q[0] >= 0.0);
    for when in ["before", "after"] {
        for k in [
            "delta_r_arcsec",
            "delta_r_eq19_arcsec",
            "rms_px",
            "mean_abs_x_px",
            "mean_abs_y_px",
            "max_abs_x_px",
            "max_abs_y_px",
        ] {
            assert!(v["metrics"][when][k].is_f64(), "metrics.{when}.{k}");
        }
    }
    let after = v["metrics"]["after"]["delta_r_eq19_arcsec"]
        .as_f64()
        .unwrap();
    assert!((after - 2.376).abs() < 0.05, "{after}");
    assert!(v["converged"].as_bool().unwrap());
    assert!(v["iterations"].as_u64().unwrap() >= 1);
    // human tables too
    let (code, out, _) = run(&[
        "calibrate",
        r.join("data/zy3/obs.csv").to_str().unwrap(),
        "--camera",
        r.join("data/zy3/camera.toml").to_str().unwrap(),
        "--model",
        "brown",
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("p1") && out.contains("s2") && out.contains("interstar"));
}

/// `simulate --synthetic`: exactly the stars asked for in each frame (more than the catalog has
/// in any field), numbered 1..N, said in the header, and a calibration recovers the truth.
#[test]
fn synthetic_fields_are_dense_and_calibrate() {
    let scr = Scratch::new("cli-synthetic_fields_are_dense_and_calibrate");
    let cam = scr.file(
        "syncam.toml",
        format!("{CAMERA}k1 = 3e-8\nnoise_px = 0.05\n").as_bytes(),
    );
    let nominal = scr.file("synnominal.toml", CAMERA.as_bytes());
    let dir = scr.path().to_path_buf();
    let obs = dir.join("synthetic.csv");
    let (code, _, err) = run(&[
        "simulate",
        "--camera",
        cam.to_str().unwrap(),
        "--out",
        obs.to_str().unwrap(),
        "--frames",
        "2",
        "--stars",
        "3000",
        "--synthetic",
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&obs).unwrap();
    assert!(
        text.starts_with("# simulated by starcal")
            && text.lines().next().unwrap().contains("synthetic")
    );
    let rows: Vec<&str> = text.lines().skip(2).collect();
    assert_eq!(rows.len(), 6000);
    assert!(rows[2999].starts_with("0,3000,") && rows[3000].starts_with("1,1,"));
    let (code, out, err) = run(&[
        "calibrate",
        obs.to_str().unwrap(),
        "--camera",
        nominal.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let k1 = v["params"]["k1"].as_f64().unwrap();
    let s1 = v["sigma"]["k1"].as_f64().unwrap();
    assert!((k1 - 3e-8).abs() < 5.0 * s1 && s1 < 1e-9, "{k1} +- {s1}");
}

#[test]
fn simulate_then_calibrate_and_attitude() {
    let scr = Scratch::new("cli-simulate_then_calibrate_and_attitude");
    let cam = scr.file(
        "simcam.toml",
        format!("{CAMERA}k1 = 3e-8\nnoise_px = 0.05\n").as_bytes(),
    );
    let nominal = scr.file("nominal.toml", CAMERA.as_bytes());
    let dir = scr.path().to_path_buf();
    let obs = dir.join("sim.csv");
    simulate(&cam, &obs, 3, 20, 5);
    let first = std::fs::read(&obs).unwrap();
    run(&[
        "simulate",
        "--camera",
        cam.to_str().unwrap(),
        "--out",
        obs.to_str().unwrap(),
        "--frames",
        "3",
        "--stars",
        "20",
        "--seed",
        "5",
    ]);
    assert_eq!(
        first,
        std::fs::read(&obs).unwrap(),
        "same seed, same output"
    );
    let (code, out, err) = run(&[
        "calibrate",
        obs.to_str().unwrap(),
        "--camera",
        nominal.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!((v["params"]["k1"].as_f64().unwrap() - 3e-8).abs() < 3e-9);
    assert_eq!(v["frames"].as_array().unwrap().len(), 3);
    let (code, out, _) = run(&[
        "attitude",
        obs.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["frames"].as_array().unwrap().len(), 3);
}

#[test]
fn lens_trace_defaults_to_the_lens_reference_temperature() {
    // the published Double Gauss is specified at 20 C: without --temp-c it is traced there
    let lens = root().join("data/lens/double_gauss_28.toml");
    let (code, out, err) = run(&[
        "lens",
        "trace",
        lens.to_str().unwrap(),
        "--alpha-deg",
        "0,5",
    ]);
    assert_eq!(code, 0, "{err}");
    let temps: Vec<&str> = out
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(temps, ["20", "20"], "{out}");
}

#[test]
fn lens_trace_fit_scenario_and_ekf() {
    let scr = Scratch::new("cli-lens_trace_fit_scenario_and_ekf");
    let r = root();
    let lens = r.join("data/lens/sxg_double_gauss_45.toml");
    let (code, out, err) = run(&[
        "lens",
        "trace",
        lens.to_str().unwrap(),
        "--alpha-deg",
        "0,5,10",
        "--temp-c",
        "0,-50",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(out.lines().count(), 7, "{out}");
    assert!(out.starts_with("alpha_deg,temp_c,x_mm,y_mm,h_mm,beta_deg"));
    let (code, out, _) = run(&["fit-angle-model", lens.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["coefficients"]["a3"].as_f64().unwrap() > 0.9);
    let dir = scr.path().join("geo");
    let (code, _, err) = run(&[
        "scenario",
        "geo",
        "--out",
        dir.to_str().unwrap(),
        "--lens",
        lens.to_str().unwrap(),
        "--stride",
        "20",
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = run(&[
        "ekf",
        dir.join("obs.csv").to_str().unwrap(),
        "--camera",
        dir.join("camera.toml").to_str().unwrap(),
        "--truth",
        dir.join("truth.csv").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["a1", "a2", "a3", "a4", "a5", "a6", "a7"] {
        assert!(
            v["coefficients"][k].is_f64() && v["sigma"][k].as_f64().unwrap() > 0.0,
            "{k}"
        );
    }
    let f0 = &v["frames"][0];
    for k in ["frame", "quaternion", "yaw_deg", "pitch_deg", "roll_deg"] {
        assert!(!f0[k].is_null(), "{k}");
    }
    assert!(
        v["interstar_rms_arcsec"]["after"].as_f64().unwrap()
            < v["interstar_rms_arcsec"]["before"].as_f64().unwrap()
    );
    for k in ["total", "yaw", "pitch", "roll"] {
        assert!(v["attitude_error_arcsec"][k].as_f64().unwrap() > 0.0, "{k}");
    }
    // frames denser than the filter's 32 stars (a 25-degree tracker sees 77-90): every star in
    // interleaved groups, or --max-stars of them
    let dense = scr.path().join("geo40");
    let (code, _, err) = run(&[
        "scenario",
        "geo",
        "--out",
        dense.to_str().unwrap(),
        "--lens",
        lens.to_str().unwrap(),
        "--stride",
        "40",
        "--stars",
        "40",
    ]);
    assert_eq!(code, 0, "{err}");
    let (o, c) = (dense.join("obs.csv"), dense.join("camera.toml"));
    let (o, c) = (o.to_str().unwrap(), c.to_str().unwrap());
    let pairs = |args: &[&str]| -> u64 {
        let (code, out, err) = run(args);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let f0 = &v["frames"][0];
        f0["pairs_used"].as_u64().unwrap() + f0["pairs_rejected"].as_u64().unwrap()
    };
    // 40 stars: two groups of 20, 2 x 190 pairs; 12 well-spread stars: 66 pairs
    assert_eq!(pairs(&["ekf", o, "--camera", c, "--json"]), 380);
    assert_eq!(
        pairs(&["ekf", o, "--camera", c, "--json", "--max-stars", "12"]),
        66
    );
    expect_error(
        &["ekf", o, "--camera", c, "--max-stars", "1"],
        &["--max-stars"],
    );
    // the EKF needs the angle model
    let cam = scr.file("radial.toml", CAMERA.as_bytes());
    expect_error(
        &[
            "ekf",
            dir.join("obs.csv").to_str().unwrap(),
            "--camera",
            cam.to_str().unwrap(),
        ],
        &["angle_thermal"],
    );
}

#[test]
fn diagnose_json_contract_report_and_errors() {
    let scr = Scratch::new("cli-diagnose_json_contract_report_and_errors");
    let r = root();
    let obs = r.join("data/zy3/obs.csv");
    let cam = r.join("data/zy3/camera.toml");
    let (o, c) = (obs.to_str().unwrap(), cam.to_str().unwrap());
    // the trusted simulation needs a noise: the camera file has none
    expect_error(
        &["diagnose", o, "--camera", c],
        &["camera.toml", "noise_px"],
    );
    expect_error(
        &[
            "diagnose",
            o,
            "--camera",
            c,
            "--noise-px",
            "0.05",
            "--effects",
            "coma",
        ],
        &["--effects", "coma", "thin_prism"],
    );
    expect_error(
        &["diagnose", o, "--camera", c, "--noise-px=-1"],
        &["--noise-px"],
    );
    let bad_cam = scr.file(
        "diag_cam.toml",
        format!("{CAMERA}noise_px = 0.05\nfree = [\"f_px\", \"zz\"]\n").as_bytes(),
    );
    expect_error(
        &["diagnose", o, "--camera", bad_cam.to_str().unwrap()],
        &["diag_cam.toml:7", "free", "zz"],
    );
    let dir = scr.path().join("diag");
    let (code, out, err) = run(&[
        "diagnose",
        o,
        "--camera",
        c,
        "--noise-px",
        "0.05",
        "--json",
        "--report",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    // a rerun into starcal's own report folder replaces its files; a folder of the user's that
    // holds files is written into only with --force, and never the folder of an input
    assert!(dir.join(".starcal-output").exists());
    let report_into = |d: &std::path::Path| {
        [
            "diagnose",
            o,
            "--camera",
            c,
            "--noise-px",
            "0.05",
            "--stability",
            "0",
            "--report",
            d.to_str().unwrap(),
        ]
        .map(String::from)
    };
    fn refs(a: &[String]) -> Vec<&str> {
        a.iter().map(String::as_str).collect()
    }
    let (code, _, err) = run(&refs(&report_into(&dir)));
    assert_eq!(code, 0, "{err}");
    let mine = dir.with_extension("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "keep").unwrap();
    let theirs = report_into(&mine);
    expect_error(&refs(&theirs), &["not empty", "--force"]);
    assert!(!mine.join("index.html").exists());
    let mut forced = refs(&theirs);
    forced.push("--force");
    let (code, _, err) = run(&forced);
    assert_eq!(code, 0, "{err}");
    assert!(mine.join("index.html").exists());
    assert_eq!(
        std::fs::read_to_string(mine.join("notes.txt")).unwrap(),
        "keep"
    );
    let beside_input = std::path::Path::new(o).parent().unwrap().to_path_buf();
    expect_error(
        &[refs(&report_into(&beside_input)), vec!["--force"]].concat(),
        &["holds an input"],
    );
    let _ = std::fs::remove_dir_all(&mine);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["significant", "chi2_dof_real", "chi2_dof_sim", "p_value"] {
        assert!(
            v["gap"][k].is_boolean() || v["gap"][k].is_number(),
            "gap.{k}"
        );
    }
    assert!(v["where"].is_array());
    let effects = v["effects"].as_array().unwrap();
    assert_eq!(effects.len(), starcal_core::diagnose::Effect::ALL.len());
    for e in effects {
        for k in [
            "name",
            "held_out_rms_px",
            "held_out_improvement",
            "delta_bic",
            "params",
        ] {
            assert!(e.get(k).is_some(), "effects[].{k}");
        }
    }
    for k in [
        "effects",
        "gap_before",
        "gap_after_held_out",
        "shrink_fraction",
        "shrink_fraction_structured",
        "noise_excess",
        "noise_excess_sigma",
        "summary",
        "tentative",
        "overfit",
    ] {
        assert!(v["verdict"].get(k).is_some(), "verdict.{k}");
    }
    // effects whose inputs are missing are listed with the reason
    let skipped = v["skipped"].as_array().unwrap();
    for (name, why) in [
        ("thermal_focal", "temp_c"),
        ("atmospheric_refraction", "three or more frames"),
        ("noise_vs_magnitude", "mag"),
    ] {
        let s = skipped
            .iter()
            .find(|s| s["name"] == name)
            .unwrap_or_else(|| panic!("{name} not skipped"));
        assert!(s["reason"].as_str().unwrap().contains(why), "{s}");
    }
    // the noise that is left, in words
    let summary = v["verdict"]["summary"].to_string();
    assert!(
        summary.contains(
            "the centroid noise is 0.125 +- 0.019 px, not the 0.05 px the camera file says"
        ),
        "{summary}"
    );
    // 15 stars with 0.05 px assumed: the gap is the centroid noise (the paper's explanation)
    assert_eq!(v["gap"]["significant"], true);
    assert_eq!(
        v["verdict"]["effects"],
        serde_json::json!(["centroid_noise"])
    );
    let s = v["verdict"]["params"][0]["params"][0]["value"]
        .as_f64()
        .unwrap();
    assert!((s - 0.125).abs() < 0.01, "{s}");
    for f in [
        "index.html",
        "quiver.png",
        "radial.png",
        "ranking.png",
        "diagnosis.json",
    ] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    assert!(html.contains("centroid_noise") && html.contains("<img src=\"quiver.png\""));
}

#[test]
fn calibrate_leaves_out_wrong_identifications_by_line() {
    let scr = Scratch::new("cli-calibrate_leaves_out_wrong_identifications_by_line");
    let cam = scr.file(
        "robcam.toml",
        format!("{CAMERA}k1 = 3e-8\nnoise_px = 0.05\n").as_bytes(),
    );
    let nominal = scr.file("robnominal.toml", CAMERA.as_bytes());
    let dir = scr.path().to_path_buf();
    let obs = dir.join("rob.csv");
    let (code, _, err) = run(&[
        "simulate",
        "--camera",
        cam.to_str().unwrap(),
        "--out",
        obs.to_str().unwrap(),
        "--frames",
        "4",
        "--stars",
        "20",
        "--seed",
        "8",
    ]);
    assert_eq!(code, 0, "{err}");
    // move three stars' catalog positions by 0.4 deg in declination (wrong identifications)
    let text = std::fs::read_to_string(&obs).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let header = lines.iter().position(|l| l.starts_with("frame")).unwrap();
    let bad = [header + 3, header + 30, header + 61];
    for &l in &bad {
        let mut f: Vec<String> = lines[l].split(',').map(String::from).collect();
        let dec: f64 = f[5].parse().unwrap();
        f[5] = format!("{}", if dec > 80.0 { dec - 0.4 } else { dec + 0.4 });
        lines[l] = f.join(",");
    }
    let dirty = dir.join("rob_dirty.csv");
    std::fs::write(&dirty, lines.join("\n") + "\n").unwrap();
    let (code, out, err) = run(&[
        "calibrate",
        dirty.to_str().unwrap(),
        "--camera",
        nominal.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mut got: Vec<u64> = v["rejected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["line"].as_u64().unwrap())
        .collect();
    got.sort_unstable();
    let want: Vec<u64> = bad.iter().map(|&l| (l + 1) as u64).collect();
    assert_eq!(got, want);
    assert!((v["params"]["k1"].as_f64().unwrap() - 3e-8).abs() < 3e-9);
    // without the screening the wrong stars ruin the fit
    let (_, out, _) = run(&[
        "calibrate",
        dirty.to_str().unwrap(),
        "--camera",
        nominal.to_str().unwrap(),
        "--json",
        "--no-robust",
    ]);
    let p: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(p["rejected"].as_array().unwrap().is_empty());
    // QUEST per frame finds the same stars
    let (code, out, _) = run(&[
        "attitude",
        dirty.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0);
    let a: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mut lines: Vec<u64> = a["frames"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| {
            f["rejected"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["line"].as_u64().unwrap())
        })
        .collect();
    lines.sort_unstable();
    assert_eq!(lines, want);
    assert!(
        p["metrics"]["after"]["rms_px"].as_f64().unwrap()
            > 5.0 * v["metrics"]["after"]["rms_px"].as_f64().unwrap()
    );
}

/// The README's table of hostile inputs: every row is checked here.
#[test]
fn hostile_inputs_table() {
    let scr = Scratch::new("cli-hostile_inputs_table");
    let r = root();
    let cam = r.join("data/zy3/camera.toml");
    let c = cam.to_str().unwrap();
    let zy3 = std::fs::read_to_string(r.join("data/zy3/obs.csv")).unwrap();
    let lines: Vec<&str> = zy3.lines().collect();
    let h = lines.iter().position(|l| l.starts_with("frame")).unwrap();
    let cols: Vec<&str> = lines[h].split(',').collect();
    let body: Vec<Vec<String>> = lines[h + 1..]
        .iter()
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    let write = |name: &str, rows: &[Vec<String>]| {
        let mut t = lines[..=h].join("\n");
        for row in rows {
            t.push('\n');
            t.push_str(&row.join(","));
        }
        t.push('\n');
        scr.file(name, t.as_bytes())
    };
    let col = |n: &str| cols.iter().position(|c| *c == n).unwrap();
    let set = |k: usize, c: usize, v: &str| {
        let mut b = body.clone();
        b[k][c] = v.to_string();
        b
    };
    // (file, expected fragments) for `starcal calibrate`
    let mut dup = body.clone();
    dup.push(body[3].clone());
    let mut rad = body.clone();
    for row in &mut rad {
        for c in [col("ra_deg"), col("dec_deg")] {
            let v: f64 = row[c].parse().unwrap();
            row[c] = format!("{}", v.to_radians());
        }
    }
    let cases: Vec<(PathBuf, Vec<&str>)> = vec![
        (
            scr.file("h_empty.csv", b""),
            vec!["h_empty.csv", "empty file"],
        ),
        (
            scr.file("h_header.csv", lines[h].as_bytes()),
            vec!["no observation rows"],
        ),
        (
            scr.file(
                "h_one.csv",
                format!("{}\n{}\n", lines[h], lines[h + 1]).as_bytes(),
            ),
            vec!["h_one.csv:2", "frame", "at least 2"],
        ),
        (
            write("h_dup.csv", &dup),
            vec!["h_dup.csv:", "x_px", "already on line"],
        ),
        (
            write("h_nan.csv", &set(2, col("x_px"), "NaN")),
            vec!["x_px", "not a finite number"],
        ),
        (
            write("h_inf.csv", &set(2, col("y_px"), "-inf")),
            vec!["y_px", "not a finite number"],
        ),
        (
            write("h_huge.csv", &set(2, col("x_px"), "1e300")),
            vec!["1e300", "outside the detector"],
        ),
        (write("h_rad.csv", &rad), vec!["ra_deg", "radians"]),
        (
            scr.file("h_trunc.csv", &zy3.as_bytes()[..zy3.len() - 25]),
            vec!["h_trunc.csv:", "fields"],
        ),
        (
            scr.file(
                "h_utf8.csv",
                &[
                    zy3.as_bytes()[..200].to_vec(),
                    vec![0xff, 0xfe],
                    zy3.as_bytes()[200..].to_vec(),
                ]
                .concat(),
            ),
            vec!["not valid UTF-8"],
        ),
    ];
    for (path, needles) in &cases {
        expect_error(
            &["calibrate", path.to_str().unwrap(), "--camera", c],
            needles,
        );
        expect_error(
            &[
                "diagnose",
                path.to_str().unwrap(),
                "--camera",
                c,
                "--noise-px",
                "0.05",
            ],
            needles,
        );
    }
    // stars on a line (a great circle through the boresight): QUEST still answers, the
    // calibration says why it cannot
    let mut t = String::from("frame,x_px,y_px,ra_deg,dec_deg\n");
    for k in 0..15 {
        let x = 100.0 + 55.0 * f64::from(k);
        let v = [(512.0 - x) / 2886.5, 0.0, 1.0_f64];
        let n = (v[0] * v[0] + 1.0).sqrt();
        let ra = (v[1] / n).atan2(v[0] / n).to_degrees().rem_euclid(360.0);
        let dec = (v[2] / n).asin().to_degrees();
        t.push_str(&format!("0,{x},512,{ra},{dec}\n"));
    }
    let line = scr.file("h_line.csv", t.as_bytes());
    expect_error(
        &["calibrate", line.to_str().unwrap(), "--camera", c],
        &["stars on a line", "--fix"],
    );
    let (code, _, err) = run(&["attitude", line.to_str().unwrap(), "--camera", c]);
    assert_eq!(code, 0, "{err}");
    // a frame of 10^5 stars (pinhole images of random directions): calibrated and solved, the
    // interstar statistic from a sample of the 5 x 10^9 pairs
    let mut t = String::from("frame,x_px,y_px,ra_deg,dec_deg\n");
    let mut state = 12345u64;
    // a random pixel with the catalog direction of its pinhole image, as `x,y,ra,dec`
    let mut star = || {
        let mut uni = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (x, y) = (1.0 + 1022.0 * uni(), 1.0 + 1022.0 * uni());
        let v = [(512.0 - x) / 2886.5, (512.0 - y) / 2886.5, 1.0_f64];
        let n = (v[0] * v[0] + v[1] * v[1] + 1.0).sqrt();
        let ra = (v[1] / n).atan2(v[0] / n).to_degrees().rem_euclid(360.0);
        let dec = (v[2] / n).asin().to_degrees();
        format!("{x},{y},{ra},{dec}")
    };
    for _ in 0..100_000 {
        t.push_str(&format!("0,{}\n", star()));
    }
    let big = scr.file("h_big.csv", t.as_bytes());
    let (code, out, err) = run(&["calibrate", big.to_str().unwrap(), "--camera", c, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["n_stars"], 100_000);
    assert!(v["metrics"]["after"]["delta_r_arcsec"].as_f64().unwrap() < 1e-3);
    let (code, _, err) = run(&["attitude", big.to_str().unwrap(), "--camera", c]);
    assert_eq!(code, 0, "{err}");
    // 10^5 frames of 3 stars (a long on-orbit record): every frame read and solved (frame labels
    // are indexed; a scan of the earlier labels per row took 66 s here)
    let mut t = String::from("frame,x_px,y_px,ra_deg,dec_deg\n");
    for k in 0..100_000 {
        for _ in 0..3 {
            t.push_str(&format!("img{k},{}\n", star()));
        }
    }
    let long = scr.file("h_long.csv", t.as_bytes());
    let (code, out, err) = run(&["attitude", long.to_str().unwrap(), "--camera", c]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("img99999 ") && out.contains("img0 "),
        "{}",
        &out[..200]
    );
    let (code, out, err) = run(&["calibrate", long.to_str().unwrap(), "--camera", c, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["n_stars"], 300_000);
}

/// The diagnosis on another sensor: a 2048 x 1536 detector with an off-centre principal point
/// and a 60 deg field, truth with a thin prism, trusted radial model with x0, y0 free. chi2/dof
/// is only about 1.03, not significant by the omnibus test, but the prism is named (with
/// decentering as the alternative that a free principal point cannot separate from it) and its
/// parameters are recovered.
#[test]
fn diagnose_another_sensor() {
    let scr = Scratch::new("cli-diagnose_another_sensor");
    let truth = scr.file(
        "wide_truth.toml",
        b"model = \"brown\"\nwidth = 2048\nheight = 1536\nf_px = 1800\nx0_px = 1030\ny0_px = 760\nk1 = -2e-8\ns1 = 8e-8\ns2 = -5e-8\nnoise_px = 0.08\n",
    );
    let trusted = scr.file(
        "wide_trusted.toml",
        b"model = \"radial3\"\nwidth = 2048\nheight = 1536\nf_px = 1800\nx0_px = 1024\ny0_px = 768\nnoise_px = 0.08\n",
    );
    let dir = scr.path().to_path_buf();
    let obs = dir.join("wide.csv");
    simulate(&truth, &obs, 30, 40, 11);
    let (code, out, err) = run(&[
        "diagnose",
        obs.to_str().unwrap(),
        "--camera",
        trusted.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    // `significant` is the omnibus test; the effect it missed has its own field
    assert_eq!(v["gap"]["omnibus_significant"], false);
    assert_eq!(v["gap"]["significant"], false);
    assert_eq!(v["gap"]["effect_beyond_omnibus"], true);
    assert_eq!(v["verdict"]["effects"], serde_json::json!(["thin_prism"]));
    assert_eq!(
        v["verdict"]["steps"][0]["alternatives"],
        serde_json::json!(["decentering"])
    );
    let p = &v["verdict"]["params"][0]["params"];
    for (k, want) in [(0usize, 8e-8), (1, -5e-8)] {
        let (val, sig) = (
            p[k]["value"].as_f64().unwrap(),
            p[k]["sigma"].as_f64().unwrap(),
        );
        assert!((val - want).abs() < 4.0 * sig, "{val} +- {sig} vs {want}");
    }
}

/// `calibrate --cross-validate`: leave-one-star-out on the single ZY-3 frame, leave-one-frame-out
/// on a real group, and a clear error for anything else.
#[test]
fn calibrate_cross_validates() {
    let r = root();
    let (o, c) = (r.join("data/zy3/obs.csv"), r.join("data/zy3/camera.toml"));
    let (o, c) = (o.to_str().unwrap(), c.to_str().unwrap());
    let (code, out, err) = run(&[
        "calibrate",
        o,
        "--camera",
        c,
        "--json",
        "--cross-validate",
        "stars",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let cv = &v["cross_validation"];
    assert_eq!(cv["by"], "stars");
    assert_eq!(cv["folds"].as_array().unwrap().len(), 15);
    let rms = cv["rms_px"].as_f64().unwrap();
    // 15 stars, 9 unknowns: the held-out stars are predicted well beyond the fit's 0.12 px
    assert!(
        rms > v["metrics"]["after"]["rms_px"].as_f64().unwrap() && rms < 0.3,
        "{rms}"
    );
    assert!(cv["folds"][0]["held_out_star"]["line"].is_number());
    let (code, text, _) = run(&["calibrate", o, "--camera", c, "--cross-validate", "stars"]);
    assert_eq!(code, 0);
    assert!(
        text.contains("cross-validation, leave one star out: held-out RMS"),
        "{text}"
    );
    expect_error(
        &["calibrate", o, "--camera", c, "--cross-validate", "frames"],
        &["two or more frames"],
    );
    expect_error(
        &["calibrate", o, "--camera", c, "--cross-validate", "folds"],
        &["--cross-validate", "folds"],
    );
    let g = r.join("data/real/openstartracker/sci");
    let (go, gc) = (g.join("obs.csv"), g.join("camera.toml"));
    let (code, out, err) = run(&[
        "calibrate",
        go.to_str().unwrap(),
        "--camera",
        gc.to_str().unwrap(),
        "--json",
        "--cross-validate",
        "frames",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["cross_validation"]["folds"].as_array().unwrap().len(), 18);
    assert_eq!(v["cross_validation"]["n_stars"], 210);
    assert!(v["cross_validation"]["folds"][0]["held_out_star"].is_null());
}

/// A star whose catalog direction lies far outside the field (a gross wrong identification) is
/// left out by line, not a failure: `calibrate` rejects it, `diagnose` excludes it, `attitude`
/// screens it; with `--no-robust` the error names a line.
#[test]
fn a_gross_misidentification_is_left_out_not_fatal() {
    let scr = Scratch::new("cli-a_gross_misidentification_is_left_out_not_fatal");
    let truth = scr.file(
        "gross_truth.toml",
        format!("{CAMERA}k1 = 3e-8\nnoise_px = 0.05\n").as_bytes(),
    );
    let nominal = scr.file(
        "gross_nominal.toml",
        format!("{CAMERA}noise_px = 0.05\n").as_bytes(),
    );
    let dir = scr.path().to_path_buf();
    let obs = dir.join("gross.csv");
    simulate(&truth, &obs, 5, 20, 3);
    let mut text = std::fs::read_to_string(&obs).unwrap();
    text.push_str("3,99,600.0,700.4,0.0,8.58,5.0\n");
    let line = text.lines().count();
    std::fs::write(&obs, &text).unwrap();
    let (o, c) = (obs.to_str().unwrap(), nominal.to_str().unwrap());
    let (code, out, err) = run(&["calibrate", o, "--camera", c, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        v["rejected"],
        serde_json::json!([{"frame": 3, "star": "99", "line": line}])
    );
    assert_eq!(v["n_rejected"], 1);
    let (_, text, _) = run(&["calibrate", o, "--camera", c]);
    assert!(
        text.contains("left out as wrong identifications (1 of 101 stars)"),
        "{text}"
    );
    assert!(text.contains("over the accepted stars"), "{text}");
    let (code, out, err) = run(&["diagnose", o, "--camera", c, "--json", "--stability", "0"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["excluded"], serde_json::json!(["3/99"]));
    assert_eq!(v["verdict"]["effects"], serde_json::json!([]));
    let (code, _, err) = run(&["attitude", o, "--camera", c]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run(&["calibrate", o, "--camera", c, "--no-robust"]);
    if code != 0 {
        assert_eq!(code, 2);
        assert!(
            err.contains("gross.csv:") && err.contains("field 'ra_deg'"),
            "{err}"
        );
    }
}

/// A fit that does not fit its frames says so: pixels 6 % shorter in y calibrated as square
/// give a residual far above the camera file's noise_px, with a warning in the text and in
/// `warnings`; the non-square camera recovers the truth to its noise with none, and its
/// cross-validated RMS equals its fit RMS within the noise.
#[test]
fn a_fit_that_does_not_fit_warns() {
    let scr = Scratch::new("cli-a_fit_that_does_not_fit_warns");
    let truth = scr.file(
        "ns_truth.toml",
        b"width = 1024\nheight = 1024\nf_px = 2886.5\nfy_px = 2700\nx0_px = 512\ny0_px = 512\nk1 = 3e-8\nnoise_px = 0.1\n",
    );
    let square = scr.file(
        "ns_square.toml",
        b"width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nnoise_px = 0.1\n",
    );
    let nonsq = scr.file(
        "ns_nonsquare.toml",
        b"width = 1024\nheight = 1024\nf_px = 2886.5\nfy_px = 2886.5\nx0_px = 512\ny0_px = 512\nnoise_px = 0.1\n",
    );
    let dir = scr.path().to_path_buf();
    let obs = dir.join("ns.csv");
    simulate(&truth, &obs, 10, 30, 4);
    let o = obs.to_str().unwrap();
    let (code, out, err) = run(&[
        "calibrate",
        o,
        "--camera",
        square.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let w = v["warnings"].as_array().unwrap();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(w[0]
        .as_str()
        .unwrap()
        .contains("times the camera file's noise_px"));
    let (_, text, _) = run(&["calibrate", o, "--camera", square.to_str().unwrap()]);
    assert!(text.contains("warning: the residual RMS"), "{text}");
    let (code, out, err) = run(&[
        "calibrate",
        o,
        "--camera",
        nonsq.to_str().unwrap(),
        "--json",
        "--cross-validate",
        "frames",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["warnings"], serde_json::json!([]));
    let fy = v["params"]["fy_px"].as_f64().unwrap();
    let k1 = v["params"]["k1"].as_f64().unwrap();
    assert!(
        (fy - 2700.0).abs() < 4.0 * v["sigma"]["fy_px"].as_f64().unwrap(),
        "{fy}"
    );
    assert!(
        (k1 - 3e-8).abs() < 4.0 * v["sigma"]["k1"].as_f64().unwrap(),
        "{k1}"
    );
    let fit = v["metrics"]["after"]["rms_px"].as_f64().unwrap();
    let cv = v["cross_validation"]["rms_px"].as_f64().unwrap();
    // per axis 0.1 px of noise; the held-out frames within a few per cent of the fit
    assert!((fit / 2f64.sqrt() - 0.1).abs() < 0.01, "{fit}");
    assert!(cv >= fit && cv < 1.1 * fit, "{cv} vs {fit}");
    // an on-orbit head's fy/fx = 0.52 with radial distortion in field angle: recovered to the
    // noise from a nominal 3 % off, the held-out RMS the fit's within the noise
    let truth = scr.file(
        "ns52_truth.toml",
        b"width = 1024\nheight = 1024\nf_px = 2886.5\nfy_px = 1501.0\nx0_px = 512\ny0_px = 512\nk1 = 3e-8\nnoise_px = 0.1\n",
    );
    let nominal = scr.file(
        "ns52_nominal.toml",
        b"width = 1024\nheight = 1024\nf_px = 2886.5\nfy_px = 1550.0\nx0_px = 512\ny0_px = 512\nnoise_px = 0.1\n",
    );
    let obs = dir.join("ns52.csv");
    simulate(&truth, &obs, 10, 30, 8);
    let (code, out, err) = run(&[
        "calibrate",
        obs.to_str().unwrap(),
        "--camera",
        nominal.to_str().unwrap(),
        "--json",
        "--cross-validate",
        "frames",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["warnings"], serde_json::json!([]));
    // the centroid noise the residuals mean, in pixels of either axis (not in x pixels)
    let est = v["noise_px_estimate"].as_f64().unwrap();
    assert!((est / 0.1 - 1.0).abs() < 0.1, "{est}");
    for (name, value) in [("fy_px", 1501.0), ("k1", 3e-8), ("f_px", 2886.5)] {
        let (got, sg) = (
            v["params"][name].as_f64().unwrap(),
            v["sigma"][name].as_f64().unwrap(),
        );
        assert!((got - value).abs() < 4.0 * sg, "{name}: {got} +- {sg}");
    }
    let fit = v["metrics"]["after"]["rms_px"].as_f64().unwrap();
    let cv = v["cross_validation"]["rms_px"].as_f64().unwrap();
    assert!((fit / 2f64.sqrt() - 0.1).abs() < 0.01, "{fit}");
    assert!(cv >= fit && cv < 1.1 * fit, "{cv} vs {fit}");
}

/// The diagnosis of a real camera group gives the same JSON bit for bit whatever the number of
/// threads (the replicas, the candidates and the stability resamples run in parallel).
#[test]
fn diagnose_is_the_same_on_any_thread_count() {
    let r = root();
    let obs = r.join("data/real/openstartracker/sci/obs.csv");
    let cam = r.join("data/real/openstartracker/sci/camera.toml");
    let (o, c) = (obs.to_str().unwrap(), cam.to_str().unwrap());
    let out: Vec<String> = ["1", "2", "3"]
        .iter()
        .map(|t| {
            let (code, out, err) = run(&["diagnose", o, "--camera", c, "--json", "--threads", t]);
            assert_eq!(code, 0, "{err}");
            out
        })
        .collect();
    assert_eq!(out[0], out[1]);
    assert_eq!(out[0], out[2]);
    let v: serde_json::Value = serde_json::from_str(&out[0]).unwrap();
    assert_eq!(v["verdict"]["stability_resamples"], 20);
}

/// One frame of 20 stars with six free parameters fits its own stars but not held-out ones:
/// the verdict says so and suggests a smaller free set, and never "no significant gap".
#[test]
fn an_overfit_trusted_model_is_reported_not_called_no_gap() {
    let scr = Scratch::new("cli-an_overfit_trusted_model_is_reported_not_called_no_gap");
    let truth = scr.file(
        "overfit_truth.toml",
        format!("{CAMERA}model = \"radial3\"\nk1 = 3e-8\nnoise_px = 0.05\n").as_bytes(),
    );
    let trusted = scr.file(
        "overfit_trusted.toml",
        format!("{CAMERA}model = \"radial3\"\nnoise_px = 0.05\n").as_bytes(),
    );
    let dir = scr.path().to_path_buf();
    let obs = dir.join("one_frame.csv");
    simulate(&truth, &obs, 1, 20, 1);
    let (o, c) = (obs.to_str().unwrap(), trusted.to_str().unwrap());
    let (code, out, err) = run(&["diagnose", o, "--camera", c, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let of = &v["verdict"]["overfit"];
    assert!(of.is_object(), "{}", v["verdict"]);
    assert!(of["held_out_gap"].as_f64().unwrap() > 3.0, "{of}");
    assert!(of["in_sample_gap"].as_f64().unwrap() < 0.5, "{of}");
    let suggested = of["suggested_free"].as_array().unwrap();
    assert!(!suggested.is_empty() && suggested.len() < 6, "{of}");
    assert!(!suggested.contains(&serde_json::json!("k3")), "{of}");
    let summary = v["verdict"]["summary"].to_string();
    assert!(summary.contains("too many free parameters"), "{summary}");
    assert!(!summary.contains("no significant gap"), "{summary}");
    assert!(v["where"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f["kind"] == "held_out"));
    // the text output too
    let (_, text, _) = run(&["diagnose", o, "--camera", c]);
    assert!(text.contains("verdict: the trusted model does not predict held-out stars"));
    assert!(!text.contains("no significant gap: "), "{text}");
}

/// The loop closed: a camera carrying effects simulates frames with them; `diagnose
/// --write-camera` finds them and writes a camera that `calibrate`, `attitude` and `simulate`
/// apply; `calibrate --effects` recovers the simulated values within 3 sigma; a missing column
/// an effect needs is an error naming the line; no command writes onto its input.
#[test]
fn effects_carried_by_a_camera_close_the_loop() {
    let scr = Scratch::new("cli-effects_carried_by_a_camera_close_the_loop");
    let truth = format!(
        "{CAMERA}k1 = -3e-9\nnoise_px = 0.05\nfree = [\"f_px\", \"x0_px\", \"y0_px\", \"k1\"]\n\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\nmag_ref = 5.0\n\n[effects.pixel_phase_bias]\nax = 0.04\nay = -0.03\nbx = 0.0\nby = 0.0\n\n[effects.centroid_magnitude_bias]\nbx = 0.05\nby = 0.0\nbr = 0.0\n"
    );
    let truth = scr.file("loop_truth.toml", truth.as_bytes());
    let plain = scr.file(
        "loop_plain.toml",
        format!("{CAMERA}k1 = -3e-9\nnoise_px = 0.05\nfree = [\"f_px\", \"x0_px\", \"y0_px\", \"k1\"]\n").as_bytes(),
    );
    let obs = truth.with_file_name("loop_obs.csv");
    let (code, _, err) = run(&[
        "simulate",
        "--camera",
        truth.to_str().unwrap(),
        "--out",
        obs.to_str().unwrap(),
        "--frames",
        "8",
        "--stars",
        "40",
        "--seed",
        "5",
    ]);
    assert_eq!(code, 0, "{err}");
    let (o, p) = (obs.to_str().unwrap(), plain.to_str().unwrap());
    // calibrate --effects recovers the simulated values
    let (code, out, err) = run(&[
        "calibrate",
        o,
        "--camera",
        p,
        "--json",
        "--effects",
        "pixel_phase_bias,centroid_magnitude_bias",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let e = &v["effects"];
    let want = [
        ("pixel_phase_bias", "ax", 0.04),
        ("pixel_phase_bias", "ay", -0.03),
        ("pixel_phase_bias", "bx", 0.0),
        ("centroid_magnitude_bias", "bx", 0.05),
        ("centroid_magnitude_bias", "by", 0.0),
    ];
    for (eff, name, value) in want {
        let ps = e["params"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["effect"] == eff)
            .unwrap();
        let q = ps["params"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["name"] == name)
            .unwrap();
        let (got, sg) = (q["value"].as_f64().unwrap(), q["sigma"].as_f64().unwrap());
        assert!(
            (got - value).abs() < 3.0 * sg && sg < 0.01,
            "{eff}.{name}: {got} +- {sg}, simulated {value}"
        );
    }
    assert!(e["rms_px"].as_f64().unwrap() < 0.055, "{e}");
    assert!(
        e["rms_px_without"].as_f64().unwrap() > 1.15 * e["rms_px"].as_f64().unwrap(),
        "{e}"
    );
    // diagnose finds them and writes a camera carrying them
    let written = truth.with_file_name("loop_written.toml");
    let _ = std::fs::remove_file(&written);
    let (code, _, err) = run(&[
        "diagnose",
        o,
        "--camera",
        p,
        "--stability",
        "0",
        "--write-camera",
        written.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&written).unwrap();
    assert!(text.contains("[effects.pixel_phase_bias]"), "{text}");
    let w = written.to_str().unwrap();
    // calibrate through it reaches the noise, the camera alone does not
    let rms = |cam: &str| {
        let (code, out, err) = run(&["calibrate", o, "--camera", cam, "--json"]);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        v["metrics"]["after"]["rms_px"].as_f64().unwrap()
    };
    let (with, without) = (rms(w), rms(p));
    assert!(
        with < 0.05 * 1.45 && without > with * 1.1,
        "{with} {without}"
    );
    let (code, _, err) = run(&["attitude", o, "--camera", w]);
    assert_eq!(code, 0, "{err}");
    // simulate through the written camera
    let again = truth.with_file_name("loop_again.csv");
    let (code, _, err) = run(&[
        "simulate",
        "--camera",
        w,
        "--out",
        again.to_str().unwrap(),
        "--frames",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
    // no command writes onto its input
    expect_error(
        &[
            "diagnose",
            o,
            "--camera",
            p,
            "--stability",
            "0",
            "--write-camera",
            p,
        ],
        &["is an input of this command"],
    );
    expect_error(
        &["calibrate", o, "--camera", w, "--write-camera", o],
        &["is an input of this command"],
    );
    // an effect that needs a column the observations lack
    let thermal = scr.file(
        "loop_thermal.toml",
        format!("{CAMERA}k1 = -3e-9\n\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\ntemp_ref_c = 20\n\n[effects.thermal_focal]\nc = 1e-5\n").as_bytes(),
    );
    let first_row = std::fs::read_to_string(&obs)
        .unwrap()
        .lines()
        .position(|l| l.starts_with("0,"))
        .unwrap()
        + 1;
    expect_error(
        &["calibrate", o, "--camera", thermal.to_str().unwrap()],
        &[
            &format!("loop_obs.csv:{first_row}"),
            "temp_c",
            "thermal_focal",
        ],
    );
    expect_error(
        &["calibrate", o, "--camera", p, "--effects", "thermal_focal"],
        &["--effects", "thermal_focal", "temperatures"],
    );
    expect_error(
        &["calibrate", o, "--camera", p, "--effects", "lens_wobble"],
        &["--effects", "lens_wobble", "known:"],
    );
}

/// A closed pipe ends the program quietly (exit 0, as `ls | head`); a full disk is one clear
/// error line with exit 2; never a panic (exit 101).
#[test]
fn a_closed_pipe_ends_quietly_and_a_full_disk_is_an_error() {
    use std::process::Stdio;
    let r = root();
    let (o, c) = (r.join("data/zy3/obs.csv"), r.join("data/zy3/camera.toml"));
    let args = [
        "calibrate",
        o.to_str().unwrap(),
        "--camera",
        c.to_str().unwrap(),
        "--json",
    ];
    let attitude = [
        "attitude",
        o.to_str().unwrap(),
        "--camera",
        c.to_str().unwrap(),
        "--json",
    ];
    for cmd in [&args[..], &attitude[..]] {
        let mut child = bin()
            .args(cmd)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // the reader goes away before the output is written
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{cmd:?}: {err}");
        assert!(err.is_empty(), "{cmd:?}: {err}");
    }
    if let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") {
        let out = bin().args(args).stdout(full).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("(standard output): cannot write") && !err.contains("panicked"),
            "{err}"
        );
    }
}

/// Every count has a limit checked before anything is allocated: one error line, exit 2, never
/// an abort (134), a panic (101) or a hang.
#[test]
fn huge_counts_are_refused() {
    let scr = Scratch::new("cli-huge_counts_are_refused");
    let r = root();
    let (zo, zc) = (r.join("data/zy3/obs.csv"), r.join("data/zy3/camera.toml"));
    let (zo, zc) = (zo.to_str().unwrap(), zc.to_str().unwrap());
    let lens = r.join("data/lens/sxg_double_gauss_45.toml");
    let lens = lens.to_str().unwrap();
    let out = scr.path().join("huge.csv");
    let out = out.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["montecarlo", "--trials", "1000000000"],
            "at most 1000000 trials",
        ),
        (
            &["diagnose", zo, "--camera", zc, "--threads", "1000000000"],
            "at most 1024 threads",
        ),
        (
            &["montecarlo", "--frames", "1000000000000", "--trials", "1"],
            "at most 1000 frames",
        ),
        (
            &["montecarlo", "--stars", "100000000", "--trials", "1"],
            "at most 10000 stars",
        ),
        (
            &[
                "diagnose",
                zo,
                "--camera",
                zc,
                "--noise-px",
                "0.05",
                "--folds",
                "100000000000",
            ],
            "at most 1000 folds",
        ),
        (
            &[
                "diagnose",
                zo,
                "--camera",
                zc,
                "--noise-px",
                "0.05",
                "--folds",
                "18446744073709551615",
            ],
            "at most 1000 folds",
        ),
        (
            &[
                "simulate",
                "--camera",
                zc,
                "--out",
                out,
                "--frames",
                "1000000000",
            ],
            "at most 1000000 frames",
        ),
        (
            &[
                "simulate", "--camera", zc, "--out", out, "--frames", "1000", "--stars", "100000",
            ],
            "at most 10000000 stars",
        ),
        (
            &[
                "fit-angle-model",
                lens,
                "--alpha-deg",
                "0:10:0.0001",
                "--temp-c",
                "-200:300:0.01",
            ],
            "at most 1000000",
        ),
        (
            &[
                "lens",
                "trace",
                lens,
                "--alpha-deg",
                "0:10:0.0001",
                "--temp-c",
                "-200:300:0.01",
            ],
            "at most 1000000",
        ),
    ];
    for (args, needle) in cases {
        expect_error(args, &[needle]);
    }
    assert!(!Path::new(out).exists());
}

/// `--write-camera` writes the fitted values into the camera file as it was: comments, `name`,
/// `pixel_pitch_um`, `t_ref_c`, `free` and the rest stay, so the written camera is the
/// calibrated one and read -> write -> read changes nothing else.
#[test]
fn write_camera_keeps_what_it_does_not_fit() {
    let scr = Scratch::new("cli-write_camera_keeps_what_it_does_not_fit");
    let cam = scr.file(
        "keep_cam.toml",
        format!("# head 2, lab calibration of 2026-03\nname = \"head 2\"\n{CAMERA}k1 = 1e-9\npixel_pitch_um = 15  # datasheet\nt_ref_c = -40\nnoise_px = 0.05\nfree = [\"f_px\", \"k1\"]\n").as_bytes(),
    );
    let obs = cam.with_file_name("keep_obs.csv");
    simulate(&cam, &obs, 4, 20, 3);
    let out = cam.with_file_name("keep_out.toml");
    let _ = std::fs::remove_file(&out);
    let (code, json, err) = run(&[
        "calibrate",
        obs.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--json",
        "--write-camera",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    for kept in [
        "# head 2, lab calibration of 2026-03",
        "name = \"head 2\"",
        "pixel_pitch_um = 15  # datasheet",
        "t_ref_c = -40",
        "free = [\"f_px\", \"k1\"]",
        "noise_px = 0.05",
    ] {
        assert!(text.contains(kept), "{kept} lost:\n{text}");
    }
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let f = starcal_core::io::parse_camera(&text, "out").unwrap();
    assert_eq!(
        f.camera.get(starcal_core::Param::F),
        v["params"]["f_px"].as_f64().unwrap()
    );
    assert_eq!(f.camera.temp_c, -40.0);
    assert!(f.unknown_keys.is_empty(), "{:?}", f.unknown_keys);
}

/// Impossible physical inputs are errors naming their place, never a silently wrong answer.
#[test]
fn implausible_values_are_errors() {
    let scr = Scratch::new("cli-implausible_values_are_errors");
    let r = root();
    let (zo, zc) = (r.join("data/zy3/obs.csv"), r.join("data/zy3/camera.toml"));
    let (zo, zc) = (zo.to_str().unwrap(), zc.to_str().unwrap());
    // one temperature of 1e4 C among good rows
    let obs = std::fs::read_to_string(zo).unwrap();
    let mut hot = String::new();
    let mut first = 0;
    for (i, l) in obs.lines().enumerate() {
        if l.starts_with('#') || l.trim().is_empty() {
            hot.push_str(l);
        } else if l.starts_with("frame") {
            hot.push_str(&format!("{l},temp_c"));
        } else {
            if first == 0 {
                first = i + 1;
            }
            hot.push_str(&format!(
                "{l},{}",
                if i + 1 == first { "1e4" } else { "20" }
            ));
        }
        hot.push('\n');
    }
    let hot = scr.file("hot.csv", hot.as_bytes());
    expect_error(
        &["calibrate", hot.to_str().unwrap(), "--camera", zc],
        &[
            &format!("hot.csv:{first}"),
            "temp_c",
            "10000",
            "plausible temperatures",
        ],
    );
    expect_error(
        &["diagnose", zo, "--camera", zc, "--noise-px", "1e-160"],
        &["--noise-px", "1e-160", "plausible centroid noise"],
    );
    let nan_out = scr.path().join("nan.csv");
    expect_error(
        &[
            "simulate",
            "--camera",
            zc,
            "--out",
            nan_out.to_str().unwrap(),
            "--noise-px",
            "nan",
        ],
        &["--noise-px", "NaN"],
    );
    assert!(!nan_out.exists());
    let lens = r.join("data/lens/sxg_double_gauss_45.toml");
    let geo = scr.path().join("geo-nan");
    expect_error(
        &[
            "scenario",
            "geo",
            "--out",
            geo.to_str().unwrap(),
            "--noise-px",
            "nan",
            "--lens",
            lens.to_str().unwrap(),
        ],
        &["--noise-px", "NaN"],
    );
    let samples = scr.file(
        "samples.csv",
        b"alpha_deg,beta_deg,temp_c\n1,1,0\n1e300,2,0\n",
    );
    expect_error(
        &["fit-angle-model", samples.to_str().unwrap()],
        &["samples.csv:3", "alpha_deg", "1e300"],
    );
    let cam = scr.file(
        "neg_focal.toml",
        b"model = \"angle_thermal\"\nwidth = 1024\nheight = 1024\nfocal_mm = -45\npixel_pitch_um = 15\nx0_px = 512\ny0_px = 512\n",
    );
    expect_error(
        &["calibrate", zo, "--camera", cam.to_str().unwrap()],
        &["neg_focal.toml:4", "focal_mm", "must be positive"],
    );
    let text = std::fs::read_to_string(&lens)
        .unwrap()
        .replace("focal_mm = 45.0", "focal_mm = 0");
    let zero = scr.file("zero_focal.toml", text.as_bytes());
    expect_error(
        &["lens", "trace", zero.to_str().unwrap()],
        &["zero_focal.toml", "focal_mm", "must be positive"],
    );
}

/// Frame labels are text: `007`, `+7` and `7` stay three frames, in the JSON too.
#[test]
fn frame_labels_that_look_alike_stay_distinct() {
    let scr = Scratch::new("cli-frame_labels_that_look_alike_stay_distinct");
    let cam = scr.file(
        "labels_cam.toml",
        format!("{CAMERA}noise_px = 0.05\n").as_bytes(),
    );
    let obs = cam.with_file_name("labels_obs.csv");
    simulate(&cam, &obs, 3, 12, 6);
    let text = std::fs::read_to_string(&obs).unwrap();
    let mut relabelled = String::new();
    for l in text.lines() {
        let label = match l.split(',').next() {
            Some("0") => "007",
            Some("1") => "+7",
            Some("2") => "7",
            _ => {
                relabelled.push_str(l);
                relabelled.push('\n');
                continue;
            }
        };
        relabelled.push_str(label);
        relabelled.push_str(&l[l.find(',').unwrap()..]);
        relabelled.push('\n');
    }
    let obs = scr.file("labels_relabelled.csv", relabelled.as_bytes());
    let (code, out, err) = run(&[
        "attitude",
        obs.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let frames: Vec<String> = v
        .as_array()
        .or_else(|| v["frames"].as_array())
        .unwrap()
        .iter()
        .map(|f| f["frame"].to_string())
        .collect();
    assert_eq!(frames, ["\"007\"", "\"+7\"", "7"], "{out}");
}

/// The default lens is built into the binary: the commands that use it work from any folder.
#[test]
fn the_default_lens_needs_no_repository() {
    let scr = Scratch::new("cli-the_default_lens_needs_no_repository");
    let dir = scr.path().join("elsewhere");
    std::fs::create_dir_all(&dir).unwrap();
    let out = bin()
        .current_dir(&dir)
        .args(["scenario", "geo", "--out", "geo", "--stride", "400"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dir.join("geo/obs.csv").is_file());
}

/// Messages name the right place and stay short: an absurd focal length is the camera file's
/// error, a 10 MB field is not echoed whole, negative ranges parse as values.
#[test]
fn messages_name_the_right_place_and_stay_short() {
    let scr = Scratch::new("cli-messages_name_the_right_place_and_stay_short");
    let r = root();
    let zo = r.join("data/zy3/obs.csv");
    let zo = zo.to_str().unwrap();
    let big = scr.file(
        "big_f.toml",
        b"width = 1024\nheight = 1024\nf_px = 1e300\nx0_px = 512\ny0_px = 512\n",
    );
    expect_error(
        &["calibrate", zo, "--camera", big.to_str().unwrap()],
        &["big_f.toml:3", "f_px", "1e300", "plausible"],
    );
    let huge_field = format!(
        "frame,x_px,y_px,ra_deg,dec_deg\n1,{},2,3,4\n",
        "9".repeat(10_000_000) + "x"
    );
    let f = scr.file("huge_field.csv", huge_field.as_bytes());
    let cam = scr.file("huge_cam.toml", CAMERA.as_bytes());
    let (code, _, err) = run(&[
        "calibrate",
        f.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(
        err.len() < 400 && err.contains("(10000001 bytes)"),
        "{}",
        &err[..err.len().min(400)]
    );
    let (code, _, err) = run(&["montecarlo", "--temps", "-50:0", "--trials", "2"]);
    assert_eq!(code, 0, "{err}");
}

/// Every command with hostile options: exit 0 or 2 (never a panic, an abort or a crash), within
/// 30 s, and no input file changed.
#[test]
fn every_command_ends_cleanly_and_leaves_its_inputs_alone() {
    let scr = Scratch::new("cli-every_command_ends_cleanly_and_leaves_its_inputs_alone");
    use std::hash::{Hash, Hasher};
    use std::time::{Duration, Instant};
    let r = root();
    let dir = scr.path().join("every");
    std::fs::create_dir_all(&dir).unwrap();
    let obs = dir.join("obs.csv");
    let cam = dir.join("camera.toml");
    std::fs::copy(r.join("data/zy3/obs.csv"), &obs).unwrap();
    std::fs::copy(r.join("data/zy3/camera.toml"), &cam).unwrap();
    let lens = dir.join("lens.toml");
    std::fs::copy(r.join("data/lens/sxg_double_gauss_45.toml"), &lens).unwrap();
    let hash = |p: &Path| {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        std::fs::read(p).unwrap().hash(&mut h);
        h.finish()
    };
    let inputs = [&obs, &cam, &lens];
    let before: Vec<u64> = inputs.iter().map(|p| hash(p)).collect();
    let (o, c, l) = (
        obs.to_str().unwrap(),
        cam.to_str().unwrap(),
        lens.to_str().unwrap(),
    );
    let out = dir.join("out.csv");
    let out = out.to_str().unwrap();
    let cases: Vec<Vec<&str>> = vec![
        vec!["calibrate", o, "--camera", c, "--write-camera", c],
        vec!["calibrate", o, "--camera", c, "--write-camera", o],
        vec![
            "calibrate",
            o,
            "--camera",
            c,
            "--cross-validate",
            "stars",
            "--effects",
            "detector_tilt",
        ],
        vec!["calibrate", o, "--camera", c, "--effects", "nonsense"],
        vec![
            "calibrate",
            o,
            "--camera",
            c,
            "--fix",
            "f_px,x0_px,y0_px,k1,k2,k3",
        ],
        vec!["attitude", o, "--camera", c, "--json"],
        vec!["simulate", "--camera", c, "--out", c],
        vec!["simulate", "--camera", c, "--out", out, "--truth", out],
        vec![
            "simulate",
            "--camera",
            c,
            "--out",
            out,
            "--frames",
            "18446744073709551615",
        ],
        vec!["simulate", "--camera", c, "--out", out, "--noise-px", "inf"],
        vec![
            "diagnose",
            o,
            "--camera",
            c,
            "--noise-px",
            "0.05",
            "--folds",
            "18446744073709551615",
        ],
        vec!["diagnose", o, "--camera", c, "--noise-px", "nan"],
        vec![
            "diagnose",
            o,
            "--camera",
            c,
            "--noise-px",
            "0.05",
            "--write-camera",
            o,
        ],
        vec![
            "diagnose",
            o,
            "--camera",
            c,
            "--noise-px",
            "0.05",
            "--alpha",
            "2",
        ],
        vec![
            "diagnose",
            o,
            "--camera",
            c,
            "--noise-px",
            "0.05",
            "--stability",
            "1000000",
        ],
        vec!["montecarlo", "--trials", "18446744073709551615"],
        vec!["montecarlo", "--noise-px", "nan", "--trials", "1"],
        vec![
            "montecarlo",
            "--temps",
            "-50:0",
            "--trials",
            "1",
            "--frames",
            "0",
        ],
        vec!["lens", "trace", l, "--alpha-deg", "0:1e300:1"],
        vec!["lens", "trace", l, "--temp-c", "nan"],
        vec!["fit-angle-model", l, "--alpha-deg", "0:10:0.00001"],
        vec!["ekf", o, "--camera", c],
        vec!["ekf", o, "--camera", c, "--max-stars", "1"],
    ];
    for args in &cases {
        let t0 = Instant::now();
        let mut child = bin()
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(30) {
                let _ = child.kill();
                panic!("{args:?}: still running after 30 s");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
        assert!(
            matches!(status.code(), Some(0 | 2)) && !err.contains("panicked"),
            "{args:?}: {status:?} {err}"
        );
    }
    let after: Vec<u64> = inputs.iter().map(|p| hash(p)).collect();
    assert_eq!(before, after, "an input file changed");
}

#[test]
fn an_output_folder_is_claimed_before_anything_is_written() {
    let scr = Scratch::new("cli-an_output_folder_is_claimed_before_anything_is_written");
    let base = scr.path().join("folders");
    let _ = std::fs::remove_dir_all(&base);
    let user = base.join("mine");
    std::fs::create_dir_all(&user).unwrap();
    std::fs::write(user.join("obs.csv"), "my own observations\n").unwrap();
    let u = user.to_str().unwrap();
    // a folder of the user's: refused, the file untouched
    expect_error(
        &["scenario", "geo", "--out", u, "--stride", "200"],
        &["not empty and was not written by starcal", "--force"],
    );
    assert_eq!(
        std::fs::read_to_string(user.join("obs.csv")).unwrap(),
        "my own observations\n"
    );
    // a folder that holds an input: refused even with --force
    let lens = user.join("lens.toml");
    std::fs::copy(root().join("data/lens/sxg_double_gauss_45.toml"), &lens).unwrap();
    let l = lens.to_str().unwrap();
    expect_error(
        &["scenario", "geo", "--out", u, "--lens", l, "--force"],
        &["holds an input of this command"],
    );
    // a new folder, then a rerun into it: no --force needed; --force writes into the user's
    let fresh = base.join("geo");
    let f = fresh.to_str().unwrap();
    for _ in 0..2 {
        let (code, _, err) = run(&["scenario", "geo", "--out", f, "--stride", "200"]);
        assert_eq!(code, 0, "{err}");
    }
    assert!(fresh.join(".starcal-output").exists() && fresh.join("obs.csv").exists());
    let (code, _, err) = run(&["scenario", "geo", "--out", u, "--stride", "200", "--force"]);
    assert_eq!(code, 0, "{err}");
    assert!(std::fs::read_to_string(user.join("obs.csv"))
        .unwrap()
        .starts_with("# seed 000 GEO"));
}

#[test]
fn montecarlo_help_lists_every_column_of_its_file() {
    let (code, out, err) = run(&["montecarlo", "--help"]);
    assert_eq!(code, 0, "{err}");
    for (name, what) in starcal::montecarlo::COLUMNS {
        assert!(
            out.contains(&format!("{name}: {what}")),
            "{name} missing:\n{out}"
        );
    }
}
