//! The library of candidate effects: small extensions of the trusted model, each with its own
//! parameters.
//!
//! Most effects are *correction terms* added to the predicted pixel, linear in their parameters,
//! with the basis evaluated at the (noise-free) observed pixel `x` (the phase: at the camera's
//! pixel) relative to the nominal principal point,
//! `d = x - (x0, y0)`, `r² = |d|²` (pixels), `ΔT = T - T̄` (frame temperature minus the mean over
//! frames, °C) and `Δm = m - m̄` (magnitude minus the mean):
//!
//! | effect | parameters | displacement of the observed pixel |
//! |---|---|---|
//! | `decentering` | `p1, p2` (px⁻¹) | `(p1 (3dx² + dy²) + 2 p2 dx dy, p2 (dx² + 3dy²) + 2 p1 dx dy)`, seed 000 eq. 3 |
//! | `thin_prism` | `s1, s2` (px⁻¹) | `(s1 r², s2 r²)`, seed 000 eq. 4 |
//! | `radial_high_order` | `k` | `d r^(2m)`, `m` one above the highest radial term the trusted model frees (seed 001 eq. 4) |
//! | `detector_tilt` | `tau_x, tau_y` (rad) | `d (tau_x dx + tau_y dy) / f`: first order of a tilted image plane; not a candidate with `x0` or `y0` free ([`Effect::not_applicable`]) |
//! | `pixel_scale_asymmetry` | `e` | `(0, e dy)` on the observed offset: the observed y offset is the camera's over `1 - e`, so `fy/fx = 1/(1 - e)` (`≈ 1 + e`; reported as `fy_over_fx`) |
//! | `thermal_focal` | `c` (1/°C) [, `s0`] | `c ΔT d` [+ `s0 d`]: focal length `f (1 + s0 + c ΔT)` |
//! | `thermal_principal_point` | `ax, ay` (px/°C) [, `dx0, dy0` (px)] | `(ax, ay) ΔT` [+ `(dx0, dy0)`] |
//! | `thermal_distortion` | `c` (px⁻²/°C) [, `dk1`] | `c ΔT r² d` [+ `dk1 r² d`]: `k1 + dk1 + c ΔT` |
//! | `centroid_magnitude_bias` | `bx, by` (px/mag), `br` (1/mag) | `(bx, by) Δm + br Δm d` |
//! | `pixel_phase_bias` | `ax, ay, bx, by` (px) | `(ax sin 2πφx + bx sin 4πφx, ay sin 2πφy + by sin 4πφy)`, `φ = x - ⌊x⌋` |
//! | `focal_drift_time` | `c` (1/h) [, `s0`] | `c Δt d` [+ `s0 d`], `Δt` the frame time minus the mean, hours: `thermal_focal` for frames with no temperature |
//!
//! A thermal effect is "the parameter is off and drifts with temperature": when the trusted
//! model holds that parameter fixed, the effect also has the static term in brackets (otherwise
//! the calibration absorbs it, and a static term would duplicate a free parameter), so data whose
//! reference temperature is not the mean of the frames are explained by one effect.
//!
//! `frame_scale_variation` gives each frame a plate scale `s_k` of its own, fitted with the
//! frame's attitude (a frame-local parameter of the [`engine`](super::engine)): the predicted
//! image offset becomes `(1 + s_k)(h - c)`. With the focal length free one frame is the
//! reference, so it has `n_frames - 1` parameters; it contains any focal length that is a
//! function of the frame, so it is not fitted together with `thermal_focal` or
//! `focal_drift_time`.
//!
//! The noise effects describe the dispersion, not a displacement (star `i` has per-axis 1-sigma
//! `(sx, sy) e^{β Δm_i}`, see [`Noise`](super::engine::Noise)): `centroid_noise` estimates one
//! level, `anisotropic_noise` the two axes' (interlaced read-out, elongated images),
//! `noise_vs_magnitude` a level and the slope `β` of `ln σ` against magnitude (fainter stars
//! centroid worse). They are selected after the structured effects ([`Effect::is_structured`]).
//!
//! Three effects are not pixel corrections:
//! - `atmospheric_refraction` moves the catalog direction `v` toward the zenith `ẑ` by the
//!   refraction `R = A tan z` (Smart, *Textbook on Spherical Astronomy*, §52), to first order in
//!   `A`: `v' ∝ v + A (ẑ / cos z - v)` with `cos z = v·ẑ`. The zenith is at declination `φ` (the
//!   site latitude) and right ascension `λ0 + ω⊕ (t - t0)` (local sidereal time, `ω⊕` the sidereal
//!   rate), so parameters are `A` (rad), `lat` and `lst0` (rad); with the site and absolute times
//!   given (see [`Site`]) only `A` is fitted.
//! - `misidentified_stars`: the observations are a mixture of correctly identified stars
//!   (Gaussian, `σ`) and wrong identifications, uniform over the detector:
//!   `p(r) = (1 - ε) N(r; σ) + ε / (W H)`; the parameter is `ε`.
//! - the noise effects (above): the centroid noise is estimated (`σ̂² = χ²σ0² / ν` for one
//!   level) instead of taken from the camera file.
//!
//! The model is `x = h + c(x) + P(h)` ([`carried`](super::carried)): `h` the camera's pixel,
//! `c` the corrections at the pixel itself, `P` the sub-pixel phase at the camera pixel. The
//! engine predicts `x` by solving that equation (Newton, from `h + c(h)`), and the residual is
//! the observation minus the prediction. It never puts the *measured* pixel into a basis: with
//! `c(x_obs)` the residual of a star with noise `n` is `(I - C) n` (`C = ∂c/∂x`), and a fit lowers
//! `χ²` by about `2 tr C` per star by choosing a `C` that shrinks the noise, a gain the likelihood
//! would have to pay back through its Jacobian `|I - C|` (it found `radial_high_order` at 5-7
//! sigma in noise-only frames of 3e4-1e5 stars, where a linear fit of the same residuals gives
//! 0.9). The sub-pixel phase is taken at the camera pixel because `sin 2πφ` of a measured phase
//! would add `2π a σ` of noise and dilute `a` by `exp(-(2πσ)²/2)`; its Jacobian carries the
//! chain factor `I + ∂P/∂h` ([`phase_gradient`]).

use crate::{math, Camera, Param, Vec2, Vec3};
use alloc::string::String;
use core::f64::consts::PI;

/// Sidereal rotation rate of the Earth, rad/s (IERS Conventions 2010, `ω = 7.292115e-5`).
pub const EARTH_RATE: f64 = 7.292_115_146_706_979e-5;

