//! The blind suite of the sim-to-real diagnosis (issue 4): datasets made by the simulator with
//! one hidden effect each (every effect of the library, two seeds), null datasets, weak and
//! moderate versions and combinations. The diagnosis runs on each dataset's `obs.csv` and
//! `camera.toml` while the answer key is moved out of the suite directory; only the scoring reads
//! it, and takes the "modelling it lowers -2 ln L by 50 or more" criterion from the diagnosis's
//! own score of the injected effect.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

#[path = "support/scratch.rs"]
mod scratch;
use scratch::Scratch;
use serde_json::Value;
use starcal_repro::blind as diag;

#[test]
fn blind_suite_names_the_right_effect_and_raises_no_false_alarm() {
    let scr = Scratch::new("blind");
    let dir = scr.path();
    diag::blind_generate(dir).unwrap();
    // hide the key while the diagnosis runs
    let key_scr = Scratch::new("blind-key");
    let key_dir = key_scr.path();
    std::fs::rename(dir.join("key.json"), key_dir.join("key.json")).unwrap();
    diag::blind_run(dir, 0, 20).unwrap();
    std::fs::rename(key_dir.join("key.json"), dir.join("key.json")).unwrap();
    let rows = diag::blind_table(dir).unwrap();
    let by = |o: &str| rows.iter().filter(|r| r["outcome"] == o).count();
    eprintln!(
        "confusion: right {} wrong {} missed {} false alarm {} quiet {} of {}",
        by("right"),
        by("wrong"),
        by("missed"),
        by("falsealarm"),
        by("quiet"),
        rows.len()
    );
    for r in &rows {
        eprintln!(
            "{:<40} {:<10} named {} lrt {} shrink {}",
            r["name"].as_str().unwrap(),
            r["outcome"].as_str().unwrap(),
            r["named"],
            r["lrt_of_injected"],
            r["shrink_fraction"]
        );
    }
    assert!(
        rows.len() >= starcal_core::diagnose::Effect::ALL.len() * 2 + 4,
        "the suite covers the library"
    );
    for r in &rows {
        let name = r["name"].as_str().unwrap();
        let o = r["outcome"].as_str().unwrap();
        assert!(
            o != "wrong" && o != "falsealarm",
            "{name}: {o} {}",
            r["named"]
        );
        if r["detectable"] == true {
            assert_eq!(o, "right", "{name}: detectable but {o}");
            if r["shrink_measurable"] == true {
                let s = r["shrink_fraction"].as_f64().unwrap();
                assert!(s >= 0.8, "{name}: held-out gap shrank by only {s}");
            }
        }
        let injected = r["injected"].as_array().unwrap();
        if injected.is_empty() {
            assert_eq!(o, "quiet", "{name}");
        }
    }
    let name_list = |v: &Value| -> Vec<String> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap().to_string())
            .collect()
    };
    let structured =
        |n: &str| starcal_core::diagnose::Effect::from_name(n).is_some_and(|e| e.is_structured());
    for r in &rows {
        let name = r["name"].as_str().unwrap();
        let injected = name_list(&r["injected"]);
        let named = name_list(&r["named"]);
        // structured effects are selected first; the noise describes what is left
        if injected.iter().any(|n| structured(n)) && r["outcome"] == "right" {
            assert!(structured(&named[0]), "{name}: {named:?}");
        }
        // what is left: the centroid noise over the trusted one
        let (e, se) = (
            r["noise_excess"].as_f64().unwrap(),
            r["noise_excess_sigma"].as_f64().unwrap(),
        );
        if injected.is_empty()
            || (r["outcome"] == "right" && injected.iter().all(|n| structured(n)))
        {
            assert!(
                (e - 1.0).abs() < 5.0 * se,
                "{name}: noise excess {e} +- {se}"
            );
        }
        if injected == ["centroid_noise"] {
            assert!(
                (e - 1.5).abs() < 5.0 * se,
                "{name}: noise excess {e} +- {se}"
            );
        }
        // structured effects alone close the gap at the trusted noise
        if r["outcome"] == "right"
            && r["shrink_measurable"] == true
            && injected.iter().all(|n| structured(n))
        {
            let f = r["shrink_fraction_structured"].as_f64().unwrap();
            assert!(f >= 0.8, "{name}: structured shrink {f}");
        }
        // a strong effect replicates on resamples
        let strong = r["lrt_of_injected"]
            .as_array()
            .unwrap()
            .iter()
            .all(|g| g.as_f64().unwrap() >= 200.0);
        if strong && r["outcome"] == "right" {
            assert!(
                r["tentative"].as_array().unwrap().is_empty(),
                "{name}: tentative {}",
                r["tentative"]
            );
        }
    }
    // every effect of the library is detected in the suite
    for e in starcal_core::diagnose::Effect::ALL {
        assert!(
            rows.iter()
                .any(|r| r["outcome"] == "right" && r["injected"] == Value::from(vec![e.name()])),
            "{} never named",
            e.name()
        );
    }
    readme_has_the_suite_figures(&rows);
}

