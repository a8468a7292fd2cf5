//! The thermal lens at the command line: chief-ray tables of a prescription (`starcal lens
//! trace`, [`starcal_core::optics`]) and the fit of seed 000's angle-temperature model (eq. 11,
//! [`starcal_core::camera::angle::fit`]) to a traced prescription or to a file of samples
//! (`starcal fit-angle-model`).

use crate::files::in_file;
use crate::options::parse_range;
use serde::Serialize;
use starcal_core::optics::Lens;
use starcal_core::{io, math, Error, ARCSEC_PER_RAD};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// The chief rays of `lens` at every field angle of `alpha_deg` and temperature of `temp_c`
/// (each `start:stop:step` or a comma list, [`parse_range`]; no `temp_c`: the prescription's
/// reference temperature `t_ref_c`): the CSV text and the `--json`
/// object of `starcal lens trace`. A field along +y images at -y on the detector (see
/// [`starcal_core::optics`]).
pub fn trace_table<'a>(
    lens: &'a Lens,
    prescription: &Path,
    alpha_deg: &str,
    temp_c: Option<&str>,
) -> Result<(String, TraceJson<'a>), Error> {
    let alphas = parse_range(alpha_deg, "--alpha-deg")?;
    let temps = match temp_c {
        Some(t) => parse_range(t, "--temp-c")?,
        None => vec![lens.prescription.t_ref_c],
    };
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
            let (x, y) = (0.0, -cr.h_mm);
            let _ = writeln!(
                csv,
                "{a},{t},{x:.9},{y:.9},{:.9},{:.9},{:.4},{:.9}",
                cr.h_mm,
                math::rad2deg(beta),
                (math::deg2rad(a) - beta) * ARCSEC_PER_RAD,
                math::rad2deg(cr.exit_angle)
            );
            rows.push(RayJson {
                alpha_deg: a,
                beta_deg: math::rad2deg(beta),
                exit_angle_deg: math::rad2deg(cr.exit_angle),
                h_mm: cr.h_mm,
                temp_c: t,
                x_mm: x,
                y_mm: y,
            });
        }
    }
    let t0 = lens.at(lens.prescription.t_ref_c);
    let v = TraceJson {
        focal_mm: lens.focal_mm,
        lens: &lens.prescription.name,
        paraxial_bfl_mm: t0.paraxial_bfl(),
        paraxial_efl_mm: t0.paraxial_efl(),
        rays: rows,
    };
    Ok((csv, v))
}

/// The `--json` object of `starcal lens trace` (fields in the printed, alphabetical order).
#[derive(Debug, Serialize)]
pub struct TraceJson<'a> {
    /// Focal length f of seed 000 eq. 12, mm.
    pub focal_mm: f64,
    /// The prescription's name.
    pub lens: &'a str,
    /// Paraxial back focal length at the reference temperature, mm.
    pub paraxial_bfl_mm: f64,
    /// Paraxial effective focal length at the reference temperature, mm.
    pub paraxial_efl_mm: f64,
    /// Each chief ray.
    pub rays: Vec<RayJson>,
}

/// One chief ray.
#[derive(Debug, Serialize)]
pub struct RayJson {
    /// Field angle, degrees.
    pub alpha_deg: f64,
    /// Image angle (seed 000 eq. 12), degrees.
    pub beta_deg: f64,
    /// Exit angle of the ray at the detector, degrees.
    pub exit_angle_deg: f64,
    /// Image height, mm.
    pub h_mm: f64,
    /// Temperature, °C.
    pub temp_c: f64,
    /// Image position x, mm.
    pub x_mm: f64,
    /// Image position y, mm (a field along +y images at -y).
    pub y_mm: f64,
}

/// Samples of the angle model: field angle alpha and image angle beta (radians) at a
/// temperature (°C).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AngleSamples {
    /// Field angles, radians.
    pub alpha: Vec<f64>,
    /// Image (emergent) angles, radians.
    pub beta: Vec<f64>,
    /// Temperatures, °C.
    pub temp_c: Vec<f64>,
}