/// A candidate effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Effect {
    /// Decentering distortion `p1, p2`.
    Decentering,
    /// Thin-prism distortion `s1, s2`.
    ThinPrism,
    /// The next radial term.
    RadialHighOrder,
    /// Detector tilted about its x and y axes.
    DetectorTilt,
    /// Different pixel scale in y than in x.
    PixelScaleAsymmetry,
    /// Focal length changing with temperature.
    ThermalFocal,
    /// Principal point moving with temperature.
    ThermalPrincipalPoint,
    /// Radial distortion changing with temperature.
    ThermalDistortion,
    /// Centroid bias growing with magnitude.
    CentroidMagnitudeBias,
    /// Sub-pixel (S-curve) centroid bias.
    PixelPhaseBias,
    /// Some stars wrongly identified.
    MisidentifiedStars,
    /// The centroid noise is not the camera file's.
    CentroidNoise,
    /// Atmospheric refraction (ground tests).
    AtmosphericRefraction,
    /// A plate scale of its own in each frame (mixed crops or zoom, a thermal drift without
    /// temperature telemetry).
    FrameScaleVariation,
    /// Focal length drifting with time (when the frames carry no temperature).
    FocalDriftTime,
    /// Centroid noise different in x and y (interlaced read-out, elongated images).
    AnisotropicNoise,
    /// Centroid noise growing with magnitude (fainter stars centroid worse).
    NoiseVsMagnitude,
}

/// How an effect enters the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Pixel correction linear in the parameters.
    Linear,
    /// Refraction of the catalog directions.
    Refraction,
    /// Outlier mixture.
    Mixture,
    /// Estimated noise (the dispersion, not a displacement).
    Noise,
    /// A parameter of each frame's own, fitted with the frame's attitude.
    Local,
}

/// Site of a ground test: the zenith is then known from the times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    /// Geodetic latitude, radians.
    pub lat: f64,
    /// East longitude, radians.
    pub lon: f64,
}

impl Site {
    /// Zenith unit vector (ICRS, neglecting precession, nutation and polar motion, well below
    /// the arc-minute that matters for refraction) at `t` seconds since J2000.0 (UT1):
    /// Greenwich mean sidereal time `280.46061837° + 360.98564736629° d` (IAU 1982, Meeus
    /// eq. 12.4 to first order, `d` days) plus the longitude.
    pub fn zenith(&self, t: f64) -> Vec3 {
        let gmst = math::deg2rad(280.460_618_37 + 360.985_647_366_29 * t / 86_400.0);
        let lst = gmst + self.lon;
        crate::radec_to_vec(lst, self.lat)
    }
}

/// Dataset-wide constants the effects use (not fitted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Context {
    /// Nominal principal point, pixels.
    pub x0: f64,
    /// Nominal principal point, pixels.
    pub y0: f64,
    /// Nominal focal length, pixels.
    pub f: f64,
    /// Detector width, pixels.
    pub width: f64,
    /// Detector height, pixels.
    pub height: f64,
    /// Mean frame temperature, °C (0 when no frame has one).
    pub t_mean: f64,
    /// Spread (max - min) of the frame temperatures, °C.
    pub t_spread: f64,
    /// Number of frames with a temperature.
    pub n_temp: usize,
    /// Mean magnitude (0 when none is known).
    pub m_mean: f64,
    /// Spread of the magnitudes.
    pub m_spread: f64,
    /// Stars with a magnitude.
    pub n_mag: usize,
    /// Time of the first frame with one, seconds (0 when none).
    pub t0: f64,
    /// Mean frame time, seconds (0 when no frame has one).
    pub time_mean: f64,
    /// Spread (max - min) of the frame times, seconds.
    pub time_spread: f64,
    /// Number of frames with a time.
    pub n_time: usize,
    /// Number of frames.
    pub n_frames: usize,
    /// `fx/fy` of the nominal camera (1 for square pixels): the lens terms are radial in
    /// `(dx, dy fx/fy)`.
    pub aspect: f64,
    /// Power `m` of the `r^(2m)` term of `radial_high_order`.
    pub radial_power: u32,
    /// The trusted model holds `f` fixed: `thermal_focal` also has a static scale term.
    pub static_f: bool,
    /// The trusted model holds `x0, y0` fixed: `thermal_principal_point` also has a static
    /// offset.
    pub static_pp: bool,
    /// The trusted model holds `k1` fixed: `thermal_distortion` also has a static term.
    pub static_k1: bool,
    /// Site of a ground test, if known.
    pub site: Option<Site>,
}

impl Effect {
    /// Every effect of the library.
    pub const ALL: [Effect; 17] = [
        Effect::Decentering,
        Effect::ThinPrism,
        Effect::RadialHighOrder,
        Effect::DetectorTilt,
        Effect::PixelScaleAsymmetry,
        Effect::ThermalFocal,
        Effect::ThermalPrincipalPoint,
        Effect::ThermalDistortion,
        Effect::FocalDriftTime,
        Effect::FrameScaleVariation,
        Effect::CentroidMagnitudeBias,
        Effect::PixelPhaseBias,
        Effect::MisidentifiedStars,
        Effect::AtmosphericRefraction,
        Effect::CentroidNoise,
        Effect::AnisotropicNoise,
        Effect::NoiseVsMagnitude,
    ];

