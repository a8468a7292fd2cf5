//! Effects carried by a camera: what a diagnosis accepted, applied to new observations.
//!
//! The diagnosis ([`select`](super::select)) fits the trusted camera extended with effects
//! ([`effects`]); this module keeps the accepted ones with their fitted values and reference
//! values, so that every command can use them on frames the diagnosis never saw. The model is
//! the engine's ([`engine`](super::engine)): an observed pixel `x` of a star whose camera pixel
//! (the [`Camera`]'s projection of its direction) is `h` satisfies
//!
//! ```text
//! x = h + c(x) + P(h),     c(x) = Σ_e B_e(x) θ_e,     P(h) = B_phase(h) θ_phase,
//! ```
//!
//! with the bases `B_e` of every linear effect but the sub-pixel phase evaluated at the observed
//! pixel and the phase bias at the camera pixel (see the module docs of [`effects`] for why);
//! the diagnosis fits it by predicting `x` from `h` ([`Carried::to_observed`]'s Newton
//! iteration), never with a measured pixel inside `c`.
//! Refraction acts on the catalog direction instead: the camera sees the apparent direction
//! [`effects::refract`]`(v, A, ẑ(t))`.
//!
//! - Observed to camera ([`Carried::to_camera`]): `u = x - c(x)` is explicit, then `h + P(h) = u`
//!   is solved per axis by a safeguarded Newton iteration (the phase bias is separable and, with
//!   `2π(|a| + 2|b|) < 1/2` per axis, monotone). `∂h/∂x = (I + D(h))⁻¹ (I - C(x))`, `D = ∂P/∂h`
//!   (diagonal), `C = ∂c/∂x` ([`Effect::basis_jacobian`]).
//! - Camera to observed ([`Carried::to_observed`]): `x - c(x) = h + P(h)` by Newton on `x`,
//!   `∂x/∂h = (I - C(x))⁻¹ (I + D(h))`.
//!
//! The bases are taken about the reference values of the diagnosis (the nominal principal
//! point and focal length, `fx/fy`, the mean frame temperature, magnitude and time, the power of
//! the radial term), which are stored with the effects ([`Refs`]): the fitted values mean
//! nothing without them. Effects that are not a pixel correction of a new frame are not carried:
//! the noise effects give the camera's `noise_px`, `misidentified_stars` is the robust screen's
//! business, and `frame_scale_variation` has one value per frame of the diagnosis.

use super::effects::{self, At, Context, Effect, Kind, Site};
use crate::{Camera, Error, Vec2, Vec3};
use alloc::vec::Vec;
use core::f64::consts::PI;
use nalgebra::{Matrix2, Matrix2x3};

/// Largest `2π(|a| + 2|b|)` of the phase bias on an axis: the camera pixel is then a monotone
/// function of the observed one with slope within `[1/2, 3/2]`.
pub const MAX_PHASE_SLOPE: f64 = 0.5;

/// Reference values the effects' bases are taken about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refs {
    /// Principal point of the bases, pixels (the diagnosis's nominal camera).
    pub x0: f64,
    /// Principal point of the bases, pixels.
    pub y0: f64,
    /// Focal length of `detector_tilt`, pixels.
    pub f: f64,
    /// `fx/fy` of the camera (1 for square pixels): the lens terms are radial in
    /// `(dx, dy fx/fy)`.
    pub aspect: f64,
    /// Reference temperature of the thermal effects, °C.
    pub temp_c: f64,
    /// Reference magnitude of `centroid_magnitude_bias`.
    pub mag: f64,
    /// Reference time of `focal_drift_time`, seconds.
    pub time_s: f64,
    /// Time origin of a fitted refraction zenith (its sidereal time `lst0` is at this time);
    /// `None` when the diagnosis's frames had no times (the zenith is then fixed on the sky).
    pub t0_s: Option<f64>,
    /// Power `m` of the `r^(2m)` term of `radial_high_order`.
    pub radial_power: u32,
}

/// Where the refraction's zenith is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Zenith {
    /// From the site and the absolute time (`time_s`, seconds since J2000.0 UT1).
    Site(Site),
    /// Fitted by the diagnosis: latitude and local sidereal time at `t0_s`, radians.
    Fitted {
        /// Latitude (the zenith's declination), radians.
        lat: f64,
        /// Local sidereal time at [`Refs::t0_s`] (the zenith's right ascension), radians.
        lst0: f64,
    },
}

