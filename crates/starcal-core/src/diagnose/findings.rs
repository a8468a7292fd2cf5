//! Where the gap lies: the trusted model's residuals broken down over the focal plane and
//! against what is known of each star, each piece with a test against what the noise explains.
//!
//! With residuals `r_i` (pixels) of the trusted fit and its noise `σ`:
//! - **binned vector field**: a grid over the detector; in a cell of `n` stars the mean residual
//!   `m` has `n |m|² / σ² ~ χ²(2)` under the model;
//! - **radial and tangential profile**: rings of equal star count about the principal point;
//!   the mean radial and tangential components `z = m √n / σ ~ N(0, 1)`;
//! - **low-order 2-D decomposition**: `dx` and `dy` fitted by least squares with the monomials
//!   `uᵃ vᵇ`, `a + b ≤ 3`, of the normalised position `u = (x - x0)/(W/2)`, `v = (y - y0)/(H/2)`
//!   (the vector-polynomial analogue of a Zernike decomposition, whose low orders are the
//!   decentering, prism and tilt patterns); `z = c / se(c)`;
//! - **trends**: the slope of `dx`, `dy` and the radial component against magnitude,
//!   temperature and time (centred), and of `dx`, `dy` against `sin 2πφ`, `cos 2πφ` of the
//!   sub-pixel phase; `z = slope / se`.
//!
//! A finding is flagged when its p-value is below `alpha / m` (Bonferroni over the `m` tests of
//! its family). The residuals are those after the trusted calibration, which has absorbed what
//! its own parameters can (a constant offset into the attitude, a scale into `f`): the
//! breakdown shows what is left.

use super::Dataset;
use crate::{math, Vec2};
use alloc::format;
use alloc::string::String;
use alloc::vec;
use alloc::vec::Vec;
use core::f64::consts::PI;
use nalgebra::{DMatrix, DVector};

/// The family of a [`Finding`]: which test of the breakdown found it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum FindingKind {
    /// The mean residual of a cell of the detector grid.
    Bin,
    /// The mean radial residual of a ring about the principal point.
    RadialProfile,
    /// The mean tangential residual of a ring.
    TangentialProfile,
    /// A coefficient of the residual field's low-order polynomial modes.
    Mode,
    /// A slope of the residuals against a variable (magnitude, temperature, time).
    Trend,
    /// The count of residuals beyond the trusted noise's tail.
    Outliers,
    /// The trusted model's prediction of held-out stars (an over-fit).
    HeldOut,
}

impl FindingKind {
    /// Every kind, in the order of the breakdown.
    pub const ALL: [Self; 7] = [
        Self::Bin,
        Self::RadialProfile,
        Self::TangentialProfile,
        Self::Mode,
        Self::Trend,
        Self::Outliers,
        Self::HeldOut,
    ];

    /// The name of the kind in the JSON and the text (`bin`, `radial_profile`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Bin => "bin",
            Self::RadialProfile => "radial_profile",
            Self::TangentialProfile => "tangential_profile",
            Self::Mode => "mode",
            Self::Trend => "trend",
            Self::Outliers => "outliers",
            Self::HeldOut => "held_out",
        }
    }
}

impl core::fmt::Display for FindingKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.pad(self.name())
    }
}

/// One piece of the breakdown.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// Family: which test found it.
    pub kind: FindingKind,
    /// What was tested, in words.
    pub what: String,
    /// The estimate (mean residual, coefficient or slope), pixels (per unit of the variable).
    pub value: f64,
    /// Its z-score or `√χ²`.
    pub z: f64,
    /// p-value under the trusted model.
    pub p_value: f64,
    /// Below the family's Bonferroni threshold.
    pub significant: bool,
}

/// A binned residual vector field cell (for plots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    /// Centre of the cell, pixels.
    pub centre: Vec2,
    /// Mean residual, pixels.
    pub mean: Vec2,
    /// Stars in the cell.
    pub n: usize,
    /// p-value of `n |m|² / σ²`.
    pub p_value: f64,
}