    /// Name used in files, the CLI and JSON.
    pub const fn name(self) -> &'static str {
        match self {
            Effect::Decentering => "decentering",
            Effect::ThinPrism => "thin_prism",
            Effect::RadialHighOrder => "radial_high_order",
            Effect::DetectorTilt => "detector_tilt",
            Effect::PixelScaleAsymmetry => "pixel_scale_asymmetry",
            Effect::ThermalFocal => "thermal_focal",
            Effect::ThermalPrincipalPoint => "thermal_principal_point",
            Effect::ThermalDistortion => "thermal_distortion",
            Effect::CentroidMagnitudeBias => "centroid_magnitude_bias",
            Effect::PixelPhaseBias => "pixel_phase_bias",
            Effect::MisidentifiedStars => "misidentified_stars",
            Effect::CentroidNoise => "centroid_noise",
            Effect::AtmosphericRefraction => "atmospheric_refraction",
            Effect::FrameScaleVariation => "frame_scale_variation",
            Effect::FocalDriftTime => "focal_drift_time",
            Effect::AnisotropicNoise => "anisotropic_noise",
            Effect::NoiseVsMagnitude => "noise_vs_magnitude",
        }
    }

    /// The effect of a name.
    pub fn from_name(name: &str) -> Option<Effect> {
        Effect::ALL.into_iter().find(|e| e.name() == name)
    }

    /// One-line description for reports.
    pub const fn description(self) -> &'static str {
        match self {
            Effect::Decentering => "decentering distortion (lens elements off axis)",
            Effect::ThinPrism => "thin-prism distortion (lens or detector wedge)",
            Effect::RadialHighOrder => "a higher radial distortion term",
            Effect::DetectorTilt => "detector plane tilted to the optical axis",
            Effect::PixelScaleAsymmetry => "pixel scale differs between x and y",
            Effect::ThermalFocal => "focal length changes with temperature",
            Effect::ThermalPrincipalPoint => "principal point moves with temperature",
            Effect::ThermalDistortion => "radial distortion changes with temperature",
            Effect::CentroidMagnitudeBias => "centroid bias that grows with magnitude",
            Effect::PixelPhaseBias => "sub-pixel (S-curve) centroid bias",
            Effect::MisidentifiedStars => "some stars are wrongly identified",
            Effect::CentroidNoise => "centroid noise larger than the camera file says",
            Effect::AtmosphericRefraction => "atmospheric refraction (ground test)",
            Effect::FrameScaleVariation => {
                "plate scale differs from frame to frame (mixed crops, zoom, untracked drift)"
            }
            Effect::FocalDriftTime => "focal length drifts with time",
            Effect::AnisotropicNoise => "centroid noise differs between x and y",
            Effect::NoiseVsMagnitude => "centroid noise grows with magnitude",
        }
    }

    /// Whether the effect is a structured one (a displacement of the stars or wrong
    /// identifications), selected before the noise effects, which describe what is left.
    pub const fn is_structured(self) -> bool {
        !matches!(self.kind(), Kind::Noise)
    }

    /// Whether the effect moves a star's predicted pixel or its Jacobians: every kind but the
    /// noise (the dispersion) and the outlier mixture (the classification), which weight and
    /// classify the stars of a build, not the prediction ([`super::engine::Spec::predicts_as`]).
    pub const fn shapes_prediction(self) -> bool {
        !matches!(self.kind(), Kind::Noise | Kind::Mixture)
    }

    /// Whether the effect is a correction taken at the observed pixel, which the prediction
    /// solves for (a linear effect but the sub-pixel phase, taken at the camera pixel).
    pub(crate) fn implicit(self) -> bool {
        self.kind() == Kind::Linear && !matches!(self, Effect::PixelPhaseBias)
    }

    /// How the effect enters the model.
    pub const fn kind(self) -> Kind {
        match self {
            Effect::MisidentifiedStars => Kind::Mixture,
            Effect::CentroidNoise | Effect::AnisotropicNoise | Effect::NoiseVsMagnitude => {
                Kind::Noise
            }
            Effect::AtmosphericRefraction => Kind::Refraction,
            Effect::FrameScaleVariation => Kind::Local,
            _ => Kind::Linear,
        }
    }

    /// Names of the least-squares parameters (empty for the mixture and the noise, whose single
    /// parameter is not a least-squares unknown).
    pub fn param_names(self, ctx: &Context) -> &'static [&'static str] {
        match self {
            Effect::Decentering => &["p1", "p2"],
            Effect::ThinPrism => &["s1", "s2"],
            Effect::RadialHighOrder => &["k"],
            Effect::DetectorTilt => &["tau_x", "tau_y"],
            Effect::PixelScaleAsymmetry => &["e"],
            Effect::ThermalFocal | Effect::FocalDriftTime if ctx.static_f => &["c", "s0"],
            Effect::ThermalDistortion if ctx.static_k1 => &["c", "dk1"],
            Effect::ThermalFocal | Effect::FocalDriftTime | Effect::ThermalDistortion => &["c"],
            Effect::ThermalPrincipalPoint if ctx.static_pp => &["ax", "ay", "dx0", "dy0"],
            Effect::ThermalPrincipalPoint => &["ax", "ay"],
            Effect::PixelPhaseBias => &["ax", "ay", "bx", "by"],
            Effect::CentroidMagnitudeBias => &["bx", "by", "br"],
            Effect::MisidentifiedStars
            | Effect::CentroidNoise
            | Effect::AnisotropicNoise
            | Effect::NoiseVsMagnitude
            | Effect::FrameScaleVariation => &[],
            Effect::AtmosphericRefraction => {
                if ctx.site.is_some() {
                    &["A"]
                } else {
                    &["A", "lat", "lst0"]
                }
            }
        }
    }

    /// The unit of the effect's parameter `name` as the diagnosis reports it ([`ParamEstimate`]
    /// names; empty for a pure number): what one unit of it displaces a star by follows from
    /// [`Effect::basis`] (pixel offsets `d` from the principal point, temperatures in °C,
    /// magnitudes, hours).
    ///
    /// [`ParamEstimate`]: super::outcome::ParamEstimate
    pub fn param_unit(self, name: &str, ctx: &Context) -> String {
        let unit = match (self, name) {
            // (3 dx² + dy², 2 dx dy) p: per pixel
            (Effect::Decentering | Effect::ThinPrism, _) => "1/px",
            (Effect::RadialHighOrder, _) => {
                return alloc::format!("px^-{}", 2 * ctx.radial_power);
            }
            (Effect::DetectorTilt, _) => "rad",
            (Effect::ThermalFocal, "c") => "1/C",
            (Effect::FocalDriftTime, "c_per_hour" | "c") => "1/h",
            (Effect::ThermalPrincipalPoint, "ax" | "ay") => "px/C",
            (Effect::ThermalDistortion, "c") => "1/(px^2 C)",
            (Effect::ThermalDistortion, _) => "1/px^2",
            (Effect::CentroidMagnitudeBias, "br") => "1/mag",
            (Effect::CentroidMagnitudeBias, _) => "px/mag",
            // offsets of the principal point, the sub-pixel bias's amplitudes, the noise
            (Effect::ThermalPrincipalPoint | Effect::PixelPhaseBias, _)
            | (_, "sigma_px" | "sigma_x_px" | "sigma_y_px") => "px",
            (Effect::MisidentifiedStars, "n_wrong") => "stars",
            (_, "beta_per_mag") => "1/mag",
            (Effect::AtmosphericRefraction, "A_arcsec") => "arcsec",
            (Effect::AtmosphericRefraction, _) => "deg",
            // relative scales (s0, e, fy_over_fx, scale_rms, scale[..]), fractions and R^2
            _ => "",
        };
        String::from(unit)
    }

    /// Number of least-squares parameters.
    pub fn n_ls_params(self, ctx: &Context) -> usize {
        self.param_names(ctx).len()
    }

    /// Number of parameters counted by the information criterion and the likelihood-ratio test
    /// when the effect joins a model without others of its kind (noise effects that share
    /// parameters count only what they add, see [`noise_dof`]).
    pub fn n_params(self, ctx: &Context) -> usize {
        match self {
            Effect::MisidentifiedStars | Effect::CentroidNoise => 1,
            Effect::AnisotropicNoise | Effect::NoiseVsMagnitude => 2,
            // one scale per frame; with the focal length free, one frame is the reference
            Effect::FrameScaleVariation => ctx.n_frames.saturating_sub(usize::from(!ctx.static_f)),
            _ => self.n_ls_params(ctx),
        }
    }

    /// Why the effect cannot be fitted to a dataset, if it cannot (`free`: the trusted model's
    /// free parameters; an effect they already contain is not a candidate).
    pub fn not_applicable(
        self,
        ctx: &Context,
        n_frames: usize,
        free: &[Param],
    ) -> Option<&'static str> {
        let has = |ps: &[Param]| ps.iter().any(|p| free.contains(p));
        match self {
            Effect::Decentering if has(&[Param::P1, Param::P2]) => {
                Some("the trusted model already calibrates p1, p2")
            }
            Effect::ThinPrism if has(&[Param::S1, Param::S2]) => {
                Some("the trusted model already calibrates s1, s2")
            }
            // A rotation delta about x moves the pixel by delta (dx dy / f, f + dy² / f): the
            // principal-point shift delta (0, f) plus delta times tau_y's column d dy / f (and
            // the same about y for tau_x). With x0 or y0 free the tilt's columns are those of
            // the attitude and the principal point to first order, and a fit reads it from
            // the second order and the distortion's centre instead (on a narrow field, a tilt
            // of degrees that moves the principal point by hundreds of pixels). With them held,
            // a tilt is also what an error of the held point looks like (tau = dx0 / f), so
            // they must come from elsewhere (the lab).
            Effect::DetectorTilt if has(&[Param::X0, Param::Y0]) => Some(
                "with x0_px or y0_px free a tilt is a rotation plus a principal-point shift: hold them at lab values to test it",
            ),
            Effect::PixelScaleAsymmetry if has(&[Param::Fy]) => {
                Some("the trusted model already calibrates fy_px")
            }
            Effect::ThermalFocal | Effect::ThermalPrincipalPoint | Effect::ThermalDistortion => {
                if ctx.n_temp < 2 || ctx.t_spread < 0.5 {
                    Some("needs frames at two or more temperatures (temp_c spread >= 0.5 C)")
                } else {
                    None
                }
            }
            Effect::CentroidMagnitudeBias | Effect::NoiseVsMagnitude => {
                if ctx.n_mag < 10 || ctx.m_spread < 0.5 {
                    Some("needs star magnitudes (mag) spanning >= 0.5 mag")
                } else {
                    None
                }
            }
            Effect::FrameScaleVariation => {
                if n_frames < 3 {
                    Some("needs three or more frames")
                } else {
                    None
                }
            }
            Effect::FocalDriftTime => {
                if ctx.n_temp >= 2 && ctx.t_spread >= 0.5 {
                    Some("the frames carry temperatures (temp_c): thermal_focal models the drift")
                } else if ctx.n_time < 3 || ctx.time_spread <= 0.0 {
                    Some("needs frame times (time_s) at three or more frames")
                } else {
                    None
                }
            }
            Effect::AtmosphericRefraction => {
                if ctx.site.is_none() && n_frames < 3 {
                    Some(
                        "needs three or more frames to fit a zenith (or a site in the camera file)",
                    )
                } else {
                    None
                }
            }
            _ => None,
        }
    }

    /// Writes the displacement of the observed pixel per unit of each parameter (a linear
    /// effect's basis) into `out`; returns the number of columns written.
    pub fn basis(self, ctx: &Context, px: &Vec2, at: &At, out: &mut [Vec2; 4]) -> usize {
        let (temp_c, mag) = (at.temp_c, at.mag);
        // the offset in angle-proportional units (x pixels; y scaled by fx/fy for non-square
        // pixels), where a lens term is radial
        let q = ctx.aspect;
        let dx = px.x - ctx.x0;
        let dy = (px.y - ctx.y0) * q;
        let d = Vec2::new(dx, dy);
        let r2 = dx * dx + dy * dy;
        let dt = temp_c.map_or(0.0, |t| t - ctx.t_mean);
        let dm = mag.map_or(0.0, |m| m - ctx.m_mean);
        let n = self.basis_angle(ctx, px, at, d, r2, dt, dm, out);
        if q != 1.0 {
            // back to pixels: the y displacement of a term in field angle is fy/fx of it; the
            // pixel-space terms (phase bias, principal point and magnitude shifts) stay
            let first = match self {
                Effect::PixelPhaseBias | Effect::ThermalPrincipalPoint => n,
                Effect::CentroidMagnitudeBias => 2,
                _ => 0,
            };
            for b in out.iter_mut().take(n).skip(first) {
                b.y /= q;
            }
        }
        n
    }

    /// The derivative of each column of [`Effect::basis`] with respect to the pixel it is
    /// evaluated at (`∂b_c/∂px`, 2×2 each) into `out`; returns the number of columns (that of
    /// `basis`). In angle-proportional units `d' = S d`, `S = diag(1, fx/fy)`, the lens terms'
    /// columns are `b = U b'(d')` with `U = S⁻¹` (identity for the pixel-space ones), so
    /// `∂b/∂px = U (∂b'/∂d') S`.
    pub fn basis_jacobian(
        self,
        ctx: &Context,
        px: &Vec2,
        at: &At,
        out: &mut [nalgebra::Matrix2<f64>; 4],
    ) -> usize {
        use nalgebra::Matrix2;
        let q = ctx.aspect;
        let (dx, dy) = (px.x - ctx.x0, (px.y - ctx.y0) * q);
        let d = Vec2::new(dx, dy);
        let r2 = dx * dx + dy * dy;
        let dt = at.temp_c.map_or(0.0, |t| t - ctx.t_mean);
        let dm = at.mag.map_or(0.0, |m| m - ctx.m_mean);
        let eye = Matrix2::identity();
        let ddt = d * d.transpose();
        let zero = Matrix2::zeros();
        // ∂b'/∂d' of each column
        let n = match self {
            Effect::Decentering => {
                out[0] = Matrix2::new(6.0 * dx, 2.0 * dy, 2.0 * dy, 2.0 * dx);
                out[1] = Matrix2::new(2.0 * dy, 2.0 * dx, 2.0 * dx, 6.0 * dy);
                2
            }
            Effect::ThinPrism => {
                out[0] = Matrix2::new(2.0 * dx, 2.0 * dy, 0.0, 0.0);
                out[1] = Matrix2::new(0.0, 0.0, 2.0 * dx, 2.0 * dy);
                2
            }
            Effect::RadialHighOrder => {
                let m = ctx.radial_power;
                let mut p = 1.0; // r^(2m)
                let mut pm1 = 1.0; // r^(2m - 2)
                for k in 0..m {
                    p *= r2;
                    if k + 1 < m {
                        pm1 *= r2;
                    }
                }
                out[0] = eye * p + ddt * (2.0 * f64::from(m) * pm1);
                1
            }
            Effect::DetectorTilt => {
                out[0] = eye * (dx / ctx.f) + Matrix2::new(dx / ctx.f, 0.0, dy / ctx.f, 0.0);
                out[1] = eye * (dy / ctx.f) + Matrix2::new(0.0, dx / ctx.f, 0.0, dy / ctx.f);
                2
            }
            Effect::PixelScaleAsymmetry => {
                out[0] = Matrix2::new(0.0, 0.0, 0.0, 1.0);
                1
            }
            Effect::ThermalFocal | Effect::FocalDriftTime => {
                let w = if self == Effect::ThermalFocal {
                    dt
                } else {
                    at.time_s.map_or(0.0, |t| (t - ctx.time_mean) / 3600.0)
                };
                out[0] = eye * w;
                out[1] = eye;
                if ctx.static_f {
                    2
                } else {
                    1
                }
            }
            Effect::ThermalPrincipalPoint => {
                out.fill(zero);
                if ctx.static_pp {
                    4
                } else {
                    2
                }
            }
            Effect::ThermalDistortion => {
                let j = eye * r2 + ddt * 2.0;
                out[0] = j * dt;
                out[1] = j;
                if ctx.static_k1 {
                    2
                } else {
                    1
                }
            }
            Effect::CentroidMagnitudeBias => {
                out[0] = zero;
                out[1] = zero;
                out[2] = eye * dm;
                3
            }
            Effect::PixelPhaseBias => {
                // in pixels, evaluated at the pixel itself
                let fx = 2.0 * PI * (px.x - libm::floor(px.x));
                let fy = 2.0 * PI * (px.y - libm::floor(px.y));
                out[0] = Matrix2::new(2.0 * PI * math::cos(fx), 0.0, 0.0, 0.0);
                out[1] = Matrix2::new(0.0, 0.0, 0.0, 2.0 * PI * math::cos(fy));
                out[2] = Matrix2::new(4.0 * PI * math::cos(2.0 * fx), 0.0, 0.0, 0.0);
                out[3] = Matrix2::new(0.0, 0.0, 0.0, 4.0 * PI * math::cos(2.0 * fy));
                return 4;
            }
            Effect::MisidentifiedStars
            | Effect::CentroidNoise
            | Effect::AtmosphericRefraction
            | Effect::FrameScaleVariation
            | Effect::AnisotropicNoise
            | Effect::NoiseVsMagnitude => return 0,
        };
        // back to pixels: U J S (the pixel-space columns: J S with U = I, but they are
        // constant in d or, for the magnitude bias's radial column, geometric)
        let first = match self {
            Effect::ThermalPrincipalPoint => n,
            Effect::CentroidMagnitudeBias => 2,
            _ => 0,
        };
        for (c, m) in out.iter_mut().take(n).enumerate() {
            let mut j = *m;
            // S on the right: the y column scales by q
            j[(0, 1)] *= q;
            j[(1, 1)] *= q;
            if c >= first {
                // U on the left: the y row divides by q
                j[(1, 0)] /= q;
                j[(1, 1)] /= q;
            }
            *m = j;
        }
        n
    }

    /// [`Effect::basis`] in angle-proportional units: `d` the offset from the nominal principal
    /// point, `r2 = |d|²`, `dt` and `dm` the temperature and magnitude offsets (`px` and `at` as
    /// given to `basis`).
    #[allow(
        clippy::too_many_arguments,
        reason = "the per-row inputs of the basis (pixel, offsets, temperature, magnitude), each a scalar of the hot loop"
    )]
    fn basis_angle(
        self,
        ctx: &Context,
        px: &Vec2,
        at: &At,
        d: Vec2,
        r2: f64,
        dt: f64,
        dm: f64,
        out: &mut [Vec2; 4],
    ) -> usize {
        let (dx, dy) = (d.x, d.y);
        match self {
            Effect::Decentering => {
                out[0] = Vec2::new(3.0 * dx * dx + dy * dy, 2.0 * dx * dy);
                out[1] = Vec2::new(2.0 * dx * dy, dx * dx + 3.0 * dy * dy);
                2
            }
            Effect::ThinPrism => {
                out[0] = Vec2::new(r2, 0.0);
                out[1] = Vec2::new(0.0, r2);
                2
            }
            Effect::RadialHighOrder => {
                let mut p = 1.0;
                for _ in 0..ctx.radial_power {
                    p *= r2;
                }
                out[0] = d * p;
                1
            }
            Effect::DetectorTilt => {
                out[0] = d * (dx / ctx.f);
                out[1] = d * (dy / ctx.f);
                2
            }
            Effect::PixelScaleAsymmetry => {
                out[0] = Vec2::new(0.0, dy);
                1
            }
            Effect::ThermalFocal => {
                out[0] = d * dt;
                out[1] = d;
                if ctx.static_f {
                    2
                } else {
                    1
                }
            }
            Effect::FocalDriftTime => {
                out[0] = d * at.time_s.map_or(0.0, |t| (t - ctx.time_mean) / 3600.0);
                out[1] = d;
                if ctx.static_f {
                    2
                } else {
                    1
                }
            }
            Effect::ThermalPrincipalPoint => {
                out[0] = Vec2::new(dt, 0.0);
                out[1] = Vec2::new(0.0, dt);
                out[2] = Vec2::new(1.0, 0.0);
                out[3] = Vec2::new(0.0, 1.0);
                if ctx.static_pp {
                    4
                } else {
                    2
                }
            }
            Effect::ThermalDistortion => {
                out[0] = d * (r2 * dt);
                out[1] = d * r2;
                if ctx.static_k1 {
                    2
                } else {
                    1
                }
            }
            Effect::CentroidMagnitudeBias => {
                out[0] = Vec2::new(dm, 0.0);
                out[1] = Vec2::new(0.0, dm);
                out[2] = d * dm;
                3
            }
            Effect::PixelPhaseBias => {
                let fx = px.x - libm::floor(px.x);
                let fy = px.y - libm::floor(px.y);
                out[0] = Vec2::new(math::sin(2.0 * PI * fx), 0.0);
                out[1] = Vec2::new(0.0, math::sin(2.0 * PI * fy));
                out[2] = Vec2::new(math::sin(4.0 * PI * fx), 0.0);
                out[3] = Vec2::new(0.0, math::sin(4.0 * PI * fy));
                4
            }
            Effect::MisidentifiedStars
            | Effect::CentroidNoise
            | Effect::AtmosphericRefraction
            | Effect::FrameScaleVariation
            | Effect::AnisotropicNoise
            | Effect::NoiseVsMagnitude => 0,
        }
    }
}

