//! The blind suite of the sim-to-real diagnosis (`starcal-repro blind generate | run | score`):
//! datasets made by the simulator with one hidden effect each (and clean and combined ones),
//! diagnosed without their key, and the confusion matrix against it.

use serde_json::{json, Value};
use starcal::diagnosis::{diagnose_files, diagnosis_json};
use starcal::files::write_file;
use starcal_core::catalog::Catalog;
use starcal_core::diagnose::inject::{self, Scenario};
use starcal_core::io;
use starcal_core::Error;
use std::fmt::Write as _;
use std::path::Path;

fn key_json(s: &Scenario) -> Value {
    json!({
        "name": s.name,
        "effects": s.effects.iter().map(|(e, v)| json!({"name": e.name(), "strength": v, "unit": inject::strength_unit(*e)})).collect::<Vec<_>>(),
        "seed": s.seed,
        "n_frames": s.n_frames,
        "noise_px": s.noise_px,
    })
}

/// `starcal-repro blind generate DIR`.
pub fn blind_generate(dir: &Path) -> Result<(), Error> {
    let cat = Catalog::bundled()?;
    let mut key = Vec::new();
    for s in inject::suite() {
        let mut toml = io::camera_to_toml(&s.trusted_camera(), None);
        let free: Vec<String> = s
            .trusted_free()
            .iter()
            .map(|p| format!("\"{}\"", p.name()))
            .collect();
        let _ = writeln!(toml, "free = [{}]", free.join(", "));
        let data = inject::generate(&s, &cat)?;
        let sub = dir.join(&s.name);
        write_file(
            &sub.join("obs.csv"),
            &io::dataset_to_obs_csv(&data, "blind-suite dataset made by starcal blind generate"),
        )?;
        write_file(
            &sub.join("camera.toml"),
            &format!(
                "# the trusted simulation\n{toml}noise_px = {}\n",
                s.noise_px
            ),
        )?;
        key.push(key_json(&s));
        eprintln!(
            "{}: {}, {}",
            s.name,
            starcal::text::count(data.frames.len(), "frame", "frames"),
            starcal::text::count(data.n_stars(), "star", "stars")
        );
    }
    write_file(
        &dir.join("key.json"),
        &serde_json::to_string_pretty(&Value::Array(key)).unwrap_or_default(),
    )?;
    Ok(())
}

fn datasets(dir: &Path) -> Result<Vec<std::path::PathBuf>, Error> {
    let rd = std::fs::read_dir(dir).map_err(|e| {
        Error::input(
            dir.display().to_string(),
            0,
            "",
            format!("cannot list: {e}"),
        )
    })?;
    let mut v: Vec<_> = rd
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.join("obs.csv").is_file())
        .collect();
    v.sort();
    Ok(v)
}

/// `starcal-repro blind run DIR`: diagnoses each dataset from its obs.csv and camera.toml only
/// (`stability` bootstrap resamples per diagnosis).
pub fn blind_run(dir: &Path, threads: usize, stability: usize) -> Result<(), Error> {
    for sub in datasets(dir)? {
        let t = std::time::Instant::now();
        let (d, opts, _) = diagnose_files(
            &sub.join("obs.csv"),
            &sub.join("camera.toml"),
            None,
            &[],
            &[],
            5,
            1e-4,
            threads,
            stability,
        )?;
        let v = diagnosis_json(&d, &opts);
        write_file(&sub.join("diagnosis.json"), &v.to_string())?;
        eprintln!(
            "{}: {} ({:.1} s)",
            sub.file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            if d.verdict.effects.is_empty() {
                String::from("-")
            } else {
                d.verdict
                    .effects
                    .iter()
                    .map(|e| e.name())
                    .collect::<Vec<_>>()
                    .join("+")
            },
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn read_json(path: &Path) -> Result<Value, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        Error::input(
            path.display().to_string(),
            0,
            "",
            format!("cannot read: {e}"),
        )
    })?;
    serde_json::from_str(&text).map_err(|e| {
        Error::input(
            path.display().to_string(),
            e.line(),
            "",
            format!("not JSON: {e}"),
        )
    })
}

/// Outcome of one blind dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Every injected effect named, nothing else.
    Right,
    /// An effect named that was not injected.
    Wrong,
    /// An injected effect not named (and nothing wrong named).
    Missed,
    /// Null data: an effect named or a significant gap.
    FalseAlarm,
    /// No significant gap, on null data or where no injected effect lowers -2 ln L by 50.
    Quiet,
}