/// Atmospheric refraction of the catalog directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refraction {
    /// Refraction constant `A` of `R = A tan z`, radians.
    pub a: f64,
    /// The zenith.
    pub zenith: Zenith,
}

/// One carried pixel-correction effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Term {
    /// The effect (of [`Kind::Linear`]).
    pub effect: Effect,
    /// Its parameters in the order of [`Carried::param_names`] (every optional static term,
    /// 0 where the diagnosis did not fit it).
    pub values: [f64; 4],
}

/// The effects a camera carries.
#[derive(Debug, Clone, PartialEq)]
pub struct Carried {
    /// Reference values of the bases.
    pub refs: Refs,
    /// Pixel corrections, in the diagnosis's order.
    pub terms: Vec<Term>,
    /// Refraction of the catalog directions, if carried.
    pub refraction: Option<Refraction>,
}

/// What a star must have for the carried effects: its magnitude, its frame's temperature and
/// time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Needs {
    /// `mag` (for `centroid_magnitude_bias`).
    pub mag: Option<&'static str>,
    /// `temp_c` (for the thermal effects).
    pub temp_c: Option<&'static str>,
    /// `time_s` (for `focal_drift_time` and refraction).
    pub time_s: Option<&'static str>,
}

impl Carried {
    /// Whether `effect` can be carried to new frames.
    pub fn carries(effect: Effect) -> bool {
        matches!(effect.kind(), Kind::Linear | Kind::Refraction)
    }