/// The README's figures of the blind suite are this run's: its outcome table, the noise
/// excess of the centroid-noise datasets and the range of the held-out gap's shrink (the
/// README's text with its whitespace collapsed must hold each sentence as printed here).
fn readme_has_the_suite_figures(rows: &[Value]) {
    let readme = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"),
    )
    .unwrap();
    let text = readme.split_whitespace().collect::<Vec<_>>().join(" ");
    let count = |f: &dyn Fn(&Value) -> bool| rows.iter().filter(|r| f(r)).count();
    let null = |r: &Value| r["injected"].as_array().is_some_and(Vec::is_empty);
    let lrts = |r: &Value| -> Vec<f64> {
        r["lrt_of_injected"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(Value::as_f64)
            .collect()
    };
    let quiet_weak: Vec<f64> = rows
        .iter()
        .filter(|r| r["outcome"] == "quiet" && !null(r))
        .flat_map(lrts)
        .collect();
    let mut excess: Vec<f64> = rows
        .iter()
        .filter(|r| r["injected"] == Value::from(vec!["centroid_noise"]))
        .filter_map(|r| r["noise_excess"].as_f64())
        .collect();
    excess.sort_by(f64::total_cmp);
    let shrink: Vec<f64> = rows
        .iter()
        .filter(|r| r["outcome"] == "right" && r["shrink_measurable"] == true)
        .filter_map(|r| r["shrink_fraction"].as_f64())
        .collect();
    let lo = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let pct = |x: f64| {
        let s = format!("{:.1}", 100.0 * x);
        s.strip_suffix(".0").map_or(s.clone(), str::to_string)
    };
    // the counts as `blind score` gives them
    let summary = diag::blind_summary(rows);
    let n = |k: &str| summary[k].as_u64().unwrap();
    let expected = [
        format!("{} datasets of 40 frames x 60 stars", n("datasets")),
        format!("| right effect(s) named | {} (", n("right")),
        format!("| wrong effect named | {} |", n("wrong")),
        format!("| effect missed | {} |", n("missed")),
        format!(
            "| false alarm on null data | {} of {} (",
            n("false_alarm"),
            count(&null)
        ),
        format!(
            "| \"no significant gap\" (null, or weak with LRT {:.0}-{:.0}) | {} + {} |",
            lo(&quiet_weak),
            hi(&quiet_weak),
            n("quiet_null"),
            n("quiet_weak")
        ),
        format!("| tentative | {} |", n("tentative")),
        format!(
            "`noise_excess` of the centroid-noise datasets is {}",
            excess
                .iter()
                .map(|e| format!("{e:.3}"))
                .collect::<Vec<_>>()
                .join(" and ")
        ),
        format!(
            "shrinks by {}-{} % after the right effect(s) in the {} datasets",
            pct(lo(&shrink)),
            pct(hi(&shrink)),
            shrink.len()
        ),
    ];
    let missing: Vec<&String> = expected
        .iter()
        .filter(|s| !text.contains(s.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "README.md's blind-suite figures differ from this run: it lacks {missing:#?}"
    );
}

#[test]
fn the_ray_traced_thermal_lens_is_diagnosed_as_a_thermal_effect() {
    let lens = starcal_core::io::load_lens(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data/lens/sxg_double_gauss_45.toml"),
    )
    .unwrap();
    let (data, cam) = starcal_repro::repro000::thermal_lens_dataset(&lens, 40, 0.02, 2000).unwrap();
    let opts = starcal_core::diagnose::DiagnoseOptions::new(
        0.02,
        starcal_repro::repro000::THERMAL_FREE.to_vec(),
    );
    let d = starcal_core::diagnose::diagnose(&cam, &data, &opts).unwrap();
    eprintln!("{}", starcal::diagnosis::diagnosis_text(&d));
    assert!(d.gap.significant && d.gap.chi2_dof_real > 5.0);
    let first = d.verdict.effects[0];
    assert!(
        matches!(
            first,
            starcal_core::diagnose::Effect::ThermalFocal
                | starcal_core::diagnose::Effect::ThermalDistortion
        ),
        "{first:?}"
    );
    assert!(d
        .verdict
        .effects
        .iter()
        .all(|e| e.name().starts_with("thermal_")));
    assert!(
        d.verdict.shrink_fraction > 0.9,
        "{}",
        d.verdict.shrink_fraction
    );
}