/// What is known of one star where a basis is evaluated: its frame's temperature and time and
/// its magnitude.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct At {
    /// Frame temperature, °C.
    pub temp_c: Option<f64>,
    /// Frame time, seconds.
    pub time_s: Option<f64>,
    /// Star magnitude.
    pub mag: Option<f64>,
}

/// Which parameters of the noise model a set of effects estimates: `(level, anisotropy,
/// magnitude slope)`.
pub fn noise_flags(effects: &[Effect]) -> (bool, bool, bool) {
    let has = |e| effects.contains(&e);
    let aniso = has(Effect::AnisotropicNoise);
    let mag = has(Effect::NoiseVsMagnitude);
    (has(Effect::CentroidNoise) || aniso || mag, aniso, mag)
}

/// Number of noise parameters a set of effects estimates (0 for the trusted noise): the level
/// (or the two axes' levels) and the magnitude slope.
pub fn noise_dof(effects: &[Effect]) -> usize {
    let (level, aniso, mag) = noise_flags(effects);
    usize::from(level) + usize::from(aniso) + usize::from(mag)
}

impl Effect {
    /// Adds this effect's correction at pixel `x` with parameters `th`, `Σ B(x) θ`, to `c` and,
    /// when `jc` is given, its `∂/∂x` to `jc` (a linear effect but the sub-pixel phase: the
    /// `c(x)` of the module docs; the start of [`solve_observed`] takes no derivative); leaves
    /// the bases in `b` and returns their number. The engine's prediction and
    /// [`carried`](super::carried) both sum `c(x)` with it.
    #[allow(
        clippy::inline_always,
        reason = "the sums it adds to and the buffer it leaves the bases in; inlined into the \
                  prediction's Newton steps (a call costs a diagnosis 1.6 % of its instructions)"
    )]
    #[inline(always)]
    pub fn add_to(
        self,
        ctx: &Context,
        x: &Vec2,
        at: &At,
        th: &[f64],
        c: &mut Vec2,
        jc: Option<&mut nalgebra::Matrix2<f64>>,
        b: &mut [Vec2; 4],
    ) -> usize {
        let m = self.add_shift(ctx, x, at, th, c, b);
        if let Some(jc) = jc {
            let mut j = [nalgebra::Matrix2::zeros(); 4];
            self.basis_jacobian(ctx, x, at, &mut j);
            for k in 0..m {
                *jc += j[k] * th[k];
            }
        }
        m
    }

    /// [`Effect::add_to`] without `∂c/∂x`: the correction and the bases alone.
    pub fn add_shift(
        self,
        ctx: &Context,
        x: &Vec2,
        at: &At,
        th: &[f64],
        c: &mut Vec2,
        b: &mut [Vec2; 4],
    ) -> usize {
        let m = self.basis(ctx, x, at, b);
        for k in 0..m {
            *c += b[k] * th[k];
        }
        m
    }
}