    /// Names of the parameters of a carried pixel correction, every optional static term
    /// included (`thermal_focal`'s `s0`, ...).
    pub fn param_names(effect: Effect) -> &'static [&'static str] {
        effect.param_names(&full_context(&Refs::default_for(0.0, 0.0, 1.0), None))
    }

    /// The carried effects of a diagnosis's final model: `effects` in the spec's order, `theta`
    /// the engine's concatenated least-squares parameters, `ctx` the diagnosis's constants.
    /// Returns the carried effects and the accepted effects that are not carried.
    pub fn from_fit(
        ctx: &Context,
        effects_in: &[Effect],
        theta: &[f64],
    ) -> Result<(Carried, Vec<Effect>), Error> {
        let refs = Refs {
            x0: ctx.x0,
            y0: ctx.y0,
            f: ctx.f,
            aspect: ctx.aspect,
            temp_c: ctx.t_mean,
            mag: ctx.m_mean,
            time_s: ctx.time_mean,
            t0_s: (ctx.n_time > 0).then_some(ctx.t0),
            radial_power: ctx.radial_power,
        };
        let mut out = Carried {
            refs,
            terms: Vec::new(),
            refraction: None,
        };
        let mut left = Vec::new();
        let mut off = 0;
        for &e in effects_in {
            let n = e.n_ls_params(ctx);
            let th = theta.get(off..off + n).ok_or(Error::LengthMismatch {
                expected: off + n,
                got: theta.len(),
            })?;
            off += n;
            match e.kind() {
                Kind::Linear => {
                    let mut values = [0.0; 4];
                    values[..n].copy_from_slice(th);
                    out.terms.push(Term { effect: e, values });
                }
                Kind::Refraction => {
                    let zenith = match ctx.site {
                        Some(s) => Zenith::Site(s),
                        None => Zenith::Fitted {
                            lat: th[1],
                            lst0: th[2],
                        },
                    };
                    out.refraction = Some(Refraction { a: th[0], zenith });
                }
                _ => left.push(e),
            }
        }
        out.validate()?;
        Ok((out, left))
    }

    /// Checks the values: finite, the phase bias invertible ([`MAX_PHASE_SLOPE`]), no effect
    /// twice, only carried effects.
    pub fn validate(&self) -> Result<(), Error> {
        let r = &self.refs;
        for v in [r.x0, r.y0, r.f, r.aspect, r.temp_c, r.mag, r.time_s] {
            if !v.is_finite() {
                return Err(Error::NonFinite("reference value of the effects"));
            }
        }
        if r.f <= 0.0 || r.aspect <= 0.0 {
            return Err(Error::InvalidParameter {
                name: "effects",
                reason: "the reference f_px and fx_over_fy must be positive",
            });
        }
        for (i, t) in self.terms.iter().enumerate() {
            if t.effect.kind() != Kind::Linear {
                return Err(Error::InvalidParameter {
                    name: "effects",
                    reason: "only pixel corrections and refraction can be carried",
                });
            }
            if self.terms[..i].iter().any(|u| u.effect == t.effect) {
                return Err(Error::InvalidParameter {
                    name: "effects",
                    reason: "an effect is given twice",
                });
            }
            if t.values.iter().any(|v| !v.is_finite()) {
                return Err(Error::NonFinite("effect parameter"));
            }
            if t.effect == Effect::PixelPhaseBias {
                let v = &t.values;
                for (a, b) in [(v[0], v[2]), (v[1], v[3])] {
                    if 2.0 * PI * (a.abs() + 2.0 * b.abs()) >= MAX_PHASE_SLOPE {
                        return Err(Error::InvalidParameter {
                            name: "pixel_phase_bias",
                            reason: "amplitudes too large to invert (2 pi (|a| + 2 |b|) must be under 0.5 on each axis)",
                        });
                    }
                }
            }
        }
        if let Some(rf) = &self.refraction {
            let ok = rf.a.is_finite()
                && match rf.zenith {
                    Zenith::Site(s) => s.lat.is_finite() && s.lon.is_finite(),
                    Zenith::Fitted { lat, lst0 } => lat.is_finite() && lst0.is_finite(),
                };
            if !ok {
                return Err(Error::NonFinite("refraction parameter"));
            }
        }
        Ok(())
    }

    /// Whether nothing is carried.
    pub fn is_empty(&self) -> bool {
        self.terms.is_empty() && self.refraction.is_none()
    }

    /// What the effects need of each star (the first effect needing each column).
    pub fn needs(&self) -> Needs {
        let mut n = Needs::default();
        for t in &self.terms {
            let slot = match t.effect {
                Effect::ThermalFocal
                | Effect::ThermalPrincipalPoint
                | Effect::ThermalDistortion => &mut n.temp_c,
                Effect::CentroidMagnitudeBias => &mut n.mag,
                Effect::FocalDriftTime => &mut n.time_s,
                _ => continue,
            };
            slot.get_or_insert(t.effect.name());
        }
        if let Some(rf) = &self.refraction {
            let timed = match rf.zenith {
                Zenith::Site(_) => true,
                Zenith::Fitted { .. } => self.refs.t0_s.is_some(),
            };
            if timed {
                n.time_s.get_or_insert(Effect::AtmosphericRefraction.name());
            }
        }
        n
    }

    /// Checks that `at` has what the effects need.
    pub fn check(&self, at: &At) -> Result<(), Error> {
        let n = self.needs();
        for (need, has, column) in [
            (n.mag, at.mag.is_some(), "mag"),
            (n.temp_c, at.temp_c.is_some(), "temp_c"),
            (n.time_s, at.time_s.is_some(), "time_s"),
        ] {
            if let (Some(effect), false) = (need, has) {
                return Err(Error::Missing { column, effect });
            }
        }
        Ok(())
    }

    fn ctx(&self) -> Context {
        full_context(&self.refs, self.site())
    }

    fn site(&self) -> Option<Site> {
        match self.refraction.map(|r| r.zenith) {
            Some(Zenith::Site(s)) => Some(s),
            _ => None,
        }
    }

    /// `c(x)` and `C = ∂c/∂x`: every correction but the phase bias, at the observed pixel.
    fn shift(&self, ctx: &Context, x: &Vec2, at: &At, jac: bool) -> (Vec2, Matrix2<f64>) {
        let mut c = Vec2::zeros();
        let mut jc = Matrix2::zeros();
        let mut b = [Vec2::zeros(); 4];
        for t in &self.terms {
            if t.effect == Effect::PixelPhaseBias {
                continue;
            }
            t.effect.add_to(
                ctx,
                x,
                at,
                &t.values,
                &mut c,
                jac.then_some(&mut jc),
                &mut b,
            );
        }
        (c, jc)
    }

    fn phase(&self) -> Option<&[f64; 4]> {
        self.terms
            .iter()
            .find(|t| t.effect == Effect::PixelPhaseBias)
            .map(|t| &t.values)
    }

    /// The camera pixel of an observed pixel `x` of a star with `at`.
    pub fn to_camera(&self, x: &Vec2, at: &At) -> Result<Vec2, Error> {
        Ok(self.to_camera_jac(x, at)?.0)
    }

    /// The camera pixel of an observed pixel with `∂h/∂x`.
    pub fn to_camera_jac(&self, x: &Vec2, at: &At) -> Result<(Vec2, Matrix2<f64>), Error> {
        if !x.x.is_finite() || !x.y.is_finite() {
            return Err(Error::NonFinite("pixel"));
        }
        self.check(at)?;
        let ctx = self.ctx();
        let (c, jc) = self.shift(&ctx, x, at, true);
        let u = x - c;
        let (h, d) = match self.phase() {
            Some(th) => {
                let hx = invert_phase(u.x, th[0], th[2])?;
                let hy = invert_phase(u.y, th[1], th[3])?;
                let h = Vec2::new(hx, hy);
                (h, effects::phase_gradient(&h, th))
            }
            None => (u, Vec2::zeros()),
        };
        let m = Matrix2::new(
            (1.0 - jc[(0, 0)]) / (1.0 + d.x),
            -jc[(0, 1)] / (1.0 + d.x),
            -jc[(1, 0)] / (1.0 + d.y),
            (1.0 - jc[(1, 1)]) / (1.0 + d.y),
        );
        Ok((h, m))
    }

    /// The observed pixel of a camera pixel `h` of a star with `at`.
    pub fn to_observed(&self, h: &Vec2, at: &At) -> Result<Vec2, Error> {
        Ok(self.to_observed_jac(h, at)?.0)
    }

    /// The observed pixel of a camera pixel with `∂x/∂h`.
    pub fn to_observed_jac(&self, h: &Vec2, at: &At) -> Result<(Vec2, Matrix2<f64>), Error> {
        if !h.x.is_finite() || !h.y.is_finite() {
            return Err(Error::NonFinite("pixel"));
        }
        self.check(at)?;
        let ctx = self.ctx();
        let (g, d) = match self.phase() {
            Some(th) => {
                let p = phase_value(h, th);
                (h + p, effects::phase_gradient(h, th))
            }
            None => (*h, Vec2::zeros()),
        };
        // Newton on x - c(x) = g from x = g + c(g)
        let (x, inv) = effects::solve_observed(
            g,
            NEWTON_TOL_PX,
            "carried effects, camera to observed pixel",
            |x, jac| self.shift(&ctx, x, at, jac),
        )?;
        let dd = Matrix2::new(1.0 + d.x, 0.0, 0.0, 1.0 + d.y);
        Ok((x, inv * dd))
    }

    /// The apparent direction of a catalog direction `v` (refraction; `v` itself without it).
    pub fn apparent(&self, v: &Vec3, at: &At) -> Result<Vec3, Error> {
        let Some(rf) = &self.refraction else {
            return Ok(*v);
        };
        self.check(at)?;
        let z = match rf.zenith {
            Zenith::Site(s) => s.zenith(at.time_s.unwrap_or(0.0)),
            Zenith::Fitted { lat, lst0 } => {
                let dt = match (self.refs.t0_s, at.time_s) {
                    (Some(t0), Some(t)) => t - t0,
                    _ => 0.0,
                };
                effects::fitted_zenith(lat, lst0, dt)
            }
        };
        effects::refract(v, rf.a, &z).ok_or(Error::BehindCamera)
    }

    /// The observed pixel of a body direction `s` through `camera` with the effects, and
    /// `∂x/∂s` (the camera's Jacobian chained with [`Carried::to_observed_jac`]).
    pub fn project(
        &self,
        camera: &Camera,
        s: &Vec3,
        at: &At,
    ) -> Result<(Vec2, Matrix2x3<f64>), Error> {
        let pj = camera.vector_to_pixel_jac(s)?;
        let (x, dx_dh) = self.to_observed_jac(&pj.px, at)?;
        Ok((x, dx_dh * pj.dpx_ds))
    }

    /// The body direction of an observed pixel through `camera` with the effects.
    pub fn direction(&self, camera: &Camera, x: &Vec2, at: &At) -> Result<Vec3, Error> {
        camera.pixel_to_vector(&self.to_camera(x, at)?)
    }
}

