//! Optical glass: refractive index against wavelength and temperature, and thermal expansion.
//!
//! Data: `data/glass/schott_thermal.csv` (SCHOTT catalog 2017 via the refractiveindex.info
//! database, CC0), with for each glass
//!
//! ```text
//! Sellmeier:  n² - 1 = Σ_k B_k λ² / (λ² - C_k)        relative to air at t0 = 20 °C, 1013.25 hPa, λ in µm
//! SCHOTT TIE-19 "formula A" (absolute index, ΔT = T - t0):
//!   Δn_abs(λ, ΔT) = (n² - 1)/(2n) · (D0 ΔT + D1 ΔT² + D2 ΔT³ + (E0 ΔT + E1 ΔT²)/(λ² - λ_tk²))
//! ```
//!
//! and the mean linear expansion coefficient (-30..+70 °C). The absolute index at the reference
//! temperature is `n_rel · n_air(λ, t0, p0)` with the air index of SCHOTT TIE-19 (Edlén's
//! formula as SCHOTT uses it):
//!
//! ```text
//! n_air(λ, 15 °C, p0) - 1 = (6432.8 + 2949810 λ²/(146 λ² - 1) + 25540 λ²/(41 λ² - 1)) · 1e-8
//! n_air(λ, T, p) - 1 = (n_air(λ, 15 °C, p0) - 1) · (p/p0) / (1 + 3.4785e-3 (T - 15))
//! ```
//!
//! A star sensor works in vacuum, where the index that matters is the absolute one; in air (a
//! ground test) it is `n_abs / n_air(T, p)`.

use crate::{math, Error};
use alloc::string::{String, ToString};
use alloc::vec::Vec;

const BUNDLED: &str = include_str!("../../data/glass/schott_thermal.csv");

/// One glass of the catalog.
#[derive(Debug, Clone, PartialEq)]
pub struct Glass {
    /// Catalog name, e.g. `SF1`.
    pub name: String,
    /// Sellmeier B1..B3.
    pub b: [f64; 3],
    /// Sellmeier C1..C3, µm².
    pub c: [f64; 3],
    /// Thermo-optic D0, D1, D2 (K⁻¹, K⁻², K⁻³).
    pub d: [f64; 3],
    /// Thermo-optic E0 (µm² K⁻¹) and E1 (µm² K⁻²).
    pub e: [f64; 2],
    /// Thermo-optic resonance wavelength λ_tk, µm.
    pub ltk_um: f64,
    /// Linear thermal expansion, K⁻¹.
    pub cte_per_k: f64,
    /// Catalog nd (check value).
    pub nd: f64,
    /// Reference temperature of the data, °C.
    pub t0_c: f64,
}

/// Refractive index of air (SCHOTT TIE-19) at wavelength `lambda_um`, temperature `t_c` and
/// pressure `p_rel` (in standard atmospheres).
pub fn n_air(lambda_um: f64, t_c: f64, p_rel: f64) -> f64 {
    let l2 = lambda_um * lambda_um;
    let n15 =
        (6432.8 + 2949810.0 * l2 / (146.0 * l2 - 1.0) + 25540.0 * l2 / (41.0 * l2 - 1.0)) * 1e-8;
    1.0 + n15 * p_rel / (1.0 + 3.4785e-3 * (t_c - 15.0))
}

impl Glass {
    /// Index relative to air at the data's reference temperature and normal pressure (Sellmeier).
    pub fn n_rel_ref(&self, lambda_um: f64) -> f64 {
        let l2 = lambda_um * lambda_um;
        let mut s = 1.0;
        for k in 0..3 {
            s += self.b[k] * l2 / (l2 - self.c[k]);
        }
        math::sqrt(s)
    }