/// Most Newton steps of [`solve_observed`] (it contracts by `|∂c/∂x|`, about 1e-3 for any
/// effect a diagnosis accepts, so three or four steps reach the tolerance).
const MAX_NEWTON: usize = 50;

/// The observed pixel `x` of the model `x - c(x) = g` (module docs; `g` the camera pixel with
/// the phase bias), by Newton's method from `g + c(g)` until a step is below `tol_px`;
/// `shift(x, jac)` gives `c(x)` and, when `jac` is set, `C = ∂c/∂x` (zero otherwise: it is not
/// wanted at the start `g`). Returns `x` and `(I - C(x))⁻¹`, with `shift` called last at that
/// `x`. The engine's prediction and [`Carried::to_observed`](super::carried::Carried::to_observed)
/// both solve it here; `what` names the solve in the error of no convergence. `shift` must be a
/// function of `x` and `jac` alone (any output it writes besides its value, as the engine's
/// columns of the Jacobian, the same for the same arguments): when the last step leaves `x`
/// unchanged to the bit (six solves in ten of a noise-only diagnosis) the call already made at
/// that `x` is the last one, and it is not repeated.
pub fn solve_observed(
    g: Vec2,
    tol_px: f64,
    what: &'static str,
    mut shift: impl FnMut(&Vec2, bool) -> (Vec2, nalgebra::Matrix2<f64>),
) -> Result<(Vec2, nalgebra::Matrix2<f64>), crate::Error> {
    // (made only when it happens: an eager error is a clone a step)
    let singular =
        || crate::Error::Degenerate("the effects fold the image (I - dc/dx is singular)");
    let mut x = g + shift(&g, false).0;
    for _ in 0..MAX_NEWTON {
        let (c, jc) = shift(&x, true);
        let a = nalgebra::Matrix2::identity() - jc;
        let inv = a.try_inverse().ok_or_else(singular)?;
        let step = inv * (x - c - g);
        let last = x;
        x -= step;
        if step.norm() <= tol_px {
            if x.x.to_bits() == last.x.to_bits() && x.y.to_bits() == last.y.to_bits() {
                return Ok((x, inv));
            }
            let (_, jc) = shift(&x, true);
            let inv = (nalgebra::Matrix2::identity() - jc)
                .try_inverse()
                .ok_or_else(singular)?;
            return Ok((x, inv));
        }
    }
    Err(crate::Error::NoConvergence {
        what,
        iterations: MAX_NEWTON,
    })
}

