//! Monte Carlo error budgets, in memory or streamed to a file.

use crate::errors::{detach, err};
use numpy::ndarray::Array1;
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use starcal_core::Model;

/// The cells and trials of a Monte Carlo result dict (the dict of `montecarlo`, possibly merged
/// from a cluster): one cell per row.
fn from_dict(
    result: &Bound<'_, PyDict>,
) -> PyResult<(
    Vec<starcal::montecarlo::Cell>,
    Vec<starcal::montecarlo::Trial>,
)> {
    use starcal::montecarlo as mc;
    let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
        result
            .get_item(k)?
            .ok_or_else(|| PyValueError::new_err(format!("the result has no column '{k}'")))
    };
    let f64s = |k: &str| -> PyResult<Vec<f64>> { get(k)?.extract() };
    let i64s = |k: &str| -> PyResult<Vec<i64>> { get(k)?.extract() };
    let (noise, stars, t0, t1) = (
        f64s("noise_px")?,
        i64s("stars")?,
        f64s("t_min_c")?,
        f64s("t_max_c")?,
    );
    let models: Vec<String> = get("model")?.extract()?;
    let conv: Vec<bool> = get("converged")?.extract()?;
    let trial = i64s("trial")?;
    let cols = [
        f64s("f_err_px")?,
        f64s("x0_err_px")?,
        f64s("y0_err_px")?,
        f64s("interstar_arcsec")?,
        f64s("rms_px")?,
        f64s("attitude_err_arcsec")?,
    ];
    let n = trial.len();
    let lens = [
        noise.len(),
        stars.len(),
        t0.len(),
        t1.len(),
        models.len(),
        conv.len(),
    ];
    if lens
        .iter()
        .chain(cols.iter().map(Vec::len).collect::<Vec<_>>().iter())
        .any(|&l| l != n)
    {
        return Err(PyValueError::new_err(
            "the result's columns differ in length",
        ));
    }
    let mut grid = Vec::with_capacity(n);
    let mut trials = Vec::with_capacity(n);
    for i in 0..n {
        let model = Model::from_name(&models[i]).ok_or_else(|| {
            PyValueError::new_err(format!("row {i}: unknown model '{}'", models[i]))
        })?;
        grid.push(mc::Cell {
            noise_px: noise[i],
            stars: usize::try_from(stars[i]).unwrap_or(0),
            t_min_c: t0[i],
            t_max_c: t1[i],
            model,
        });
        trials.push(mc::Trial {
            cell: i,
            trial: usize::try_from(trial[i]).unwrap_or(0),
            converged: conv[i],
            f_err_px: cols[0][i],
            x0_err_px: cols[1][i],
            y0_err_px: cols[2][i],
            interstar_arcsec: cols[3][i],
            rms_px: cols[4][i],
            attitude_err_arcsec: cols[5][i],
        });
    }
    Ok((grid, trials))
}

fn settings(frames: usize, seed: u64, n: usize) -> starcal::montecarlo::Settings {
    starcal::montecarlo::Settings {
        frames,
        trials: n,
        seed,
        thermal_ppm_per_c: 0.0,
    }
}

/// Writes a Monte Carlo result (the dict of `montecarlo`, possibly merged from a cluster) to
/// `path` with the CLI's writers: Parquet if the name ends in `.parquet`, CSV otherwise.
#[pyfunction]
pub(crate) fn write_montecarlo(
    path: &str,
    result: &Bound<'_, PyDict>,
    frames: usize,
    seed: u64,
) -> PyResult<()> {
    let (grid, trials) = from_dict(result)?;
    let s = settings(frames, seed, trials.len());
    starcal::montecarlo::write(std::path::Path::new(path), &grid, &s, &trials).map_err(err)
}

/// A Monte Carlo file written piece by piece (`starcal::montecarlo::TrialWriter`): `write` adds
/// the rows of a result dict, `close` completes the file and returns its number of trials. The
/// file appears at `path` only when closed; a writer dropped unclosed leaves none.
#[pyclass(module = "starcal._starcal", name = "MontecarloWriter")]
pub(crate) struct PyTrialWriter {
    inner: Option<starcal::montecarlo::TrialWriter>,
    frames: usize,
    seed: u64,
}

#[pymethods]
impl PyTrialWriter {
    #[new]
    fn new(path: &str, frames: usize, seed: u64) -> PyResult<Self> {
        Ok(PyTrialWriter {
            inner: Some(
                starcal::montecarlo::TrialWriter::create(std::path::Path::new(path))
                    .map_err(err)?,
            ),
            frames,
            seed,
        })
    }