/// A ring of the radial profile (for plots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ring {
    /// Mean radius, pixels.
    pub radius: f64,
    /// Mean radial component, pixels.
    pub radial: f64,
    /// Mean tangential component, pixels.
    pub tangential: f64,
    /// Standard error of the means, pixels.
    pub se: f64,
    /// Stars in the ring.
    pub n: usize,
}

/// The breakdown.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Breakdown {
    /// Every finding, flagged or not.
    pub findings: Vec<Finding>,
    /// The binned vector field.
    pub cells: Vec<Cell>,
    /// The radial profile.
    pub rings: Vec<Ring>,
}

fn normal_sf2(z: f64) -> f64 {
    // two-sided p of a standard normal: P(χ²(1) >= z²)
    super::stats::chi2_sf(z * z, 1.0)
}

/// One residual with what is known about its star.
#[derive(Debug, Clone, Copy)]
struct Item {
    px: Vec2,
    r: Vec2,
    mag: Option<f64>,
    temp: Option<f64>,
    time: Option<f64>,
}

/// The detector the breakdown works on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Principal point, pixels.
    pub x0: f64,
    /// Principal point, pixels.
    pub y0: f64,
    /// Detector width, pixels.
    pub width: f64,
    /// Detector height, pixels.
    pub height: f64,
}

/// Breaks down `residuals` (`[frame][star]`, `None` for stars left out, e.g. outliers) of the
/// trusted fit with noise `sigma` on the detector `g`, at family-wise level `alpha`.
pub fn breakdown(
    data: &Dataset,
    residuals: &[Vec<Option<Vec2>>],
    sigma: f64,
    g: &Plane,
    alpha: f64,
) -> Breakdown {
    let mut items = Vec::new();
    for (fr, res) in data.frames.iter().zip(residuals) {
        for (s, r) in fr.stars.iter().zip(res) {
            if let Some(r) = r {
                items.push(Item {
                    px: s.px,
                    r: *r,
                    mag: s.mag,
                    temp: fr.temp_c,
                    time: fr.time_s,
                });
            }
        }
    }
    let mut out = Breakdown::default();
    if items.len() < 8 || !(sigma > 0.0) {
        return out;
    }
    bins(&items, sigma, g, alpha, &mut out);
    rings(&items, sigma, g, alpha, &mut out);
    modes(&items, sigma, g, alpha, &mut out);
    trends(&items, sigma, g, alpha, &mut out);
    out
}

fn bins(items: &[Item], sigma: f64, g: &Plane, alpha: f64, out: &mut Breakdown) {
    let (width, height) = (g.width, g.height);
    // about 15 stars a cell, 2 to 8 cells a side
    let nb = (math::sqrt(items.len() as f64 / 15.0) as usize).clamp(2, 8);
    let mut sum = vec![Vec2::zeros(); nb * nb];
    let mut cnt = vec![0usize; nb * nb];
    for it in items {
        let i = ((it.px.x / width * nb as f64) as usize).min(nb - 1);
        let j = ((it.px.y / height * nb as f64) as usize).min(nb - 1);
        sum[j * nb + i] += it.r;
        cnt[j * nb + i] += 1;
    }
    let tested = cnt.iter().filter(|&&c| c >= 3).count().max(1);
    for j in 0..nb {
        for i in 0..nb {
            let c = cnt[j * nb + i];
            if c < 3 {
                continue;
            }
            let m = sum[j * nb + i] / c as f64;
            let chi2 = c as f64 * m.dot(&m) / (sigma * sigma);
            let p = super::stats::chi2_sf(chi2, 2.0);
            let centre = Vec2::new(
                (i as f64 + 0.5) * width / nb as f64,
                (j as f64 + 0.5) * height / nb as f64,
            );
            out.cells.push(Cell {
                centre,
                mean: m,
                n: c,
                p_value: p,
            });
            out.findings.push(Finding {
                kind: FindingKind::Bin,
                what: format!(
                    "cell at ({:.0}, {:.0}) px: mean residual ({:+.4}, {:+.4}) px over {} stars",
                    centre.x, centre.y, m.x, m.y, c
                ),
                value: m.norm(),
                z: math::sqrt(chi2),
                p_value: p,
                significant: p < alpha / tested as f64,
            });
        }
    }
}

