//! `starcal montecarlo`: error budgets of the batch calibration over a grid of settings.
//!
//! Each cell of the grid (centroid noise × stars per frame × temperature range × calibrated
//! model) runs `trials` independent trials. A trial simulates `frames` frames at random
//! attitudes from the bundled Hipparcos-2 catalog through the truth camera (seed 001's sensor:
//! radial3, `f = 2886.5 px`, `k1 = 3e-8 px⁻²`, principal point at the centre), whose focal length
//! drifts by `thermal_ppm_per_c` ppm/°C with the frame's temperature (drawn uniformly in the
//! cell's range, about its middle; 19 ppm/°C is what the diagnosis measured on seed 000's
//! ray-traced lens), calibrates the cell's model (all its parameters free, no temperature term)
//! and records the errors against the truth.
//!
//! A trial's random stream is `Rng::for_trial(seed ⊕ cell hash, trial)`, so its result depends
//! only on the seed, the cell and the trial number: not on the thread count, the order of the
//! work, or which process runs it (the Python front end splits trials over Dask workers and
//! gets the same numbers bit for bit).

use crate::options;
use rayon::prelude::*;
use starcal_core::calib::{self, CalibOptions};
use starcal_core::catalog::Catalog;
use starcal_core::error::num_text;
use starcal_core::sim::{simulate_frame_at, Rng, SimOptions, SkyAt};
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, ARCSEC_PER_RAD};
use std::fmt::Write as _;

/// One cell of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    /// Centroid noise, pixels (1-sigma per axis).
    pub noise_px: f64,
    /// Stars per frame (the brightest).
    pub stars: usize,
    /// Lowest temperature, °C.
    pub t_min_c: f64,
    /// Highest temperature, °C.
    pub t_max_c: f64,
    /// Calibrated model.
    pub model: Model,
}

/// Settings shared by every cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Frames per trial.
    pub frames: usize,
    /// Trials per cell.
    pub trials: usize,
    /// Seed.
    pub seed: u64,
    /// Focal-length drift of the truth, ppm per °C.
    pub thermal_ppm_per_c: f64,
}

/// The result of one trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// Index of the cell.
    pub cell: usize,
    /// Trial number within the cell.
    pub trial: usize,
    /// The calibration converged.
    pub converged: bool,
    /// Calibrated minus true focal length at the middle temperature, pixels.
    pub f_err_px: f64,
    /// Principal-point errors, pixels.
    pub x0_err_px: f64,
    /// Principal-point errors, pixels.
    pub y0_err_px: f64,
    /// Interstar statistic after calibration (seed 001 eq. 19), arc-seconds.
    pub interstar_arcsec: f64,
    /// Pixel residual RMS after calibration.
    pub rms_px: f64,
    /// RMS over the frames of the attitude error, arc-seconds.
    pub attitude_err_arcsec: f64,
}

/// The truth camera of the campaign (seed 001's sensor).
pub fn truth_camera() -> Camera {
    Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3).with(Param::K1, 3e-8)
}

fn cell_hash(c: &Cell) -> u64 {
    // FNV-1a over the cell's settings: the same cell always gets the same stream
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(c.noise_px.to_bits());
    eat(c.stars as u64);
    eat(c.t_min_c.to_bits());
    eat(c.t_max_c.to_bits());
    eat(c.model as u64);
    h
}

/// The sky every trial's frames are drawn from: the bundled catalog's stars to [`MAG_LIMIT`] at
/// the default epoch.
pub fn sky() -> Result<SkyAt, Error> {
    Ok(SkyAt::new(&Catalog::bundled()?, &sim_options(0.0, 0)))
}

/// Faintest magnitude of a trial's stars.
pub const MAG_LIMIT: f64 = 6.5;

fn sim_options(noise_px: f64, stars: usize) -> SimOptions {
    SimOptions {
        mag_limit: MAG_LIMIT,
        noise_px,
        max_stars: Some(stars),
        ..SimOptions::default()
    }
}