/// Observation columns seen through carried effects ([`Carried::correct_columns`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CorrectedColumns {
    /// Camera pixel, x.
    pub x_px: Vec<f64>,
    /// Camera pixel, y.
    pub y_px: Vec<f64>,
    /// Apparent right ascension, degrees.
    pub ra_deg: Vec<f64>,
    /// Apparent declination, degrees.
    pub dec_deg: Vec<f64>,
}

impl Carried {
    /// The columns of observations (one row per star) as the camera model sees them: camera
    /// pixels and apparent directions. `frame` labels group the rows; a frame's temperature and
    /// time are the means of its finite `temp_c`, `time_s` rows (as the OBS.csv reader takes
    /// them); `mag` is per row (NaN: unknown). A row an effect cannot take (a missing value it
    /// needs, a pixel that does not converge) is an [`Error::Row`] naming it.
    #[allow(
        clippy::too_many_arguments,
        reason = "the columns of a table, each a slice, as the readers and Python hold them"
    )]
    pub fn correct_columns(
        &self,
        frame: &[i64],
        x_px: &[f64],
        y_px: &[f64],
        ra_deg: &[f64],
        dec_deg: &[f64],
        mag: Option<&[f64]>,
        temp_c: Option<&[f64]>,
        time_s: Option<&[f64]>,
    ) -> Result<CorrectedColumns, Error> {
        let n = frame.len();
        for len in [x_px.len(), y_px.len(), ra_deg.len(), dec_deg.len()]
            .into_iter()
            .chain(mag.map(<[f64]>::len))
            .chain(temp_c.map(<[f64]>::len))
            .chain(time_s.map(<[f64]>::len))
        {
            if len != n {
                return Err(Error::LengthMismatch {
                    expected: n,
                    got: len,
                });
            }
        }
        // per frame label: the mean of its finite values
        let frame_mean = |col: Option<&[f64]>| -> Vec<Option<f64>> {
            let Some(c) = col else {
                return alloc::vec![None; n];
            };
            let mut sums: alloc::collections::BTreeMap<i64, (f64, usize)> =
                alloc::collections::BTreeMap::new();
            for (l, v) in frame.iter().zip(c) {
                if v.is_finite() {
                    let e = sums.entry(*l).or_insert((0.0, 0));
                    e.0 += v;
                    e.1 += 1;
                }
            }
            frame
                .iter()
                .map(|l| sums.get(l).map(|(s, k)| s / *k as f64))
                .collect()
        };
        let temps = frame_mean(temp_c);
        let times = frame_mean(time_s);
        let mut out = CorrectedColumns::default();
        for i in 0..n {
            let at = At {
                temp_c: temps[i],
                time_s: times[i],
                mag: mag.map(|m| m[i]).filter(|m| m.is_finite()),
            };
            let row = |e: Error| match e {
                Error::Missing { column, .. } => Error::Row {
                    row: i,
                    field: column,
                    message: alloc::string::ToString::to_string(&e),
                },
                other => Error::Row {
                    row: i,
                    field: "x_px",
                    message: alloc::format!("the camera's effects: {other}"),
                },
            };
            let h = self
                .to_camera(&Vec2::new(x_px[i], y_px[i]), &at)
                .map_err(row)?;
            out.x_px.push(h.x);
            out.y_px.push(h.y);
            if self.refraction.is_some() {
                let v = crate::radec_to_vec(
                    crate::math::deg2rad(ra_deg[i]),
                    crate::math::deg2rad(dec_deg[i]),
                );
                let w = self.apparent(&v, &at).map_err(row)?;
                let (ra, dec) = crate::vec_to_radec(&w);
                out.ra_deg.push(crate::math::rad2deg(ra));
                out.dec_deg.push(crate::math::rad2deg(dec));
            } else {
                out.ra_deg.push(ra_deg[i]);
                out.dec_deg.push(dec_deg[i]);
            }
        }
        Ok(out)
    }

    /// The temperature and time of frames simulated through the effects: their reference values,
    /// where an effect needs them (`None` otherwise).
    pub fn simulation_conditions(&self) -> (Option<f64>, Option<f64>) {
        let n = self.needs();
        (
            n.temp_c.map(|_| self.refs.temp_c),
            n.time_s.map(|_| self.refs.time_s),
        )
    }

    /// The effects' names (pixel corrections, then refraction).
    pub fn names(&self) -> Vec<&'static str> {
        self.terms
            .iter()
            .map(|t| t.effect.name())
            .chain(
                self.refraction
                    .map(|_| Effect::AtmosphericRefraction.name()),
            )
            .collect()
    }
}