fn rings(items: &[Item], sigma: f64, g: &Plane, alpha: f64, out: &mut Breakdown) {
    let (x0, y0) = (g.x0, g.y0);
    let mut rs: Vec<(f64, f64, f64)> = items
        .iter()
        .map(|it| {
            let d = it.px - Vec2::new(x0, y0);
            let n = d.norm();
            let (e_r, e_t) = if n > 0.0 {
                (d / n, Vec2::new(-d.y / n, d.x / n))
            } else {
                (Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0))
            };
            (n, it.r.dot(&e_r), it.r.dot(&e_t))
        })
        .collect();
    rs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let nr = (rs.len() / 20).clamp(2, 6);
    let per = rs.len() / nr;
    for k in 0..nr {
        let lo = k * per;
        let hi = if k + 1 == nr { rs.len() } else { lo + per };
        let chunk = &rs[lo..hi];
        let n = chunk.len() as f64;
        let rad = chunk.iter().map(|c| c.1).sum::<f64>() / n;
        let tan = chunk.iter().map(|c| c.2).sum::<f64>() / n;
        let radius = chunk.iter().map(|c| c.0).sum::<f64>() / n;
        let se = sigma / math::sqrt(n);
        out.rings.push(Ring {
            radius,
            radial: rad,
            tangential: tan,
            se,
            n: chunk.len(),
        });
        for (kind, val, word) in [
            (FindingKind::RadialProfile, rad, "radial"),
            (FindingKind::TangentialProfile, tan, "tangential"),
        ] {
            let z = val / se;
            let p = normal_sf2(z);
            out.findings.push(Finding {
                kind,
                what: format!(
                    "ring at r = {radius:.0} px: mean {word} residual {val:+.4} px over {} stars",
                    chunk.len()
                ),
                value: val,
                z,
                p_value: p,
                significant: p < alpha / (2 * nr) as f64,
            });
        }
    }
}

const MONOMIALS: [(u32, u32); 10] = [
    (0, 0),
    (1, 0),
    (0, 1),
    (2, 0),
    (1, 1),
    (0, 2),
    (3, 0),
    (2, 1),
    (1, 2),
    (0, 3),
];

fn monomial_name(a: u32, b: u32) -> String {
    let part = |s: &str, e: u32| match e {
        0 => String::new(),
        1 => String::from(s),
        _ => format!("{s}^{e}"),
    };
    let n = format!("{}{}", part("u", a), part("v", b));
    if n.is_empty() {
        String::from("1")
    } else {
        n
    }
}

fn modes(items: &[Item], sigma: f64, g: &Plane, alpha: f64, out: &mut Breakdown) {
    let (x0, y0, width, height) = (g.x0, g.y0, g.width, g.height);
    let m = MONOMIALS.len();
    if items.len() < 2 * m {
        return;
    }
    let a = DMatrix::from_fn(items.len(), m, |i, j| {
        let u = (items[i].px.x - x0) / (0.5 * width);
        let v = (items[i].px.y - y0) / (0.5 * height);
        let (pa, pb) = MONOMIALS[j];
        libm::pow(u, f64::from(pa)) * libm::pow(v, f64::from(pb))
    });
    let ata = a.transpose() * &a;
    let Some(inv) = ata.clone().try_inverse() else {
        return;
    };
    for (axis, name) in [(0, "dx"), (1, "dy")] {
        let b = DVector::from_fn(items.len(), |i, _| {
            if axis == 0 {
                items[i].r.x
            } else {
                items[i].r.y
            }
        });
        let c = &inv * (a.transpose() * b);
        for j in 0..m {
            let se = sigma * math::sqrt(inv[(j, j)].max(0.0));
            if !(se > 0.0) {
                continue;
            }
            let z = c[j] / se;
            let p = normal_sf2(z);
            let (pa, pb) = MONOMIALS[j];
            out.findings.push(Finding {
                kind: FindingKind::Mode,
                what: format!(
                    "{name} term {}: {:+.4} px (u, v = position / half-size)",
                    monomial_name(pa, pb),
                    c[j]
                ),
                value: c[j],
                z,
                p_value: p,
                significant: p < alpha / (2 * m) as f64,
            });
        }
    }
}