/// Runs trial `trial` of `cell` on [`sky`].
pub fn run_trial(sky: &SkyAt, cell: &Cell, s: &Settings, index: usize, trial: usize) -> Trial {
    let mut rng = Rng::for_trial(s.seed ^ cell_hash(cell), trial as u64);
    let truth = truth_camera();
    let t_mid = 0.5 * (cell.t_min_c + cell.t_max_c);
    let opts = sim_options(cell.noise_px, cell.stars);
    let mut frames = Vec::with_capacity(s.frames);
    let mut qs: Vec<Quaternion> = Vec::with_capacity(s.frames);
    let mut tries = 0;
    while frames.len() < s.frames && tries < 10_000 {
        tries += 1;
        let q = rng.attitude();
        let t = rng.uniform_in(cell.t_min_c, cell.t_max_c.max(cell.t_min_c));
        let mut cam = truth;
        cam.set(
            Param::F,
            truth.get(Param::F) * (1.0 + s.thermal_ppm_per_c * 1e-6 * (t - t_mid)),
        );
        let Ok(st) = simulate_frame_at(&cam, q, sky, &opts, &mut rng) else {
            continue;
        };
        if st.len() < cell.stars {
            continue;
        }
        frames.push(starcal_core::sim::to_frame(&st, true));
        qs.push(q);
    }
    let failed = Trial {
        cell: index,
        trial,
        converged: false,
        f_err_px: f64::NAN,
        x0_err_px: f64::NAN,
        y0_err_px: f64::NAN,
        interstar_arcsec: f64::NAN,
        rms_px: f64::NAN,
        attitude_err_arcsec: f64::NAN,
    };
    if frames.len() < s.frames {
        return failed;
    }
    let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, cell.model);
    let Ok(r) = calib::calibrate(&nominal, &frames, &CalibOptions::all_free(&nominal)) else {
        return failed;
    };
    let Ok(m) = calib::metrics(&r.camera, &frames, &r.attitudes, None) else {
        return failed;
    };
    let att = (r
        .attitudes
        .iter()
        .zip(&qs)
        .map(|(a, q)| a.angle_to(*q).powi(2))
        .sum::<f64>()
        / qs.len().max(1) as f64)
        .sqrt()
        * ARCSEC_PER_RAD;
    Trial {
        cell: index,
        trial,
        converged: r.converged,
        f_err_px: r.camera.get(Param::F) - truth.get(Param::F),
        x0_err_px: r.camera.get(Param::X0) - truth.get(Param::X0),
        y0_err_px: r.camera.get(Param::Y0) - truth.get(Param::Y0),
        interstar_arcsec: m.delta_r_eq19_arcsec,
        rms_px: m.rms_px,
        attitude_err_arcsec: att,
    }
}

fn grid_err(field: &str, message: String) -> Error {
    Error::Input {
        file: String::from("(command line)"),
        line: 0,
        field: field.to_string(),
        message,
    }
}

/// Temperature ranges `lo:hi` (or a single temperature).
pub fn parse_temps(items: &[String]) -> Result<Vec<(f64, f64)>, Error> {
    items
        .iter()
        .map(|t| {
            let bad = || {
                grid_err(
                    "--temps",
                    format!(
                        "'{}' is not lo:hi in degrees C",
                        starcal_core::error::short(t)
                    ),
                )
            };
            let (lo, hi) = match t.split_once(':') {
                Some((a, b)) => (a.trim().parse::<f64>(), b.trim().parse::<f64>()),
                None => (t.trim().parse::<f64>(), t.trim().parse::<f64>()),
            };
            match (lo, hi) {
                (Ok(lo), Ok(hi)) if lo.is_finite() && hi.is_finite() && lo <= hi => {
                    match [lo, hi]
                        .into_iter()
                        .find_map(|v| starcal_core::ranges::problem("temp_c", v))
                    {
                        Some(what) => Err(grid_err(
                            "--temps",
                            format!("'{}': a temperature {what}", starcal_core::error::short(t)),
                        )),
                        None => Ok((lo, hi)),
                    }
                }
                _ => Err(bad()),
            }
        })
        .collect()
}