/// Most Newton iterations of the inverses.
const MAX_NEWTON: usize = 50;

/// The inverses end when a Newton step is below this, pixels.
const NEWTON_TOL_PX: f64 = 1e-12;

impl Refs {
    /// References at the principal point `(x0, y0)` with focal length `f` and square pixels,
    /// every other reference 0 (the diagnosis's power of the radial term: 2).
    pub fn default_for(x0: f64, y0: f64, f: f64) -> Refs {
        Refs {
            x0,
            y0,
            f,
            aspect: 1.0,
            temp_c: 0.0,
            mag: 0.0,
            time_s: 0.0,
            t0_s: None,
            radial_power: 2,
        }
    }
}

/// The effects' constants with every optional static term present.
fn full_context(r: &Refs, site: Option<Site>) -> Context {
    Context {
        x0: r.x0,
        y0: r.y0,
        f: r.f,
        width: 0.0,
        height: 0.0,
        t_mean: r.temp_c,
        t_spread: 0.0,
        n_temp: 0,
        m_mean: r.mag,
        m_spread: 0.0,
        n_mag: 0,
        t0: r.t0_s.unwrap_or(0.0),
        time_mean: r.time_s,
        time_spread: 0.0,
        n_time: 0,
        n_frames: 0,
        aspect: r.aspect,
        radial_power: r.radial_power,
        static_f: true,
        static_pp: true,
        static_k1: true,
        site,
    }
}