/// `starcal-repro blind score DIR` as data: per dataset the outcome and its figures.
pub fn blind_table(dir: &Path) -> Result<Vec<Value>, Error> {
    let key = read_json(&dir.join("key.json"))?;
    let empty = Vec::new();
    let mut rows = Vec::new();
    for k in key.as_array().unwrap_or(&empty) {
        let name = k["name"].as_str().unwrap_or("");
        let d = read_json(&dir.join(name).join("diagnosis.json"))?;
        let injected: Vec<&str> = k["effects"]
            .as_array()
            .unwrap_or(&empty)
            .iter()
            .filter_map(|e| e["name"].as_str())
            .collect();
        let named: Vec<&str> = d["verdict"]["effects"]
            .as_array()
            .unwrap_or(&empty)
            .iter()
            .filter_map(Value::as_str)
            .collect();
        // the likelihood-ratio gain of each injected effect alone, from the diagnosis itself
        let gains: Vec<f64> = injected
            .iter()
            .map(|n| {
                d["effects"]
                    .as_array()
                    .unwrap_or(&empty)
                    .iter()
                    .find(|e| e["name"] == *n)
                    .and_then(|e| e["lrt"].as_f64())
                    .unwrap_or(0.0)
            })
            .collect();
        let wrong = named.iter().any(|n| !injected.contains(n));
        let all = injected.iter().all(|n| named.contains(n));
        let outcome = if injected.is_empty() {
            if named.is_empty() && d["gap"]["significant"] == false {
                Outcome::Quiet
            } else {
                Outcome::FalseAlarm
            }
        } else if wrong {
            Outcome::Wrong
        } else if all {
            Outcome::Right
        } else if gains.iter().all(|&g| g < 50.0) && d["gap"]["significant"] == false {
            Outcome::Quiet
        } else {
            Outcome::Missed
        };
        // detectable: every injected effect lowers -2 ln L by 50 or more on its own
        let detectable = !injected.is_empty() && gains.iter().all(|&g| g >= 50.0);
        rows.push(json!({
            "name": name,
            "injected": injected,
            "named": named,
            "lrt_of_injected": gains,
            "detectable": detectable,
            "outcome": format!("{outcome:?}").to_lowercase(),
            "gap_significant": d["gap"]["significant"],
            "chi2_dof_real": d["gap"]["chi2_dof_real"],
            "shrink_fraction": d["verdict"]["shrink_fraction"],
            "gap_before": d["verdict"]["gap_before"],
            "gap_after_held_out": d["verdict"]["gap_after_held_out"],
            "gap_noise": d["verdict"]["gap_noise"],
            "shrink_measurable": d["verdict"]["gap_before"].as_f64().unwrap_or(0.0)
                > 3.0 * d["verdict"]["gap_noise"].as_f64().unwrap_or(1.0),
            "shrink_fraction_structured": d["verdict"]["shrink_fraction_structured"],
            "noise_excess": d["verdict"]["noise_excess"],
            "noise_excess_sigma": d["verdict"]["noise_excess_sigma"],
            "tentative": d["verdict"]["tentative"],
            "stability": d["verdict"]["steps"].as_array().unwrap_or(&empty).iter()
                .map(|s| s["stability"].clone()).collect::<Vec<_>>(),
        }));
    }
    Ok(rows)
}

/// The counts of the suite's outcomes over the rows of [`blind_table`] (the `summary` of
/// `blind score`, which the blind test checks the README against).
pub fn blind_summary(rows: &[Value]) -> Value {
    let count = |f: &dyn Fn(&Value) -> bool| rows.iter().filter(|r| f(r)).count();
    json!({
        "datasets": rows.len(),
        "right": count(&|r| r["outcome"] == "right"),
        "wrong": count(&|r| r["outcome"] == "wrong"),
        "missed": count(&|r| r["outcome"] == "missed"),
        "false_alarm": count(&|r| r["outcome"] == "falsealarm"),
        "quiet_null": count(&|r| r["outcome"] == "quiet" && r["injected"].as_array().is_some_and(Vec::is_empty)),
        "quiet_weak": count(&|r| r["outcome"] == "quiet" && r["injected"].as_array().is_some_and(|a| !a.is_empty())),
        "detectable": count(&|r| r["detectable"] == true),
        "detectable_right": count(&|r| r["detectable"] == true && r["outcome"] == "right"),
        "undetectable_wrong": count(&|r| r["detectable"] == false && r["outcome"] == "wrong"),
        "shrink_measurable_right": count(&|r| r["outcome"] == "right" && r["shrink_measurable"] == true),
        "tentative": count(&|r| r["tentative"].as_array().is_some_and(|a| !a.is_empty())),
        "min_shrink_right": rows.iter().filter(|r| r["outcome"] == "right" && r["shrink_measurable"] == true)
            .filter_map(|r| r["shrink_fraction"].as_f64()).fold(f64::INFINITY, f64::min),
    })
}

/// `starcal-repro blind score DIR`.
pub fn blind_score(dir: &Path, json_out: bool) -> Result<(), Error> {
    let rows = blind_table(dir)?;
    let summary = blind_summary(&rows);
    if json_out {
        outln!("{}", json!({"summary": summary, "datasets": rows}));
        return Ok(());
    }
    outln!(
        "{:<40} {:<44} {:<44} {:>9} {:>8} {:>7}",
        "dataset",
        "injected",
        "named",
        "LRT",
        "shrink",
        "outcome"
    );
    for r in &rows {
        let list = |v: &Value| {
            v.as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(Value::as_str)
                        .collect::<Vec<_>>()
                        .join("+")
                })
                .unwrap_or_default()
        };
        let gains = r["lrt_of_injected"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(Value::as_f64)
                    .map(|g| format!("{g:.0}"))
                    .collect::<Vec<_>>()
                    .join("/")
            })
            .unwrap_or_default();
        outln!(
            "{:<40} {:<44} {:<44} {:>9} {:>8} {:>7}",
            r["name"].as_str().unwrap_or(""),
            list(&r["injected"]),
            list(&r["named"]),
            gains,
            r["shrink_fraction"]
                .as_f64()
                .map_or(String::from("-"), |s| format!("{:.1}%", 100.0 * s)),
            r["outcome"].as_str().unwrap_or("")
        );
    }
    let n = |k: &str| summary[k].as_u64().unwrap_or(0);
    outln!(
        "{} datasets: {} right, {} wrong, {} missed, {} false alarms; quiet on {} null and {} too weak to detect; of the {} detectable, {} right; {} with tentative findings",
        n("datasets"),
        n("right"),
        n("wrong"),
        n("missed"),
        n("false_alarm"),
        n("quiet_null"),
        n("quiet_weak"),
        n("detectable"),
        n("detectable_right"),
        n("tentative")
    );
    if let Some(m) = summary["min_shrink_right"]
        .as_f64()
        .filter(|m| m.is_finite())
    {
        outln!(
            "smallest gap shrink of a right answer (where measurable): {:.1}%",
            100.0 * m
        );
    }
    Ok(())
}