/// Slope of `y` on `x` (both as given; `x` is centred here) with its standard error for noise
/// `sigma` on `y`.
fn slope(pairs: &[(f64, f64)], sigma: f64) -> Option<(f64, f64)> {
    if pairs.len() < 5 {
        return None;
    }
    let n = pairs.len() as f64;
    let mx = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let sxx = pairs.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum::<f64>();
    if !(sxx > 1e-12 * n) {
        return None;
    }
    let sxy = pairs.iter().map(|p| (p.0 - mx) * p.1).sum::<f64>();
    Some((sxy / sxx, sigma / math::sqrt(sxx)))
}

fn trends(items: &[Item], sigma: f64, g: &Plane, alpha: f64, out: &mut Breakdown) {
    let (x0, y0) = (g.x0, g.y0);
    let mut tests: Vec<(String, f64, f64)> = Vec::new();
    let radial = |it: &Item| {
        let d = it.px - Vec2::new(x0, y0);
        let n = d.norm();
        if n > 0.0 {
            it.r.dot(&(d / n))
        } else {
            0.0
        }
    };
    type Getter = fn(&Item) -> Option<f64>;
    let vars: [(&str, &str, Getter); 3] = [
        ("magnitude", "px/mag", |it| it.mag),
        ("temperature", "px/C", |it| it.temp),
        ("time", "px/s", |it| it.time),
    ];
    for (var, unit, get) in vars {
        for comp in ["dx", "dy", "radial"] {
            let pairs: Vec<(f64, f64)> = items
                .iter()
                .filter_map(|it| {
                    get(it).map(|x| {
                        let y = match comp {
                            "dx" => it.r.x,
                            "dy" => it.r.y,
                            _ => radial(it),
                        };
                        (x, y)
                    })
                })
                .collect();
            if let Some((s, se)) = slope(&pairs, sigma) {
                tests.push((
                    format!("{comp} against {var}: slope {s:+.3e} {unit}"),
                    s,
                    se,
                ));
            }
        }
    }
    for (axis, name) in [(0usize, "dx"), (1, "dy")] {
        for (fname, f) in [("sin", 0usize), ("cos", 1)] {
            let pairs: Vec<(f64, f64)> = items
                .iter()
                .map(|it| {
                    let c = if axis == 0 { it.px.x } else { it.px.y };
                    let ph = 2.0 * PI * (c - libm::floor(c));
                    let x = if f == 0 { math::sin(ph) } else { math::cos(ph) };
                    (x, if axis == 0 { it.r.x } else { it.r.y })
                })
                .collect();
            if let Some((s, se)) = slope(&pairs, sigma) {
                tests.push((
                    format!("{name} against {fname}(2 pi sub-pixel phase): amplitude {s:+.4} px"),
                    s,
                    se,
                ));
            }
        }
    }
    let m = tests.len().max(1);
    for (what, s, se) in tests {
        let z = s / se;
        let p = normal_sf2(z);
        out.findings.push(Finding {
            kind: FindingKind::Trend,
            what,
            value: s,
            z,
            p_value: p,
            significant: p < alpha / m as f64,
        });
    }
    // gross outliers
    let n_out = items
        .iter()
        .filter(|it| it.r.norm() > 5.0 * sigma * math::sqrt(2.0))
        .count();
    // P(|r| > 5√2 σ) = exp(-25) per star for a 2-D Gaussian
    let expected = items.len() as f64 * math::exp(-25.0);
    let p = if n_out == 0 {
        1.0
    } else {
        // Poisson tail P(N >= n_out) <= expected^n / n!
        let mut t = 1.0;
        for k in 1..=n_out {
            t *= expected / k as f64;
        }
        t.min(1.0)
    };
    out.findings.push(Finding {
        kind: FindingKind::Outliers,
        what: format!(
            "{n_out} of {} stars with |residual| > {:.3} px (7.1 sigma)",
            items.len(),
            5.0 * sigma * math::sqrt(2.0)
        ),
        value: n_out as f64,
        z: n_out as f64,
        p_value: p,
        significant: p < alpha,
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diagnose::{DataFrame, Star};
    use crate::sim::Rng;
    use crate::Vec3;

    const PLANE: Plane = Plane {
        x0: 512.0,
        y0: 512.0,
        width: 1024.0,
        height: 1024.0,
    };

    fn data(
        n: usize,
        field: impl Fn(Vec2) -> Vec2,
        seed: u64,
    ) -> (Dataset, Vec<Vec<Option<Vec2>>>) {
        let mut rng = Rng::new(seed);
        let mut stars = Vec::new();
        let mut res = Vec::new();
        for i in 0..n {
            let px = Vec2::new(rng.uniform_in(0.0, 1024.0), rng.uniform_in(0.0, 1024.0));
            stars.push(Star {
                px,
                inertial: Vec3::z(),
                mag: Some(3.0 + (i % 5) as f64),
                label: String::new(),
            });
            res.push(Some(
                field(px) + Vec2::new(rng.normal(), rng.normal()) * 0.05,
            ));
        }
        (
            Dataset {
                frames: vec![DataFrame {
                    stars,
                    temp_c: Some(20.0),
                    ..DataFrame::default()
                }],
            },
            vec![res],
        )
    }

    #[test]
    fn pure_noise_flags_nothing() {
        for seed in 0..5 {
            let (d, r) = data(2000, |_| Vec2::zeros(), seed);
            let b = breakdown(&d, &r, 0.05, &PLANE, 1e-3);
            let flagged: Vec<_> = b.findings.iter().filter(|f| f.significant).collect();
            assert!(flagged.is_empty(), "{flagged:?}");
        }
    }

    #[test]
    fn a_quadratic_field_is_flagged_as_its_mode_and_in_the_corners() {
        let (d, r) = data(
            2000,
            |p| {
                let u = (p.x - 512.0) / 512.0;
                Vec2::new(0.03 * u * u, 0.0)
            },
            3,
        );
        let b = breakdown(&d, &r, 0.05, &PLANE, 1e-3);
        let top = b
            .findings
            .iter()
            .filter(|f| f.kind == FindingKind::Mode)
            .max_by(|a, b| a.z.abs().total_cmp(&b.z.abs()))
            .unwrap();
        assert!(
            top.what.starts_with("dx term u^2") && top.significant,
            "{top:?}"
        );
        assert!(b
            .findings
            .iter()
            .any(|f| f.kind == FindingKind::Bin && f.significant));
    }

    #[test]
    fn every_finding_kind_has_its_own_name() {
        for (i, a) in FindingKind::ALL.iter().enumerate() {
            assert!(
                !a.name().is_empty()
                    && a.name().chars().all(|c| c.is_ascii_lowercase() || c == '_')
            );
            for b in &FindingKind::ALL[i + 1..] {
                assert_ne!(a.name(), b.name());
            }
            assert_eq!(alloc::format!("[{a:<20}]").len(), 22);
        }
    }

    #[test]
    fn a_magnitude_trend_is_flagged() {
        let (d, r) = data(2000, |_| Vec2::zeros(), 4);
        let mut r = r;
        for (s, rr) in d.frames[0].stars.iter().zip(r[0].iter_mut()) {
            *rr = rr.map(|v| v + Vec2::new(0.01 * (s.mag.unwrap() - 5.0), 0.0));
        }
        let b = breakdown(&d, &r, 0.05, &PLANE, 1e-3);
        assert!(b
            .findings
            .iter()
            .any(|f| f.what.starts_with("dx against magnitude") && f.significant));
    }
}
