//! Plausible ranges of the physical inputs, checked by every reader (OBS.csv, camera files,
//! arrays from Python, command-line options), so that an impossible value is an error naming
//! its place instead of a silently wrong answer (a temperature of 1e4 °C flipping a thermal
//! verdict, a noise of 1e-160 px making every chi-square infinite).
//!
//! The ranges are wide: they hold every instrument on the ground or in orbit and refuse only
//! what no instrument gives (a unit mix-up, a sentinel value, a typo).

/// Temperatures, °C: absolute zero to 500 °C.
pub const TEMP_C: (f64, f64) = (-273.15, 500.0);

/// Magnitudes: brighter than the Sun (-26.7) is impossible, fainter than 30 is not a star a
/// star sensor sees.
pub const MAG: (f64, f64) = (-30.0, 30.0);

/// Times, seconds (since J2000.0 or any epoch): within ±10¹¹ s (3000 years).
pub const TIME_S: (f64, f64) = (-1e11, 1e11);

/// Centroid noise, pixels (1-sigma): 10⁻⁶ px to 10⁴ px.
pub const NOISE_PX: (f64, f64) = (1e-6, 1e4);

/// Why `v` is not a plausible value of `field` (`temp_c`, `mag`, `time_s`, `noise_px` and their
/// aliases), or `None` when it is.
pub fn problem(field: &str, v: f64) -> Option<&'static str> {
    let (lo, hi, what) = match field {
        "temp_c" | "t_ref_c" | "temp_ref_c" | "temperature" => (
            TEMP_C.0,
            TEMP_C.1,
            "outside the plausible temperatures [-273.15, 500] C",
        ),
        "mag" | "mag_ref" => (MAG.0, MAG.1, "outside the plausible magnitudes [-30, 30]"),
        "time_s" | "time_ref_s" | "t0_s" => (
            TIME_S.0,
            TIME_S.1,
            "outside the plausible times [-1e11, 1e11] s",
        ),
        "noise_px" | "--noise-px" => (
            NOISE_PX.0,
            NOISE_PX.1,
            "outside the plausible centroid noise [1e-6, 1e4] px",
        ),
        _ => return (!v.is_finite()).then_some("not a finite number"),
    };
    if !v.is_finite() {
        Some("not a finite number")
    } else if !(lo..=hi).contains(&v) {
        Some(what)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impossible_values_are_named() {
        assert!(problem("temp_c", 1e4).is_some());
        assert!(problem("temp_c", -300.0).is_some());
        assert!(problem("temp_c", -40.0).is_none());
        assert!(problem("noise_px", 1e-160).is_some());
        assert!(problem("noise_px", 0.05).is_none());
        assert!(problem("mag", f64::NAN).is_some());
        assert!(problem("time_s", 7e8).is_none());
        assert!(problem("x_px", f64::INFINITY).is_some());
    }
}