/// Derivative of the `pixel_phase_bias` correction with respect to the pixel it is evaluated
/// at (the diagonal of a diagonal 2 × 2 matrix), for parameters `th = [ax, ay, bx, by]`.
pub fn phase_gradient(px: &Vec2, th: &[f64]) -> Vec2 {
    if th.len() < 4 {
        return Vec2::zeros();
    }
    let fx = 2.0 * PI * (px.x - libm::floor(px.x));
    let fy = 2.0 * PI * (px.y - libm::floor(px.y));
    Vec2::new(
        2.0 * PI * (th[0] * math::cos(fx) + 2.0 * th[2] * math::cos(2.0 * fx)),
        2.0 * PI * (th[1] * math::cos(fy) + 2.0 * th[3] * math::cos(2.0 * fy)),
    )
}

/// The refracted (apparent) direction of `v` for refraction constant `a` (rad) and zenith `z`:
/// `v' ∝ v + a (ẑ / cos z - v)` (first order of `R = a tan z`), `None` below 5° altitude.
pub fn refract(v: &Vec3, a: f64, zenith: &Vec3) -> Option<Vec3> {
    let c = v.dot(zenith);
    if c < 0.087 {
        return None;
    }
    let w = v + (zenith / c - v) * a;
    Some(w / w.norm())
}