    /// Absolute (vacuum) index at wavelength `lambda_um` and temperature `t_c` (formula A).
    pub fn n_abs(&self, lambda_um: f64, t_c: f64) -> f64 {
        let n = self.n_rel_ref(lambda_um);
        let n_abs0 = n * n_air(lambda_um, self.t0_c, 1.0);
        let dt = t_c - self.t0_c;
        let l2 = lambda_um * lambda_um;
        let dn = (n * n - 1.0) / (2.0 * n)
            * (self.d[0] * dt
                + self.d[1] * dt * dt
                + self.d[2] * dt * dt * dt
                + (self.e[0] * dt + self.e[1] * dt * dt) / (l2 - self.ltk_um * self.ltk_um));
        n_abs0 + dn
    }
}

/// A glass catalog.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GlassCatalog {
    /// Glasses in file order.
    pub glasses: Vec<Glass>,
}

impl GlassCatalog {
    /// The bundled SCHOTT subset (SF1, N-SF1, N-BAF4, N-BAF10, N-SSK2, N-SK2, N-SK16, F5).
    pub fn bundled() -> Result<Self, Error> {
        Self::parse(BUNDLED, "schott_thermal.csv")
    }

    /// Glass by name (case-insensitive).
    pub fn get(&self, name: &str) -> Option<&Glass> {
        self.glasses
            .iter()
            .find(|g| g.name.eq_ignore_ascii_case(name))
    }

    /// Parses the CSV layout of the bundled file.
    pub fn parse(text: &str, file: &str) -> Result<Self, Error> {
        let err = |line: usize, field: &str, msg: &str| Error::Input {
            file: file.to_string(),
            line,
            field: field.to_string(),
            message: msg.to_string(),
        };
        let mut header: Option<Vec<String>> = None;
        let mut glasses = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            let Some(h) = &header else {
                header = Some(f.iter().map(ToString::to_string).collect());
                continue;
            };
            let col = |name: &str| -> Result<f64, Error> {
                let j = h
                    .iter()
                    .position(|c| c == name)
                    .ok_or_else(|| err(i + 1, name, "column missing in the header"))?;
                f.get(j)
                    .and_then(|s| s.parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(i + 1, name, "not a finite number"))
            };
            glasses.push(Glass {
                name: f[0].to_string(),
                b: [col("B1")?, col("B2")?, col("B3")?],
                c: [col("C1")?, col("C2")?, col("C3")?],
                d: [col("D0")?, col("D1")?, col("D2")?],
                e: [col("E0")?, col("E1")?],
                ltk_um: col("ltk_um")?,
                cte_per_k: col("cte_per_k")?,
                nd: col("nd")?,
                t0_c: col("t0_c")?,
            });
        }
        Ok(Self { glasses })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sellmeier_reproduces_catalog_nd() {
        let cat = GlassCatalog::bundled().unwrap();
        assert_eq!(cat.glasses.len(), 8);
        for g in &cat.glasses {
            // nd at the helium d line, 587.5618 nm, to the catalog's 5 decimals
            let n = g.n_rel_ref(0.5875618);
            assert!((n - g.nd).abs() < 2e-5, "{}: {n} vs {}", g.name, g.nd);
        }
    }

    #[test]
    fn thermo_optic_coefficient_of_sf1() {
        // SF1: dn_abs/dT at 546 nm, 20..40 °C is about +3.5e-6 /K in SCHOTT's data sheet
        // (positive: formula A's D0 = 4.84e-6). Check the sign and the order of magnitude.
        let cat = GlassCatalog::bundled().unwrap();
        let g = cat.get("sf1").unwrap();
        let dndt = (g.n_abs(0.546, 30.0) - g.n_abs(0.546, 20.0)) / 10.0;
        assert!(dndt > 1e-6 && dndt < 1e-5, "{dndt}");
        assert!(
            (g.n_abs(0.546, 20.0) / g.n_rel_ref(0.546) - n_air(0.546, 20.0, 1.0)).abs() < 1e-12
        );
        // air: 1.000273 at 546 nm, 20 °C
        assert!((n_air(0.546, 20.0, 1.0) - 1.000273).abs() < 3e-6);
    }
}