/// The samples of `input`: a lens prescription (`.toml`) traced at the field angles
/// `alpha_deg` and temperatures `temp_c`, or a CSV with the columns `alpha_deg,beta_deg,temp_c`
/// (any order, `#` comments; read by [`io::csv::Table`]); errors name the file, line and field.
pub fn angle_samples(input: &Path, alpha_deg: &str, temp_c: &str) -> Result<AngleSamples, Error> {
    if input.extension().is_some_and(|e| e == "toml") {
        let lens = io::load_lens(input)?;
        let alphas: Vec<f64> = parse_range(alpha_deg, "--alpha-deg")?
            .into_iter()
            .map(math::deg2rad)
            .collect();
        let temps = parse_range(temp_c, "--temp-c")?;
        let s = lens
            .sample(&alphas, &temps)
            .map_err(|e| in_file(input, e))?;
        return Ok(AngleSamples {
            alpha: s.iter().map(|x| x.alpha).collect(),
            beta: s.iter().map(|x| x.beta).collect(),
            temp_c: s.iter().map(|x| x.t_c).collect(),
        });
    }
    let name = input.display().to_string();
    let bytes = std::fs::read(input)
        .map_err(|e| Error::input(name.clone(), 0, "", format!("cannot read: {e}")))?;
    let table = io::csv::Table::parse(&bytes, &name)?;
    let names = ["alpha_deg", "beta_deg", "temp_c"];
    let cols = [
        table.required_column(names[0])?,
        table.required_column(names[1])?,
        table.required_column(names[2])?,
    ];
    let mut out = AngleSamples::default();
    for rec in table.records() {
        let rec = rec?;
        let mut v = [0.0; 3];
        for k in 0..3 {
            v[k] = rec.required(cols[k], names[k])?;
        }
        // field angles of a lens: 0 to 90 degrees; temperatures plausible
        for k in 0..2 {
            if !(0.0..90.0).contains(&v[k]) {
                return Err(rec.error(
                    names[k],
                    format!(
                        "{} is outside [0, 90) degrees",
                        starcal_core::error::num_text(v[k])
                    ),
                ));
            }
        }
        if let Some(what) = starcal_core::ranges::problem("temp_c", v[2]) {
            return Err(rec.error(
                "temp_c",
                format!("{} is {what}", starcal_core::error::num_text(v[2])),
            ));
        }
        out.alpha.push(math::deg2rad(v[0]));
        out.beta.push(math::deg2rad(v[1]));
        out.temp_c.push(v[2]);
    }
    Ok(out)
}

/// The angle model fitted to samples: a1..a7 of seed 000 eq. 11 and the RMS of alpha - beta
/// before and after it, radians.
#[derive(Debug, Clone, PartialEq)]
pub struct AngleFit {
    /// Samples fitted.
    pub samples: usize,
    /// a1..a7.
    pub coefficients: [f64; 7],
    /// RMS of alpha - beta, radians.
    pub rms_before: f64,
    /// RMS of alpha - model(beta, t), radians.
    pub rms_after: f64,
}

/// Fits the angle model to `s` (without the thermal terms a4..a6 unless `thermal`); errors
/// name `input`.
pub fn fit_angle_model(input: &Path, s: &AngleSamples, thermal: bool) -> Result<AngleFit, Error> {
    let (a, rms) = starcal_core::camera::angle::fit(&s.alpha, &s.beta, &s.temp_c, thermal)
        .map_err(|e| in_file(input, e))?;
    let n = s.alpha.len() as f64;
    let before = (s
        .alpha
        .iter()
        .zip(&s.beta)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        / n)
        .sqrt();
    Ok(AngleFit {
        samples: s.alpha.len(),
        coefficients: a,
        rms_before: before,
        rms_after: rms,
    })
}

impl AngleFit {
    /// The `--json` object of `starcal fit-angle-model`.
    pub fn to_json(&self) -> AngleFitJson {
        let names = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];
        AngleFitJson {
            coefficients: names.into_iter().zip(self.coefficients).collect(),
            rmse_alpha_minus_beta_deg: BeforeAfterJson {
                after: math::rad2deg(self.rms_after),
                before: math::rad2deg(self.rms_before),
            },
            samples: self.samples,
        }
    }

    /// The text of `starcal fit-angle-model`.
    pub fn to_text(&self) -> String {
        let mut t = String::new();
        let _ = writeln!(
            t,
            "{} samples; RMSE of alpha - beta: {:.6} deg before, {:.6} deg after the model",
            self.samples,
            math::rad2deg(self.rms_before),
            math::rad2deg(self.rms_after)
        );
        for (k, v) in self.coefficients.iter().enumerate() {
            let _ = writeln!(t, "a{} = {v:.15e}", k + 1);
        }
        t
    }
}

/// The `--json` object of `starcal fit-angle-model` (fields in the printed order).
#[derive(Debug, Serialize)]
pub struct AngleFitJson {
    /// a1..a7 of seed 000 eq. 11.
    pub coefficients: BTreeMap<&'static str, f64>,
    /// RMS of alpha - beta without and with the model, degrees.
    pub rmse_alpha_minus_beta_deg: BeforeAfterJson,
    /// Samples fitted.
    pub samples: usize,
}

/// A figure before and after.
#[derive(Debug, Serialize)]
pub struct BeforeAfterJson {
    /// After.
    pub after: f64,
    /// Before.
    pub before: f64,
}
