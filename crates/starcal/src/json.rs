//! JSON pieces shared by the outputs of the commands: frame labels, camera parameters and
//! calibration metrics as the command line and Python print them.

use serde::Serialize;
use serde_json::{json, Map, Value};
use starcal_core::calib::Metrics;
use starcal_core::diagnose::select::ParamEstimate;
use starcal_core::diagnose::Effect;
use starcal_core::{Camera, Param};
use std::collections::BTreeMap;

/// JSON value of a frame label: a number when it is an integer.
pub fn label_json(label: &str) -> Value {
    // only a label that is the integer's own spelling: `007`, `+7` and `7` stay three labels
    match label.parse::<i64>() {
        Ok(n) if n.to_string() == label => Value::from(n),
        _ => Value::from(label),
    }
}

/// Pretty JSON text.
pub fn pretty<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string_pretty(v).unwrap_or_default()
}

/// Calibration metrics as printed (names as in the CLI contract; fields in the printed order,
/// alphabetical like every JSON object starcal prints).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MetricsJson {
    /// RMS over all star pairs of the interstar-angle error, arc-seconds.
    pub delta_r_arcsec: f64,
    /// The same over the pairs i < j of seed 001 eq. 19, arc-seconds.
    pub delta_r_eq19_arcsec: f64,
    /// Largest |x residual|, pixels.
    pub max_abs_x_px: f64,
    /// Largest |y residual|, pixels.
    pub max_abs_y_px: f64,
    /// Mean |x residual|, pixels.
    pub mean_abs_x_px: f64,
    /// Mean |y residual|, pixels.
    pub mean_abs_y_px: f64,
    /// Star pairs.
    pub n_pairs: usize,
    /// Stars.
    pub n_stars: usize,
    /// 2-D pixel residual RMS.
    pub rms_px: f64,
}

impl From<&Metrics> for MetricsJson {
    fn from(m: &Metrics) -> Self {
        Self {
            delta_r_arcsec: m.delta_r_arcsec,
            delta_r_eq19_arcsec: m.delta_r_eq19_arcsec,
            max_abs_x_px: m.max_abs_x_px,
            max_abs_y_px: m.max_abs_y_px,
            mean_abs_x_px: m.mean_abs_x_px,
            mean_abs_y_px: m.mean_abs_y_px,
            n_pairs: m.n_pairs,
            n_stars: m.n_stars,
            rms_px: m.rms_px,
        }
    }
}

/// JSON object of metrics ([`MetricsJson`]).
pub fn metrics_json(m: &Metrics) -> Value {
    json!(MetricsJson::from(m))
}

/// The parameters of a camera keyed like the camera file (in the order of their names).
pub fn params_map(c: &Camera) -> BTreeMap<&'static str, f64> {
    Param::ALL
        .into_iter()
        .filter(|p| c.has_param(*p))
        .map(|p| (p.name(), c.get(p)))
        .collect()
}

/// Parameters of a camera as a JSON object keyed like the camera file.
pub fn params_json(c: &Camera) -> Map<String, Value> {
    params_map(c)
        .into_iter()
        .map(|(k, v)| (k.to_owned(), json!(v)))
        .collect()
}

/// A fitted parameter of an effect.
#[derive(Debug, Serialize)]
pub struct ParamJson<'a> {
    /// Name.
    pub name: &'a str,
    /// 1-sigma.
    pub sigma: f64,
    /// Unit of the value and the sigma (empty for a pure number).
    pub unit: &'a str,
    /// Value.
    pub value: f64,
}

/// An effect's fitted parameters.
#[derive(Debug, Serialize)]
pub struct EffectParamsJson<'a> {
    /// The effect.
    pub effect: &'static str,
    /// Its parameters.
    pub params: Vec<ParamJson<'a>>,
}

/// The parameters `ps` as printed.
pub fn param_list(ps: &[ParamEstimate]) -> Vec<ParamJson<'_>> {
    ps.iter()
        .map(|p| ParamJson {
            name: &p.name,
            sigma: p.sigma,
            unit: &p.unit,
            value: p.value,
        })
        .collect()
}

/// The parameters of each effect of `ps` as printed.
pub fn effect_params(ps: &[(Effect, Vec<ParamEstimate>)]) -> Vec<EffectParamsJson<'_>> {
    ps.iter()
        .map(|(e, ps)| EffectParamsJson {
            effect: e.name(),
            params: param_list(ps),
        })
        .collect()
}
