//! Options shared by the command line and Python: every count against its stated upper limit,
//! every number against its plausible range ([`starcal_core::ranges`]), every name (parameters,
//! effects, hold-out kinds) against what starcal knows, with errors that name the option
//! (`(command line): field '--folds': ...`). The converters ([`params`], [`effects`],
//! [`hold_out`], [`parse_range`]) are the one way each option is read.

use starcal_core::diagnose::{self, Effect};
use starcal_core::error::{num_text, short};
use starcal_core::{calib, io, ranges, Error, Param};

/// An error in a command-line argument (or the Python argument of the same name).
pub fn arg_err(field: &str, message: String) -> Error {
    Error::input("(command line)", 0, field, message)
}

/// Most worker threads an option may ask for.
pub const MAX_THREADS: usize = 1024;

/// Most diagnosis folds.
pub const MAX_FOLDS: usize = 1000;

/// Observation epochs, Julian years, that the catalog's linear proper motion still describes.
pub const EPOCH_YR: (f64, f64) = (1000.0, 3000.0);

/// `v` of option `flag` within `lo..=hi` (`what` it counts, for the message).
pub fn count(flag: &str, v: usize, lo: usize, hi: usize, what: &str) -> Result<(), Error> {
    if v > hi {
        return Err(arg_err(
            flag,
            format!("{v}: at most {hi} {what}").trim_end().into(),
        ));
    }
    if v < lo {
        return Err(arg_err(
            flag,
            format!("{v}: at least {lo} {what}").trim_end().into(),
        ));
    }
    Ok(())
}

/// A worker-thread count (0: all cores).
pub fn threads(v: usize) -> Result<(), Error> {
    count("--threads", v, 0, MAX_THREADS, "threads")
}

/// A finite number of option `flag` within `lo..=hi` (`unit` for the message).
pub fn number(flag: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), Error> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        return Err(arg_err(
            flag,
            format!(
                "{} must be finite, in [{}, {}]{unit}",
                num_text(v),
                num_text(lo),
                num_text(hi)
            ),
        ));
    }
    Ok(())
}

/// A simulated centroid noise, pixels: 0 (noise-free) up to the plausible maximum.
pub fn sim_noise(v: f64) -> Result<(), Error> {
    number("--noise-px", v, 0.0, ranges::NOISE_PX.1, " px")
}

/// A trusted (diagnosed) centroid noise, pixels: within the plausible range, not 0.
pub fn trusted_noise(v: f64) -> Result<(), Error> {
    match ranges::problem("noise_px", v) {
        Some(what) => Err(arg_err("--noise-px", format!("{} is {what}", num_text(v)))),
        None => Ok(()),
    }
}

/// The camera parameter named `n` ([`io::param_from_name`]: `f_px` or `f`, ...); the message
/// names the known ones. The one reader of a parameter name, for `--fix`, `--free` and
/// Python's `fix=`, `free=`.
pub fn param(n: &str) -> Result<Param, String> {
    io::param_from_name(n.trim()).ok_or_else(|| {
        format!(
            "unknown parameter '{}' (known: {})",
            short(n),
            Param::ALL.map(Param::name).join(", ")
        )
    })
}

/// The parameters named in `names` (option `flag`), by [`param`].
pub fn params(flag: &str, names: &[String]) -> Result<Vec<Param>, Error> {
    names
        .iter()
        .map(|n| param(n).map_err(|m| arg_err(flag, m)))
        .collect()
}

/// `ps` are all parameters of `camera` ([`starcal_core::Camera::has_param`]); the message
/// names the model and the first that is not.
pub fn camera_has(camera: &starcal_core::Camera, ps: &[Param]) -> Result<(), String> {
    match ps.iter().find(|p| !camera.has_param(**p)) {
        Some(p) => Err(format!(
            "the {} model has no parameter {}",
            camera.model.name(),
            p.name()
        )),
        None => Ok(()),
    }
}

/// `opts` with the parameters of `free` set free, then those of `fix` held fixed: the one
/// reading of `--free`/`--fix` (Python's `free=`/`fix=`); a parameter of `free` that `camera`
/// does not have is an error ([`camera_has`]).
pub fn free_and_fix(
    opts: &mut calib::CalibOptions,
    camera: &starcal_core::Camera,
    free: &[Param],
    fix: &[Param],
) -> Result<(), String> {
    camera_has(camera, free)?;
    for (list, value) in [(free, true), (fix, false)] {
        for p in list {
            opts.free[p.index()] = value;
        }
    }
    Ok(())
}

/// The attitude formulation named `v` (`rodrigues` or `euler`).
pub fn formulation(v: &str) -> Result<calib::Formulation, String> {
    calib::Formulation::from_name(v.trim())
        .ok_or_else(|| format!("'{}' is not rodrigues or euler", short(v)))
}

/// The least-squares method named `v` (`lm` or `gn`).
pub fn solver(v: &str) -> Result<calib::Solver, String> {
    calib::Solver::from_name(v.trim()).ok_or_else(|| format!("'{}' is not lm or gn", short(v)))
}