/// The phase bias's displacement at camera pixel `h`.
fn phase_value(h: &Vec2, th: &[f64; 4]) -> Vec2 {
    let w = |v: f64, a: f64, b: f64| {
        let p = 2.0 * PI * (v - libm::floor(v));
        a * crate::math::sin(p) + b * crate::math::sin(2.0 * p)
    };
    Vec2::new(w(h.x, th[0], th[2]), w(h.y, th[1], th[3]))
}

/// Solves `h + a sin 2πh + b sin 4πh = u` (monotone in `h` by [`MAX_PHASE_SLOPE`]): Newton,
/// kept inside the bracket `[u - |a| - |b|, u + |a| + |b|]` by bisection.
fn invert_phase(u: f64, a: f64, b: f64) -> Result<f64, Error> {
    let amp = a.abs() + b.abs();
    if amp == 0.0 {
        return Ok(u);
    }
    let g = |h: f64| {
        let p = 2.0 * PI * (h - libm::floor(h));
        (
            h + a * crate::math::sin(p) + b * crate::math::sin(2.0 * p) - u,
            1.0 + 2.0 * PI * (a * crate::math::cos(p) + 2.0 * b * crate::math::cos(2.0 * p)),
        )
    };
    let (mut lo, mut hi) = (u - amp, u + amp);
    let mut h = u;
    for _ in 0..MAX_NEWTON {
        let (r, dr) = g(h);
        if r == 0.0 {
            return Ok(h);
        }
        if r < 0.0 {
            lo = h;
        } else {
            hi = h;
        }
        let mut next = h - r / dr;
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        let step = (next - h).abs();
        h = next;
        if step <= NEWTON_TOL_PX {
            return Ok(h);
        }
    }
    Err(Error::NoConvergence {
        what: "pixel_phase_bias inverse",
        iterations: MAX_NEWTON,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every carried effect at once, with values of a few tenths of a pixel over the field.
    fn all(aspect: f64, site: bool) -> Carried {
        let refs = Refs {
            x0: 512.0,
            y0: 500.0,
            f: 2886.5,
            aspect,
            temp_c: 20.0,
            mag: 5.5,
            time_s: 4000.0,
            t0_s: Some(1000.0),
            radial_power: 3,
        };
        let term = |effect, v: [f64; 4]| Term { effect, values: v };
        Carried {
            refs,
            terms: alloc::vec![
                term(Effect::Decentering, [3e-7, -2e-7, 0.0, 0.0]),
                term(Effect::ThinPrism, [-2e-7, 1.5e-7, 0.0, 0.0]),
                term(Effect::RadialHighOrder, [6e-22, 0.0, 0.0, 0.0]),
                term(Effect::DetectorTilt, [2e-4, -1e-4, 0.0, 0.0]),
                term(Effect::PixelScaleAsymmetry, [3e-4, 0.0, 0.0, 0.0]),
                term(Effect::ThermalFocal, [2e-6, 1e-5, 0.0, 0.0]),
                term(Effect::ThermalPrincipalPoint, [0.01, -0.02, 0.1, -0.1]),
                term(Effect::ThermalDistortion, [1e-14, 2e-13, 0.0, 0.0]),
                term(Effect::CentroidMagnitudeBias, [0.02, -0.01, 1e-5, 0.0]),
                term(Effect::PixelPhaseBias, [0.03, -0.025, 0.008, 0.01]),
                term(Effect::FocalDriftTime, [1e-6, 2e-6, 0.0, 0.0]),
            ],
            refraction: Some(Refraction {
                a: 58.0 / crate::ARCSEC_PER_RAD,
                zenith: if site {
                    Zenith::Site(Site {
                        lat: 0.7,
                        lon: -1.8,
                    })
                } else {
                    Zenith::Fitted {
                        lat: 0.7,
                        lst0: 1.2,
                    }
                },
            }),
        }
    }

    fn at() -> At {
        At {
            temp_c: Some(31.0),
            time_s: Some(9000.0),
            mag: Some(7.2),
        }
    }

    #[test]
    fn round_trip_is_exact_with_every_effect() {
        for aspect in [1.0, 1.92] {
            let c = all(aspect, false);
            c.validate().unwrap();
            let mut worst: f64 = 0.0;
            for i in 0..40 {
                for j in 0..40 {
                    let x = Vec2::new(3.1 + 25.37 * f64::from(i), 7.9 + 25.11 * f64::from(j));
                    let h = c.to_camera(&x, &at()).unwrap();
                    let back = c.to_observed(&h, &at()).unwrap();
                    worst = worst.max((back - x).norm());
                    // and the other way
                    let x2 = c.to_observed(&x, &at()).unwrap();
                    worst = worst.max((c.to_camera(&x2, &at()).unwrap() - x).norm());
                }
            }
            assert!(worst < 1e-9, "aspect {aspect}: {worst} px");
        }
    }

    #[test]
    fn the_effects_move_pixels_by_what_they_should() {
        // a sizeable correction, so the round trip is not trivially the identity
        let c = all(1.0, false);
        let x = Vec2::new(950.0, 80.0);
        let h = c.to_camera(&x, &at()).unwrap();
        assert!((h - x).norm() > 0.2, "{}", (h - x).norm());
        // one effect alone: the phase bias at the camera pixel
        let p = Carried {
            refs: c.refs,
            terms: alloc::vec![Term {
                effect: Effect::PixelPhaseBias,
                values: [0.03, 0.0, 0.0, 0.0]
            }],
            refraction: None,
        };
        let h = Vec2::new(100.25, 40.0);
        let x = p.to_observed(&h, &At::default()).unwrap();
        approx::assert_relative_eq!(x.x, 100.25 + 0.03, epsilon = 1e-12);
        approx::assert_relative_eq!(x.y, 40.0, epsilon = 1e-12);
    }

    #[test]
    fn jacobians_match_finite_differences() {
        for aspect in [1.0, 0.52] {
            let c = all(aspect, false);
            let x = Vec2::new(873.4, 121.7);
            let (_, jh) = c.to_camera_jac(&x, &at()).unwrap();
            let (_, jx) = c.to_observed_jac(&x, &at()).unwrap();
            for axis in 0..2 {
                let e = 1e-5;
                let (mut a, mut b) = (x, x);
                a[axis] += e;
                b[axis] -= e;
                let fd =
                    (c.to_camera(&a, &at()).unwrap() - c.to_camera(&b, &at()).unwrap()) / (2.0 * e);
                assert!((fd - jh.column(axis)).norm() < 1e-7, "{fd} {jh}");
                let fd = (c.to_observed(&a, &at()).unwrap() - c.to_observed(&b, &at()).unwrap())
                    / (2.0 * e);
                assert!((fd - jx.column(axis)).norm() < 1e-7, "{fd} {jx}");
            }
            // direction to observed pixel
            let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 500.0, crate::Model::Radial3)
                .with(crate::Param::K1, -3e-9);
            let s = Vec3::new(0.05, -0.08, 1.0).normalize();
            let (_, js) = c.project(&cam, &s, &at()).unwrap();
            for axis in 0..3 {
                let e = 1e-7;
                let (mut a, mut b) = (s, s);
                a[axis] += e;
                b[axis] -= e;
                let fd = (c.project(&cam, &a, &at()).unwrap().0
                    - c.project(&cam, &b, &at()).unwrap().0)
                    / (2.0 * e);
                assert!(
                    (fd - js.column(axis)).norm() < 1e-4 * js.column(axis).norm().max(1.0),
                    "{fd} {js}"
                );
            }
            // and back to the direction
            let px = c.project(&cam, &s, &at()).unwrap().0;
            let back = c.direction(&cam, &px, &at()).unwrap();
            assert!(crate::angle_between(&back, &s) < 1e-12);
        }
    }

    #[test]
    fn missing_columns_are_errors() {
        let c = all(1.0, true);
        let n = c.needs();
        assert_eq!(n.mag, Some("centroid_magnitude_bias"));
        assert_eq!(n.temp_c, Some("thermal_focal"));
        assert_eq!(n.time_s, Some("focal_drift_time"));
        let mut a = at();
        a.mag = None;
        assert_eq!(
            c.to_camera(&Vec2::new(1.0, 1.0), &a),
            Err(Error::Missing {
                column: "mag",
                effect: "centroid_magnitude_bias"
            })
        );
        // static effects need nothing
        let s = Carried {
            refs: c.refs,
            terms: alloc::vec![Term {
                effect: Effect::DetectorTilt,
                values: [1e-4, 0.0, 0.0, 0.0]
            }],
            refraction: None,
        };
        assert_eq!(s.needs(), Needs::default());
        assert!(s.to_camera(&Vec2::new(3.0, 4.0), &At::default()).is_ok());
    }

    #[test]
    fn refraction_lifts_the_catalog_direction() {
        let c = all(1.0, true);
        // 40 degrees from the zenith of the site at the star's time
        let z = Site {
            lat: 0.7,
            lon: -1.8,
        }
        .zenith(9000.0);
        let (ra, dec) = crate::vec_to_radec(&z);
        let v = crate::radec_to_vec(ra, dec - 0.7);
        let w = c.apparent(&v, &at()).unwrap();
        let lift = crate::angle_between(&v, &w) * crate::ARCSEC_PER_RAD;
        // R = A tan z to first order
        approx::assert_relative_eq!(lift, 58.0 * crate::math::tan(0.7), max_relative = 1e-3);
        let mut a = at();
        a.time_s = None;
        assert!(matches!(
            c.apparent(&v, &a),
            Err(Error::Missing {
                column: "time_s",
                ..
            })
        ));
    }

    #[test]
    fn a_phase_bias_too_large_to_invert_is_refused() {
        let mut c = all(1.0, false);
        for t in &mut c.terms {
            if t.effect == Effect::PixelPhaseBias {
                t.values[0] = 0.09;
            }
        }
        assert!(matches!(
            c.validate(),
            Err(Error::InvalidParameter {
                name: "pixel_phase_bias",
                ..
            })
        ));
    }

    #[test]
    fn from_fit_pads_the_static_terms_and_leaves_what_is_not_carried() {
        let ctx = full_context(&Refs::default_for(512.0, 512.0, 2886.5), None);
        let mut ctx = Context {
            static_f: false,
            n_time: 3,
            t0: 100.0,
            ..ctx
        };
        ctx.static_pp = false;
        let effects = [
            Effect::ThermalFocal,
            Effect::CentroidNoise,
            Effect::ThermalPrincipalPoint,
            Effect::AtmosphericRefraction,
        ];
        let theta = [1e-5, 0.01, 0.02, 3e-4, 0.6, 1.1];
        let (c, left) = Carried::from_fit(&ctx, &effects, &theta).unwrap();
        assert_eq!(left, alloc::vec![Effect::CentroidNoise]);
        assert_eq!(c.terms[0].values, [1e-5, 0.0, 0.0, 0.0]);
        assert_eq!(c.terms[1].values, [0.01, 0.02, 0.0, 0.0]);
        assert_eq!(
            c.refraction,
            Some(Refraction {
                a: 3e-4,
                zenith: Zenith::Fitted {
                    lat: 0.6,
                    lst0: 1.1
                }
            })
        );
        assert_eq!(c.refs.t0_s, Some(100.0));
        assert_eq!(Carried::param_names(Effect::ThermalFocal), &["c", "s0"][..]);
    }
}