    /// Adds the trials of `result` (a dict of `montecarlo`).
    fn write(&mut self, py: Python<'_>, result: &Bound<'_, PyDict>) -> PyResult<()> {
        let (grid, trials) = from_dict(result)?;
        let s = settings(self.frames, self.seed, trials.len());
        let w = self
            .inner
            .as_mut()
            .ok_or_else(|| PyValueError::new_err("the writer is closed"))?;
        detach(py, || w.write(&grid, &s, &trials))?.map_err(err)
    }

    /// Completes the file; returns the number of trials in it.
    fn close(&mut self) -> PyResult<usize> {
        let w = self
            .inner
            .take()
            .ok_or_else(|| PyValueError::new_err("the writer is closed"))?;
        w.finish().map_err(err)
    }
}

/// Monte Carlo error budget (`starcal montecarlo`): trials `trial_range` (default all) of every
/// cell of the grid; returns a dict of (N,) arrays, one row per trial.
#[pyfunction]
#[pyo3(signature = (noise_px, stars, temps, models, frames=1, trials=100, seed=2017, thermal_ppm_per_c=19.0, threads=0, trial_range=None))]
pub(crate) fn montecarlo(
    py: Python<'_>,
    noise_px: Vec<f64>,
    stars: Vec<usize>,
    temps: Vec<(f64, f64)>,
    models: Vec<String>,
    frames: usize,
    trials: usize,
    seed: u64,
    thermal_ppm_per_c: f64,
    threads: usize,
    trial_range: Option<(usize, usize)>,
) -> PyResult<Bound<'_, PyDict>> {
    use starcal::montecarlo as mc;
    let temps_s: Vec<String> = temps.iter().map(|(a, b)| format!("{a}:{b}")).collect();
    let grid = mc::cells(
        &noise_px,
        &stars,
        &mc::parse_temps(&temps_s).map_err(err)?,
        &mc::parse_models(&models).map_err(err)?,
    )
    .map_err(err)?;
    let s = mc::Settings {
        frames,
        trials,
        seed,
        thermal_ppm_per_c,
    };
    let res = detach(py, || mc::run(&grid, &s, trial_range, threads, false))?.map_err(err)?;
    let d = PyDict::new(py);
    let col = |f: &dyn Fn(&mc::Trial) -> f64| Array1::from(res.iter().map(f).collect::<Vec<_>>());
    d.set_item(
        "cell",
        Array1::from(res.iter().map(|r| r.cell as i64).collect::<Vec<_>>()).into_pyarray(py),
    )?;
    d.set_item(
        "trial",
        Array1::from(res.iter().map(|r| r.trial as i64).collect::<Vec<_>>()).into_pyarray(py),
    )?;
    d.set_item("noise_px", col(&|r| grid[r.cell].noise_px).into_pyarray(py))?;
    d.set_item(
        "stars",
        Array1::from(
            res.iter()
                .map(|r| grid[r.cell].stars as i64)
                .collect::<Vec<_>>(),
        )
        .into_pyarray(py),
    )?;
    d.set_item("t_min_c", col(&|r| grid[r.cell].t_min_c).into_pyarray(py))?;
    d.set_item("t_max_c", col(&|r| grid[r.cell].t_max_c).into_pyarray(py))?;
    d.set_item(
        "model",
        res.iter()
            .map(|r| grid[r.cell].model.name())
            .collect::<Vec<_>>(),
    )?;
    d.set_item(
        "converged",
        res.iter().map(|r| r.converged).collect::<Vec<_>>(),
    )?;
    d.set_item("f_err_px", col(&|r| r.f_err_px).into_pyarray(py))?;
    d.set_item("x0_err_px", col(&|r| r.x0_err_px).into_pyarray(py))?;
    d.set_item("y0_err_px", col(&|r| r.y0_err_px).into_pyarray(py))?;
    d.set_item(
        "interstar_arcsec",
        col(&|r| r.interstar_arcsec).into_pyarray(py),
    )?;
    d.set_item("rms_px", col(&|r| r.rms_px).into_pyarray(py))?;
    d.set_item(
        "attitude_err_arcsec",
        col(&|r| r.attitude_err_arcsec).into_pyarray(py),
    )?;
    Ok(d)
}