/// The effect of the diagnosis's library named `n`; the message names the known ones.
pub fn effect(n: &str) -> Result<Effect, String> {
    Effect::from_name(n.trim()).ok_or_else(|| {
        format!(
            "unknown effect '{}' (known: {})",
            short(n),
            Effect::ALL.map(Effect::name).join(", ")
        )
    })
}

/// The effects of the diagnosis's library named in `names` (`--effects`), by [`effect`].
pub fn effects(names: &[String]) -> Result<Vec<Effect>, Error> {
    names
        .iter()
        .map(|n| effect(n).map_err(|m| arg_err("--effects", m)))
        .collect()
}

/// The hold-out named `v` (`frames` or `stars`).
pub fn hold_out_name(v: &str) -> Result<calib::HoldOut, String> {
    calib::HoldOut::from_name(v.trim())
        .ok_or_else(|| format!("'{}' is not frames or stars", short(v)))
}

/// The hold-out of `--cross-validate` ([`hold_out_name`]).
pub fn hold_out(v: &str) -> Result<calib::HoldOut, Error> {
    hold_out_name(v).map_err(|m| arg_err("--cross-validate", m))
}

/// Field angles (degrees) and temperatures (°C) of a trace grid: each plausible, the grid
/// within [`MAX_TRACE_POINTS`].
pub fn trace_grid(alpha_deg: &str, temp_c: &str) -> Result<(), Error> {
    let alphas = parse_range(alpha_deg, "--alpha-deg")?;
    let temps = parse_range(temp_c, "--temp-c")?;
    if let Some(a) = alphas.iter().find(|a| !(a.abs() < 90.0)) {
        return Err(arg_err(
            "--alpha-deg",
            format!("{}: a field angle lies in (-90, 90) deg", num_text(*a)),
        ));
    }
    if let Some((t, what)) = temps
        .iter()
        .find_map(|&t| ranges::problem("temp_c", t).map(|w| (t, w)))
    {
        return Err(arg_err("--temp-c", format!("{} is {what}", num_text(t))));
    }
    check_trace_grid(&alphas, &temps)
}

/// The diagnosis's cross-validation folds: 2 to [`MAX_FOLDS`].
pub fn folds(v: usize) -> Result<(), Error> {
    count("--folds", v, 2, MAX_FOLDS, "folds")
}

/// A family-wise significance level, in (0, 1).
pub fn alpha(v: f64) -> Result<(), Error> {
    if !(v > 0.0 && v < 1.0) {
        return Err(arg_err(
            "--alpha",
            format!("{} must lie in (0, 1)", num_text(v)),
        ));
    }
    Ok(())
}

/// Bootstrap resamples of a diagnosis's stability: 0 (not measured) to the core's maximum.
pub fn stability(v: usize) -> Result<(), Error> {
    count(
        "--stability",
        v,
        0,
        diagnose::select::MAX_RESAMPLES,
        "resamples",
    )
}

/// Most (field angle, temperature) points a lens command traces.
pub const MAX_TRACE_POINTS: usize = 1_000_000;

/// Refuses a grid of `alphas x temps` points above [`MAX_TRACE_POINTS`].
pub fn check_trace_grid(alphas: &[f64], temps: &[f64]) -> Result<(), Error> {
    let n = alphas.len().saturating_mul(temps.len());
    if n > MAX_TRACE_POINTS {
        return Err(arg_err(
            "--alpha-deg, --temp-c",
            format!(
                "{} field angles x {} temperatures = {n} points; at most {MAX_TRACE_POINTS}",
                alphas.len(),
                temps.len()
            ),
        ));
    }
    Ok(())
}

/// Parses `start:stop:step` or a comma-separated list of numbers.
pub fn parse_range(s: &str, what: &str) -> Result<Vec<f64>, Error> {
    let bad = |m: &str| arg_err(what, format!("'{}': {m}", short(s)));
    let nums = |t: &str| t.trim().parse::<f64>().ok().filter(|v| v.is_finite());
    if s.contains(':') {
        let p: Vec<f64> = s
            .split(':')
            .map(nums)
            .collect::<Option<_>>()
            .ok_or_else(|| bad("expected start:stop:step"))?;
        if p.len() != 3 || p[2] == 0.0 || (p[1] - p[0]) * p[2] < 0.0 {
            return Err(bad("expected start:stop:step with a step towards stop"));
        }
        let n = ((p[1] - p[0]) / p[2] + 1e-9).floor() as usize;
        if n > 100_000 {
            return Err(bad("more than 100000 values"));
        }
        Ok((0..=n).map(|i| p[0] + i as f64 * p[2]).collect())
    } else {
        s.split(',')
            .map(nums)
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| bad("expected numbers"))
    }
}

/// Largest frame stride of the GEO scenario (its 2881 frames then give one).
pub const MAX_STRIDE: usize = 10_000;

/// The options of the GEO scenario (seed 000 sec. 5): 2..=1000 stars a frame, a simulated
/// noise, a stride of at least one frame.
pub fn geo(stars: usize, noise_px: f64, stride: usize) -> Result<(), Error> {
    count("--stars", stars, 2, 1000, "stars a frame")?;
    sim_noise(noise_px)?;
    count("--stride", stride, 1, MAX_STRIDE, "")
}
