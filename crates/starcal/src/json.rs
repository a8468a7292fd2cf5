//! JSON pieces shared by the outputs of the commands: frame labels, camera parameters and
//! calibration metrics as the command line and Python print them.

use serde_json::{json, Map, Value};
use starcal_core::calib::Metrics;
use starcal_core::{Camera, Param};

/// JSON value of a frame label: a number when it is an integer.
pub fn label_json(label: &str) -> Value {
    // only a label that is the integer's own spelling: `007`, `+7` and `7` stay three labels
    match label.parse::<i64>() {
        Ok(n) if n.to_string() == label => Value::from(n),
        _ => Value::from(label),
    }
}

/// Pretty JSON text.
pub fn pretty(v: &Value) -> String {
    serde_json::to_string_pretty(v).unwrap_or_default()
}

/// JSON object of metrics (names as in the CLI contract).
pub fn metrics_json(m: &Metrics) -> Value {
    json!({
        "delta_r_arcsec": m.delta_r_arcsec,
        "delta_r_eq19_arcsec": m.delta_r_eq19_arcsec,
        "rms_px": m.rms_px,
        "mean_abs_x_px": m.mean_abs_x_px,
        "mean_abs_y_px": m.mean_abs_y_px,
        "max_abs_x_px": m.max_abs_x_px,
        "max_abs_y_px": m.max_abs_y_px,
        "n_stars": m.n_stars,
        "n_pairs": m.n_pairs,
    })
}

/// Parameters of a camera as a JSON object keyed like the camera file.
pub fn params_json(c: &Camera) -> Map<String, Value> {
    let mut m = Map::new();
    for p in Param::ALL {
        if c.has_param(p) {
            m.insert(p.name().into(), json!(c.get(p)));
        }
    }
    m
}