/// Zenith direction from the fitted latitude and sidereal time at `t0`, at time `dt` seconds
/// after `t0`.
pub fn fitted_zenith(lat: f64, lst0: f64, dt: f64) -> Vec3 {
    crate::radec_to_vec(lst0 + EARTH_RATE * dt, lat)
}

/// The power `m` of the next radial term `r^(2m)` above the radial terms the trusted model frees.
pub fn next_radial_power(camera: &Camera, free: &[Param]) -> u32 {
    let mut m = 0;
    for (p, k) in [(Param::K1, 1), (Param::K2, 2), (Param::K3, 3)] {
        if camera.has_param(p) && free.contains(&p) {
            m = k;
        }
    }
    m + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx() -> Context {
        Context {
            x0: 512.0,
            y0: 512.0,
            f: 2886.5,
            width: 1024.0,
            height: 1024.0,
            t_mean: 20.0,
            t_spread: 10.0,
            n_temp: 5,
            m_mean: 5.0,
            m_spread: 3.0,
            n_mag: 100,
            t0: 0.0,
            time_mean: 1000.0,
            time_spread: 3600.0,
            n_time: 5,
            n_frames: 5,
            aspect: 1.0,
            radial_power: 4,
            static_f: false,
            static_pp: true,
            static_k1: false,
            site: None,
        }
    }

    #[test]
    fn names_round_trip_and_counts_match_bases() {
        let c = ctx();
        for e in Effect::ALL {
            assert_eq!(Effect::from_name(e.name()), Some(e));
            let mut out = [Vec2::zeros(); 4];
            let at = At {
                temp_c: Some(25.0),
                time_s: Some(5000.0),
                mag: Some(6.0),
            };
            let n = e.basis(&c, &Vec2::new(700.3, 100.8), &at, &mut out);
            if e.kind() == Kind::Linear {
                assert_eq!(n, e.n_ls_params(&c), "{}", e.name());
                assert!(out[..n].iter().all(|b| b.norm() > 0.0), "{}", e.name());
            } else {
                assert_eq!(n, 0);
            }
        }
    }

    #[test]
    fn basis_jacobians_match_finite_differences() {
        for aspect in [1.0, 1.92] {
            let mut c = ctx();
            c.aspect = aspect;
            c.radial_power = 3;
            c.static_f = true;
            c.static_k1 = true;
            let at = At {
                temp_c: Some(-7.0),
                time_s: Some(9000.0),
                mag: Some(6.3),
            };
            for e in Effect::ALL {
                if e.kind() != Kind::Linear {
                    continue;
                }
                let px = Vec2::new(812.37, 140.61);
                let mut j = [nalgebra::Matrix2::zeros(); 4];
                let n = e.basis_jacobian(&c, &px, &at, &mut j);
                let mut b0 = [Vec2::zeros(); 4];
                assert_eq!(n, e.basis(&c, &px, &at, &mut b0), "{}", e.name());
                for axis in 0..2 {
                    let h = 1e-4;
                    let (mut a, mut b) = (px, px);
                    a[axis] += h;
                    b[axis] -= h;
                    let (mut ba, mut bb) = ([Vec2::zeros(); 4], [Vec2::zeros(); 4]);
                    e.basis(&c, &a, &at, &mut ba);
                    e.basis(&c, &b, &at, &mut bb);
                    for k in 0..n {
                        let fd = (ba[k] - bb[k]) / (2.0 * h);
                        let an = j[k].column(axis).into_owned();
                        assert!(
                            (fd - an).norm() <= 1e-6 * an.norm().max(fd.norm()) + 1e-9,
                            "{} column {k} axis {axis} aspect {aspect}: {fd} vs {an}",
                            e.name()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn decentering_is_prism_plus_twice_tilt() {
        // p2's field equals s1's plus 2 f tau_x's: the three quadratic effects share a space,
        // which is why they are told apart by fit, not by construction
        let c = ctx();
        let px = Vec2::new(900.0, 300.0);
        let mut a = [Vec2::zeros(); 4];
        let mut b = [Vec2::zeros(); 4];
        let mut t = [Vec2::zeros(); 4];
        Effect::Decentering.basis(&c, &px, &At::default(), &mut a);
        Effect::ThinPrism.basis(&c, &px, &At::default(), &mut b);
        Effect::DetectorTilt.basis(&c, &px, &At::default(), &mut t);
        approx::assert_relative_eq!(a[0], b[0] + t[0] * (2.0 * c.f), max_relative = 1e-12);
    }

    #[test]
    fn a_tilt_is_a_rotation_plus_a_principal_point_shift() {
        // why the tilt is no candidate with x0 or y0 free: on the pinhole a small rotation about
        // the camera's x (y) axis moves every pixel by what it moves the principal point plus
        // tau_y's (tau_x's) column
        let c = ctx();
        let cam = crate::Camera::new(c.width, c.height, c.f, c.x0, c.y0, crate::Model::Pinhole);
        let h = 1e-6;
        let moved = |px: &Vec2, axis: nalgebra::Unit<Vec3>| {
            let s = cam.pixel_to_vector(px).unwrap();
            let turned = |a: f64| {
                let r = nalgebra::Rotation3::from_axis_angle(&axis, a);
                cam.vector_to_pixel(&(r * s)).unwrap()
            };
            (turned(h) - turned(-h)) / (2.0 * h)
        };
        let centre = Vec2::new(c.x0, c.y0);
        for px in [
            Vec2::new(900.0, 300.0),
            Vec2::new(100.0, 850.0),
            Vec2::new(512.0, 40.0),
        ] {
            let mut tilt = [Vec2::zeros(); 4];
            Effect::DetectorTilt.basis(&c, &px, &At::default(), &mut tilt);
            for (axis, column) in [(Vec3::x_axis(), tilt[1]), (Vec3::y_axis(), tilt[0])] {
                let field = moved(&px, axis) - moved(&centre, axis);
                let off = (field - column).norm().min((field + column).norm());
                // px per radian; the columns are tens of them here, the rotation's f
                assert!(off <= 1e-6 * c.f, "{px}: {field} vs {column}");
                assert!(column.norm() > 1.0 || px.x == c.x0, "{px}: {column}");
            }
        }
        let free = |ps: &[Param]| Effect::DetectorTilt.not_applicable(&c, 5, ps);
        assert!(free(&[Param::F, Param::X0]).is_some());
        assert!(free(&[Param::Y0, Param::K1]).is_some());
        assert_eq!(free(&[Param::F, Param::K1, Param::K2]), None);
    }

    #[test]
    fn refraction_lifts_toward_the_zenith_by_a_tan_z() {
        let z = Vec3::new(0.0, 0.0, 1.0);
        let zen = math::deg2rad(40.0);
        let v = Vec3::new(math::sin(zen), 0.0, math::cos(zen));
        let a = 58.3 / crate::ARCSEC_PER_RAD;
        let w = refract(&v, a, &z).unwrap();
        let lift = crate::angle_between(&v, &w);
        approx::assert_relative_eq!(lift, a * math::tan(zen), max_relative = 1e-4);
        assert!(w.dot(&z) > v.dot(&z));
        assert!(refract(&Vec3::new(1.0, 0.0, 0.0), a, &z).is_none());
    }

    #[test]
    fn site_zenith_turns_at_the_sidereal_rate() {
        let s = Site {
            lat: math::deg2rad(40.0),
            lon: 0.0,
        };
        let a = s.zenith(0.0);
        let b = s.zenith(3600.0);
        let (ra_a, dec_a) = crate::vec_to_radec(&a);
        let (ra_b, _) = crate::vec_to_radec(&b);
        approx::assert_relative_eq!(dec_a, s.lat, epsilon = 1e-12);
        // GMST at J2000.0 is 280.46 deg
        approx::assert_relative_eq!(
            math::rad2deg(ra_a).rem_euclid(360.0),
            280.460_618_37,
            epsilon = 1e-9
        );
        approx::assert_relative_eq!(ra_b - ra_a, EARTH_RATE * 3600.0, epsilon = 1e-7);
    }

    /// [`solve_observed`] as it was before it learned to stop at a zero step: the last call
    /// of `shift` always made at the returned `x`.
    fn solve_observed_always_calling(
        g: Vec2,
        tol_px: f64,
        mut shift: impl FnMut(&Vec2, bool) -> (Vec2, nalgebra::Matrix2<f64>),
    ) -> Option<(Vec2, nalgebra::Matrix2<f64>)> {
        let mut x = g + shift(&g, false).0;
        for _ in 0..MAX_NEWTON {
            let (c, jc) = shift(&x, true);
            let step = (nalgebra::Matrix2::identity() - jc).try_inverse()? * (x - c - g);
            x -= step;
            if step.norm() <= tol_px {
                let (_, jc) = shift(&x, true);
                return Some((x, (nalgebra::Matrix2::identity() - jc).try_inverse()?));
            }
        }
        None
    }

    #[test]
    fn a_solve_that_stops_at_a_zero_step_is_the_solve_that_calls_again() {
        // every linear effect, at sizes from rounding to a tenth of a pixel, over the detector:
        // the same pixel, inverse and last columns of the Jacobian to the bit, and both ends of
        // the solve (a zero last step and not) taken
        let c = ctx();
        let mut rng = crate::sim::Rng::new(17);
        let at = At {
            temp_c: Some(31.0),
            time_s: Some(4000.0),
            mag: Some(4.2),
        };
        let (mut zero, mut moved) = (0, 0);
        for e in Effect::ALL.into_iter().filter(|e| e.kind() == Kind::Linear) {
            for _ in 0..400 {
                // each column a correction of `size` pixels at the detector's corner
                let size = 10f64.powf(rng.uniform() * 9.0 - 10.0);
                let mut b = [Vec2::zeros(); 4];
                e.basis(&c, &Vec2::new(1024.0, 1024.0), &at, &mut b);
                let th: [f64; 4] = core::array::from_fn(|k| {
                    size * (2.0 * rng.uniform() - 1.0) / b[k].norm().max(1e-300)
                });
                let g = Vec2::new(1024.0 * rng.uniform(), 1024.0 * rng.uniform());
                let calls = core::cell::Cell::new(0);
                let mut last = [Vec2::zeros(); 4];
                let shift = |x: &Vec2, jac: bool, last: &mut [Vec2; 4]| {
                    calls.set(calls.get() + 1);
                    let (mut cx, mut jc) = (Vec2::zeros(), nalgebra::Matrix2::zeros());
                    e.add_to(&c, x, &at, &th, &mut cx, jac.then_some(&mut jc), last);
                    (cx, jc)
                };
                let got = solve_observed(g, 1e-10, "test", |x, j| shift(x, j, &mut last));
                let (n_got, last_got) = (calls.replace(0), last);
                let want = solve_observed_always_calling(g, 1e-10, |x, j| shift(x, j, &mut last));
                let (Ok(got), Some(want)) = (got, want) else {
                    panic!("{}: a solve failed", e.name());
                };
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<std::vec::Vec<_>>();
                assert_eq!(
                    bits(got.0.as_slice()),
                    bits(want.0.as_slice()),
                    "{}",
                    e.name()
                );
                assert_eq!(
                    bits(got.1.as_slice()),
                    bits(want.1.as_slice()),
                    "{}",
                    e.name()
                );
                assert_eq!(last_got, last, "{}: the bases of the last call", e.name());
                if n_got < calls.get() {
                    zero += 1;
                } else {
                    moved += 1;
                }
            }
        }
        assert!(
            zero > 100 && moved > 100,
            "zero last steps {zero}, others {moved}"
        );
    }
}