/// Model names.
pub fn parse_models(items: &[String]) -> Result<Vec<Model>, Error> {
    items
        .iter()
        .map(|m| match Model::from_name(m.trim()) {
            Some(Model::AngleThermal) | None => Err(grid_err(
                "--models",
                format!("'{m}': the campaign calibrates pinhole, radial3 or brown"),
            )),
            Some(x) => Ok(x),
        })
        .collect()
}

/// The cells of a grid, in the order noise, stars, temperature range, model (last fastest);
/// more cells than [`MAX_TRIALS`] (one trial each) are refused before they are built.
pub fn cells(
    noise: &[f64],
    stars: &[usize],
    temps: &[(f64, f64)],
    models: &[Model],
) -> Result<Vec<Cell>, Error> {
    let n = noise
        .len()
        .saturating_mul(stars.len())
        .saturating_mul(temps.len())
        .saturating_mul(models.len());
    if n > MAX_TRIALS {
        return Err(options::arg_err(
            "--noise-px, --stars, --temps, --models",
            format!("{n} cells: at most {MAX_TRIALS} in all (a trial each)"),
        ));
    }
    let mut out = Vec::with_capacity(n);
    for &n in noise {
        for &k in stars {
            for &(lo, hi) in temps {
                for &m in models {
                    out.push(Cell {
                        noise_px: n,
                        stars: k,
                        t_min_c: lo,
                        t_max_c: hi,
                        model: m,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Most trials of a campaign, over all cells (about 144 s of work on two cores).
pub const MAX_TRIALS: usize = 1_000_000;

/// Most frames per trial.
pub const MAX_FRAMES_PER_TRIAL: usize = 1000;

/// Most stars per frame of a cell.
pub const MAX_STARS_PER_FRAME: usize = 10_000;

/// Checks a campaign before it runs (the one check of `starcal montecarlo`'s options, of
/// Python's `montecarlo` and of [`run`]): each cell's noise ([`options::sim_noise`]), stars
/// (3 to [`MAX_STARS_PER_FRAME`]) and temperature range (`lo <= hi`), at least one cell,
/// 1 to [`MAX_FRAMES_PER_TRIAL`] frames, 1 to [`MAX_TRIALS`] trials in all, the thermal
/// coefficient within +-1e4 ppm/C and the threads ([`options::threads`]).
pub fn check(grid: &[Cell], s: &Settings, threads: usize) -> Result<(), Error> {
    for c in grid {
        options::sim_noise(c.noise_px)?;
    }
    for c in grid {
        options::count(
            "--stars",
            c.stars,
            3,
            MAX_STARS_PER_FRAME,
            "stars per frame",
        )?;
    }
    if let Some(c) = grid.iter().find(|c| !(c.t_min_c <= c.t_max_c)) {
        return Err(options::arg_err(
            "--temps",
            format!(
                "{}:{}: a range lo:hi needs lo <= hi",
                num_text(c.t_min_c),
                num_text(c.t_max_c)
            ),
        ));
    }
    options::count(
        "--frames",
        s.frames,
        1,
        MAX_FRAMES_PER_TRIAL,
        "frames per trial",
    )?;
    if grid.is_empty() {
        return Err(options::arg_err(
            "--noise-px, --stars, --temps, --models",
            String::from("a campaign needs at least one value of each"),
        ));
    }
    if s.trials == 0 || grid.len().saturating_mul(s.trials) > MAX_TRIALS {
        return Err(options::arg_err(
            "--trials",
            format!(
                "{} cells x {} trials: at least 1 and at most {MAX_TRIALS} trials in all",
                grid.len(),
                s.trials,
            ),
        ));
    }
    options::number(
        "--thermal-ppm-per-c",
        s.thermal_ppm_per_c,
        -1e4,
        1e4,
        " ppm/C",
    )?;
    options::threads(threads)
}

/// Runs trials `range` (default: all) of every cell on `threads` threads (0: all cores), with a
/// progress bar on stderr when `progress`.
pub fn run(
    grid: &[Cell],
    s: &Settings,
    range: Option<(usize, usize)>,
    threads: usize,
    progress: bool,
) -> Result<Vec<Trial>, Error> {
    // bounded before anything is allocated: the trials' rows and their time
    check(grid, s, threads)?;
    let sky = sky()?;
    let (a, b) = range.unwrap_or((0, s.trials));
    let work: Vec<(usize, usize)> = (0..grid.len())
        .flat_map(|c| (a..b.min(s.trials)).map(move |t| (c, t)))
        .collect();
    let bar = if progress {
        indicatif::ProgressBar::new(work.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|_| Error::InvalidParameter {
            name: "threads",
            reason: "cannot start the worker threads",
        })?;
    let out = pool.install(|| {
        work.par_iter()
            .map(|&(c, t)| {
                let r = run_trial(&sky, &grid[c], s, c, t);
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    Ok(out)
}

/// The columns of a campaign's file, one row per trial ([`to_csv`], [`to_parquet`]): name and
/// meaning with its unit, in file order (the CLI's `--out` help and its message after writing
/// print them).
pub const COLUMNS: [(&str, &str); 15] = [
    ("noise_px", "the cell's centroid noise, px (1-sigma, each axis)"),
    ("stars", "the cell's stars per frame"),
    ("t_min_c", "the cell's lowest frame temperature, C"),
    ("t_max_c", "the cell's highest frame temperature, C"),
    ("model", "the calibrated model (radial3, brown, ...)"),
    ("frames", "frames per trial"),
    ("seed", "the campaign's seed"),
    ("trial", "the trial's number within its cell"),
    ("converged", "the calibration converged"),
    ("f_err_px", "calibrated minus true focal length at the middle temperature, px"),
    ("x0_err_px", "calibrated minus true principal point x, px"),
    ("y0_err_px", "calibrated minus true principal point y, px"),
    ("interstar_arcsec", "interstar statistic after the calibration (seed 001 eq. 19), arcsec"),
    ("rms_px", "RMS pixel residual after the calibration, px"),
    (
        "attitude_err_arcsec",
        "RMS over the trial's frames of the angle between the attitude fitted with the camera and the true attitude, arcsec (it absorbs a principal-point error: not the attitude accuracy of the calibrated sensor)",
    ),
];

/// The long help of `--out`: the file's format and [`COLUMNS`], one line each.
pub fn columns_help() -> String {
    let mut t = String::from(
        "Write every trial here, one row per trial: Parquet if the name ends in .parquet, CSV otherwise.\n\nThe columns, in file order:",
    );
    for (name, what) in COLUMNS {
        let _ = write!(t, "\n  {name}: {what}");
    }
    t
}

/// The trials as CSV.
pub fn to_csv(grid: &[Cell], s: &Settings, trials: &[Trial]) -> String {
    let mut t = csv_header();
    csv_rows(&mut t, grid, s, trials);
    t
}

/// The CSV header line of [`to_csv`].
fn csv_header() -> String {
    let names: Vec<&str> = COLUMNS.iter().map(|c| c.0).collect();
    names.join(",") + "\n"
}

/// The CSV rows of [`to_csv`], appended to `t`.
fn csv_rows(t: &mut String, grid: &[Cell], s: &Settings, trials: &[Trial]) {
    for r in trials {
        let c = &grid[r.cell];
        let _ = writeln!(
            t,
            "{},{},{},{},{},{},{},{},{},{:.9e},{:.9e},{:.9e},{:.9e},{:.9e},{:.9e}",
            c.noise_px,
            c.stars,
            c.t_min_c,
            c.t_max_c,
            c.model.name(),
            s.frames,
            s.seed,
            r.trial,
            r.converged,
            r.f_err_px,
            r.x0_err_px,
            r.y0_err_px,
            r.interstar_arcsec,
            r.rms_px,
            r.attitude_err_arcsec
        );
    }
}

/// The Parquet schema of [`to_parquet`]: the columns of [`to_csv`], typed.
const PARQUET_SCHEMA: &str = "message montecarlo {
    REQUIRED DOUBLE noise_px;
    REQUIRED INT64 stars;
    REQUIRED DOUBLE t_min_c;
    REQUIRED DOUBLE t_max_c;
    REQUIRED BYTE_ARRAY model (UTF8);
    REQUIRED INT64 frames;
    REQUIRED INT64 seed (INTEGER(64, false));
    REQUIRED INT64 trial;
    REQUIRED BOOLEAN converged;
    REQUIRED DOUBLE f_err_px;
    REQUIRED DOUBLE x0_err_px;
    REQUIRED DOUBLE y0_err_px;
    REQUIRED DOUBLE interstar_arcsec;
    REQUIRED DOUBLE rms_px;
    REQUIRED DOUBLE attitude_err_arcsec;
}";

/// The trials as a Parquet file (one row group, uncompressed, plain encoding; the columns and
/// order of [`to_csv`], floats as full doubles rather than the CSV's ten digits).
pub fn to_parquet(grid: &[Cell], s: &Settings, trials: &[Trial]) -> Result<Vec<u8>, Error> {
    let mut buf = Vec::new();
    let mut w = parquet_writer(&mut buf)?;
    parquet_row_group(&mut w, grid, s, trials)?;
    w.close().map_err(parquet_error)?;
    Ok(buf)
}

#[allow(
    clippy::needless_pass_by_value,
    reason = "the error of map_err, taken as it comes"
)]
fn parquet_error(e: parquet::errors::ParquetError) -> Error {
    Error::Input {
        file: "(parquet output)".into(),
        line: 0,
        field: String::new(),
        message: e.to_string(),
    }
}

/// A Parquet writer of [`PARQUET_SCHEMA`] into `sink`.
fn parquet_writer<W: std::io::Write + Send>(
    sink: W,
) -> Result<parquet::file::writer::SerializedFileWriter<W>, Error> {
    use parquet::file::properties::WriterProperties;
    use std::sync::Arc;
    let schema = Arc::new(
        parquet::schema::parser::parse_message_type(PARQUET_SCHEMA).map_err(parquet_error)?,
    );
    let props = Arc::new(WriterProperties::builder().build());
    parquet::file::writer::SerializedFileWriter::new(sink, schema, props).map_err(parquet_error)
}

/// Writes `trials` as one row group of `w`.
fn parquet_row_group<W: std::io::Write + Send>(
    w: &mut parquet::file::writer::SerializedFileWriter<W>,
    grid: &[Cell],
    s: &Settings,
    trials: &[Trial],
) -> Result<(), Error> {
    use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
    let fail = parquet_error;
    let mut rg = w.next_row_group().map_err(fail)?;
    let cell = |r: &Trial| &grid[r.cell];
    /// How each column of the schema is filled.
    enum Col<'a> {
        F64(Box<dyn Fn(&Trial) -> f64 + 'a>),
        I64(Box<dyn Fn(&Trial) -> i64 + 'a>),
        Model,
        Converged,
    }
    // schema order
    let cols = [
        Col::F64(Box::new(|r| cell(r).noise_px)),
        Col::I64(Box::new(|r| cell(r).stars as i64)),
        Col::F64(Box::new(|r| cell(r).t_min_c)),
        Col::F64(Box::new(|r| cell(r).t_max_c)),
        Col::Model,
        Col::I64(Box::new(|_| s.frames as i64)),
        Col::I64(Box::new(|_| s.seed as i64)),
        Col::I64(Box::new(|r| r.trial as i64)),
        Col::Converged,
        Col::F64(Box::new(|r| r.f_err_px)),
        Col::F64(Box::new(|r| r.x0_err_px)),
        Col::F64(Box::new(|r| r.y0_err_px)),
        Col::F64(Box::new(|r| r.interstar_arcsec)),
        Col::F64(Box::new(|r| r.rms_px)),
        Col::F64(Box::new(|r| r.attitude_err_arcsec)),
    ];
    for c in cols {
        let Some(mut col) = rg.next_column().map_err(fail)? else {
            break;
        };
        match c {
            Col::F64(f) => {
                let v: Vec<f64> = trials.iter().map(f).collect();
                col.typed::<DoubleType>()
                    .write_batch(&v, None, None)
                    .map_err(fail)?;
            }
            Col::I64(f) => {
                let v: Vec<i64> = trials.iter().map(f).collect();
                col.typed::<Int64Type>()
                    .write_batch(&v, None, None)
                    .map_err(fail)?;
            }
            Col::Converged => {
                let v: Vec<bool> = trials.iter().map(|r| r.converged).collect();
                col.typed::<BoolType>()
                    .write_batch(&v, None, None)
                    .map_err(fail)?;
            }
            Col::Model => {
                let v: Vec<ByteArray> = trials
                    .iter()
                    .map(|r| ByteArray::from(cell(r).model.name()))
                    .collect();
                col.typed::<ByteArrayType>()
                    .write_batch(&v, None, None)
                    .map_err(fail)?;
            }
        }
        col.close().map_err(fail)?;
    }
    rg.close().map_err(fail)?;
    Ok(())
}

/// A Monte Carlo file written in pieces (Parquet if the name ends in `.parquet`, CSV otherwise;
/// the bytes of [`write()`] when given all the trials in one piece): each [`TrialWriter::write`]
/// adds trials (a Parquet row group, or CSV rows), so a campaign streamed to disk holds one piece
/// in memory. The file is written beside `path` and renamed onto it by
/// [`TrialWriter::finish`]; a writer dropped before that leaves no file.
pub struct TrialWriter {
    path: std::path::PathBuf,
    tmp: std::path::PathBuf,
    inner: Option<Sink>,
    rows: usize,
}

enum Sink {
    Csv(std::io::BufWriter<std::fs::File>),
    Parquet(Box<parquet::file::writer::SerializedFileWriter<std::fs::File>>),
}

impl TrialWriter {
    /// Starts the file at `path` (its directory made if missing).
    pub fn create(path: &std::path::Path) -> Result<Self, Error> {
        let fail = |e: std::io::Error| crate::files::write_error(path, &e);
        let tmp = crate::files::temp_beside(path)?;
        let file = std::fs::File::create(&tmp).map_err(fail)?;
        let inner = if is_parquet(path) {
            match parquet_writer(file) {
                Ok(w) => Sink::Parquet(Box::new(w)),
                Err(e) => {
                    let _ = std::fs::remove_file(&tmp);
                    return Err(e);
                }
            }
        } else {
            use std::io::Write as _;
            let mut w = std::io::BufWriter::new(file);
            if let Err(e) = w.write_all(csv_header().as_bytes()) {
                let _ = std::fs::remove_file(&tmp);
                return Err(fail(e));
            }
            Sink::Csv(w)
        };
        Ok(TrialWriter {
            path: path.to_path_buf(),
            tmp,
            inner: Some(inner),
            rows: 0,
        })
    }

    /// Adds `trials` (cells indexed into `grid`).
    pub fn write(&mut self, grid: &[Cell], s: &Settings, trials: &[Trial]) -> Result<(), Error> {
        if trials.iter().any(|r| r.cell >= grid.len()) {
            return Err(Error::InvalidParameter {
                name: "trials",
                reason: "a trial's cell is not in the grid",
            });
        }
        match &mut self.inner {
            Some(Sink::Csv(w)) => {
                use std::io::Write as _;
                let mut t = String::new();
                csv_rows(&mut t, grid, s, trials);
                w.write_all(t.as_bytes())
                    .map_err(|e| crate::files::write_error(&self.path, &e))?;
            }
            Some(Sink::Parquet(w)) => parquet_row_group(w, grid, s, trials)?,
            None => {
                return Err(Error::InvalidParameter {
                    name: "trials",
                    reason: "the file is already finished",
                })
            }
        }
        self.rows += trials.len();
        Ok(())
    }

    /// Completes the file and puts it at its path; returns the number of trials in it.
    pub fn finish(mut self) -> Result<usize, Error> {
        let path = self.path.clone();
        let fail = |e: std::io::Error| crate::files::write_error(&path, &e);
        let file = match self.inner.take() {
            Some(Sink::Csv(w)) => w.into_inner().map_err(|e| fail(e.into_error()))?,
            Some(Sink::Parquet(w)) => w.into_inner().map_err(parquet_error)?,
            None => return Ok(self.rows),
        };
        file.sync_all().map_err(fail)?;
        std::fs::rename(&self.tmp, &self.path).map_err(fail)?;
        Ok(self.rows)
    }
}

impl Drop for TrialWriter {
    fn drop(&mut self) {
        if self.inner.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// A campaign's file is Parquet if its name ends in `.parquet` (any case), CSV otherwise.
fn is_parquet(path: &std::path::Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("parquet"))
}

/// Writes the trials to `path`: Parquet if its name ends in `.parquet`, CSV otherwise.
pub fn write(
    path: &std::path::Path,
    grid: &[Cell],
    s: &Settings,
    trials: &[Trial],
) -> Result<(), Error> {
    if is_parquet(path) {
        crate::files::write_bytes(path, &to_parquet(grid, s, trials)?)
    } else {
        crate::files::write_bytes(path, to_csv(grid, s, trials).as_bytes())
    }
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.filter(|x| x.is_finite()) {
        s += x * x;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        math::sqrt(s / n as f64)
    }
}

/// Per-cell summary: RMS of each error over the trials.
pub fn summary(grid: &[Cell], trials: &[Trial]) -> String {
    let mut t = format!(
        "{:>8} {:>5} {:>13} {:>8} {:>6} {:>10} {:>10} {:>12} {:>10} {:>12}\n",
        "noise",
        "stars",
        "temp (C)",
        "model",
        "conv",
        "f (px)",
        "x0 (px)",
        "interstar\"",
        "rms px",
        "attitude\""
    );
    for (i, c) in grid.iter().enumerate() {
        let rs: Vec<&Trial> = trials.iter().filter(|r| r.cell == i).collect();
        let conv = rs.iter().filter(|r| r.converged).count();
        let _ = writeln!(
            t,
            "{:>8} {:>5} {:>13} {:>8} {:>6} {:>10.4} {:>10.4} {:>12.4} {:>10.4} {:>12.4}",
            c.noise_px,
            c.stars,
            format!("{}..{}", c.t_min_c, c.t_max_c),
            c.model.name(),
            format!("{conv}/{}", rs.len()),
            rms(rs.iter().map(|r| r.f_err_px)),
            rms(rs.iter().map(|r| r.x0_err_px)),
            rms(rs.iter().map(|r| r.interstar_arcsec)),
            rms(rs.iter().map(|r| r.rms_px)),
            rms(rs.iter().map(|r| r.attitude_err_arcsec)),
        );
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parquet_holds_the_csv_rows_as_typed_columns() {
        use parquet::file::reader::{FileReader, SerializedFileReader};
        use parquet::record::Field;
        let grid = cells(&[0.05, 0.2], &[10], &[(0.0, 0.0)], &[Model::Radial3]).unwrap();
        let s = Settings {
            frames: 1,
            trials: 3,
            seed: 4,
            thermal_ppm_per_c: 19.0,
        };
        let trials = run(&grid, &s, None, 1, false).unwrap();
        let bytes = to_parquet(&grid, &s, &trials).unwrap();
        assert_eq!(&bytes[..4], b"PAR1");
        let reader = SerializedFileReader::new(bytes::Bytes::from(bytes)).unwrap();
        assert_eq!(reader.metadata().file_metadata().num_rows(), 6);
        let csv = to_csv(&grid, &s, &trials);
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let rows: Vec<_> = reader
            .get_row_iter(None)
            .unwrap()
            .map(|r| r.unwrap())
            .collect();
        for (row, (t, line)) in rows.iter().zip(trials.iter().zip(csv.lines().skip(1))) {
            let names: Vec<&str> = row.get_column_iter().map(|(n, _)| n.as_str()).collect();
            assert_eq!(names, header);
            let field = |name: &str| {
                row.get_column_iter()
                    .find(|(n, _)| *n == name)
                    .unwrap()
                    .1
                    .clone()
            };
            assert_eq!(field("noise_px"), Field::Double(grid[t.cell].noise_px));
            assert_eq!(field("model"), Field::Str("radial3".into()));
            assert_eq!(field("trial"), Field::Long(t.trial as i64));
            assert_eq!(field("converged"), Field::Bool(t.converged));
            assert_eq!(field("rms_px"), Field::Double(t.rms_px));
            assert!(line.contains(&format!("{:.9e}", t.rms_px)));
        }
    }

    #[test]
    fn a_file_written_in_pieces_holds_the_trials_of_one_write() {
        use parquet::file::reader::{FileReader, SerializedFileReader};
        let grid = cells(&[0.05, 0.2], &[10], &[(0.0, 0.0)], &[Model::Radial3]).unwrap();
        let s = Settings {
            frames: 1,
            trials: 4,
            seed: 9,
            thermal_ppm_per_c: 19.0,
        };
        let trials = run(&grid, &s, None, 1, false).unwrap();
        let dir = std::env::temp_dir().join(format!("starcal-mc-pieces-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for name in ["t.csv", "t.parquet"] {
            let path = dir.join(name);
            let mut w = TrialWriter::create(&path).unwrap();
            for piece in trials.chunks(3) {
                w.write(&grid, &s, piece).unwrap();
            }
            assert!(!path.exists(), "the file appears only when finished");
            assert_eq!(w.finish().unwrap(), 8);
            let bytes = std::fs::read(&path).unwrap();
            if name == "t.csv" {
                assert_eq!(bytes, to_csv(&grid, &s, &trials).into_bytes());
            } else {
                let reader = SerializedFileReader::new(bytes::Bytes::from(bytes)).unwrap();
                assert_eq!(reader.metadata().num_row_groups(), 3);
                let whole = SerializedFileReader::new(bytes::Bytes::from(
                    to_parquet(&grid, &s, &trials).unwrap(),
                ))
                .unwrap();
                let a: Vec<_> = reader
                    .get_row_iter(None)
                    .unwrap()
                    .map(|r| r.unwrap())
                    .collect();
                let b: Vec<_> = whole
                    .get_row_iter(None)
                    .unwrap()
                    .map(|r| r.unwrap())
                    .collect();
                assert_eq!(a, b);
            }
        }
        // a writer dropped unfinished leaves nothing
        let path = dir.join("dropped.parquet");
        let mut w = TrialWriter::create(&path).unwrap();
        w.write(&grid, &s, &trials).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_grid_beyond_the_trials_in_all_is_refused_before_it_is_built() {
        let noise = vec![0.1; 1000];
        let stars = vec![10; 1000];
        let e = cells(&noise, &stars, &[(0.0, 0.0), (1.0, 2.0)], &[Model::Radial3]).unwrap_err();
        assert!(
            e.to_string().contains("2000000 cells: at most 1000000"),
            "{e}"
        );
    }

    #[test]
    fn trials_do_not_depend_on_threads_or_splitting() {
        let grid = cells(
            &[0.05],
            &[12],
            &[(0.0, 0.0), (-50.0, 0.0)],
            &[Model::Radial3],
        )
        .unwrap();
        let s = Settings {
            frames: 2,
            trials: 6,
            seed: 9,
            thermal_ppm_per_c: 19.0,
        };
        let one = run(&grid, &s, None, 1, false).unwrap();
        let two = run(&grid, &s, None, 2, false).unwrap();
        assert_eq!(one, two);
        let mut split = run(&grid, &s, Some((0, 4)), 2, false).unwrap();
        split.extend(run(&grid, &s, Some((4, 6)), 1, false).unwrap());
        split.sort_by_key(|r| (r.cell, r.trial));
        assert_eq!(one, split);
        assert!(one.iter().all(|r| r.converged));
        // a 50 C range with 19 ppm/C costs interstar accuracy
        let budget = |c: usize| {
            rms(one
                .iter()
                .filter(|r| r.cell == c)
                .map(|r| r.interstar_arcsec))
        };
        assert!(budget(1) > budget(0), "{} {}", budget(1), budget(0));
    }
}
