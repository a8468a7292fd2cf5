//! Camera models: the pinhole projection and the lens-distortion models that sit on it.
//!
//! A [`Camera`] maps a pixel to a body-frame unit vector and back, following the conventions
//! of the [crate docs](crate#conventions):
//!
//! ```text
//! d = (x - x0, y - y0)            observed offset from the principal point, pixels
//! e = undistort(d)                ideal (pinhole) offset, per distortion model
//! S ∝ (-e_x / fx, -e_y / fy, 1)   body unit vector (seed 001 eq. 2 and 6)
//! ```
//!
//! and in the other direction `e = (-fx X/Z, -fy Y/Z)`, `d = distort(e)`, `pixel = (x0, y0) + d`.
//!
//! Models ([`Model`]):
//! - [`Model::Pinhole`]: `e = d`.
//! - [`Model::Radial3`]: seed 001 eq. 3-6, written on the observed offsets ([`radial3`]).
//! - [`Model::Brown`]: the conventional polynomial of seed 000 eq. 1-7, written on the ideal
//!   offsets ([`brown`]).
//! - [`Model::AngleThermal`]: the angle-temperature model of seed 000 eq. 8-13 ([`angle`]),
//!   which maps the emergent angle `β = atan(ρ / f)` to the field angle `α` at the camera's
//!   [`Camera::temp_c`]; it does not go through an ideal offset.
//!
//! Each model has one closed-form direction; the other is solved by Newton's method, and its
//! Jacobians follow from the implicit-function theorem. Every projection comes with analytic
//! Jacobians with respect to the pixel (or vector) and to all [`Param`]s, checked against finite
//! differences in the tests.
//!
//! Non-square pixels: `fy` is a separate parameter when [`Camera::square_pixels`] is false;
//! otherwise `fy = fx = f` and derivatives with respect to `f` include both. A lens distorts in
//! field angle, not in pixels: with `fy ≠ fx` the pixel offset's radius is elliptical in field
//! angle, so the lens models ([`Model::Radial3`], [`Model::Brown`]) work on the
//! angle-proportional offset `d' = (dx, dy fx/fy)` (x-pixel units) and scale the y component back,
//! `e = (e'x, e'y fy/fx)` ([`Camera::undistort_offset_scaled`]); their coefficients are those of a
//! square-pixel lens of focal length `fx`. With square pixels the scaling is skipped, so results
//! are bit for bit those of the plain model.

pub mod angle;
pub mod brown;
mod pinhole;
pub mod radial3;

use crate::{math, Error, Vec2, Vec3};
use nalgebra::{Matrix2, Matrix2x3, Matrix3x2, SMatrix};

/// Number of camera parameters in a [`Camera`]'s parameter vector.
pub const N_PARAMS: usize = 18;

/// Camera parameters, in the order of [`Camera::params`]. Names are those of the camera file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(usize)]
pub enum Param {
    /// Focal length in pixels (`fx`; also `fy` for square pixels). `f_px`.
    F = 0,
    /// Principal point x, pixels. `x0_px`.
    X0 = 1,
    /// Principal point y, pixels. `y0_px`.
    Y0 = 2,
    /// Focal length along y in pixels, for non-square pixels. `fy_px`.
    Fy = 3,
    /// Radial `k1` (px⁻²).
    K1 = 4,
    /// Radial `k2` (px⁻⁴).
    K2 = 5,
    /// Radial `k3` (px⁻⁶).
    K3 = 6,
    /// Decentering `p1` (px⁻¹).
    P1 = 7,
    /// Decentering `p2` (px⁻¹).
    P2 = 8,
    /// Thin prism `s1` (px⁻¹).
    S1 = 9,
    /// Thin prism `s2` (px⁻¹).
    S2 = 10,
    /// Angle model `a1` (rad⁻²), seed 000 eq. 11.
    A1 = 11,
    /// Angle model `a2` (rad⁻¹).
    A2 = 12,
    /// Angle model `a3` (1).
    A3 = 13,
    /// Angle model `a4` (rad °C⁻³).
    A4 = 14,
    /// Angle model `a5` (rad °C⁻²).
    A5 = 15,
    /// Angle model `a6` (rad °C⁻¹).
    A6 = 16,
    /// Angle model `a7` (rad).
    A7 = 17,
}

impl Param {
    /// All parameters in vector order.
    pub const ALL: [Param; N_PARAMS] = [
        Param::F,
        Param::X0,
        Param::Y0,
        Param::Fy,
        Param::K1,
        Param::K2,
        Param::K3,
        Param::P1,
        Param::P2,
        Param::S1,
        Param::S2,
        Param::A1,
        Param::A2,
        Param::A3,
        Param::A4,
        Param::A5,
        Param::A6,
        Param::A7,
    ];

    /// The seven coefficients of the angle model, in order.
    pub const ANGLE: [Param; 7] = [
        Param::A1,
        Param::A2,
        Param::A3,
        Param::A4,
        Param::A5,
        Param::A6,
        Param::A7,
    ];

    /// Index in the parameter vector.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Name as used in the camera file and the JSON output.
    pub const fn name(self) -> &'static str {
        match self {
            Param::F => "f_px",
            Param::X0 => "x0_px",
            Param::Y0 => "y0_px",
            Param::Fy => "fy_px",
            Param::K1 => "k1",
            Param::K2 => "k2",
            Param::K3 => "k3",
            Param::P1 => "p1",
            Param::P2 => "p2",
            Param::S1 => "s1",
            Param::S2 => "s2",
            Param::A1 => "a1",
            Param::A2 => "a2",
            Param::A3 => "a3",
            Param::A4 => "a4",
            Param::A5 => "a5",
            Param::A6 => "a6",
            Param::A7 => "a7",
        }
    }

    /// Parameter of a name (as in [`Param::name`]).
    pub fn from_name(name: &str) -> Option<Param> {
        Param::ALL.iter().copied().find(|p| p.name() == name)
    }
}

/// Lens-distortion model of a [`Camera`].
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Model {
    /// No distortion.
    Pinhole,
    /// Seed 001 radial model with `k1 k2 k3` on observed coordinates.
    Radial3,
    /// Seed 000 conventional polynomial: `k1 k2 k3 p1 p2 s1 s2` on ideal coordinates.
    Brown,
    /// Seed 000 angle-temperature model `a1..a7` (eq. 8-13), see [`angle`].
    AngleThermal,
}

impl Model {
    /// All models.
    pub const ALL: [Model; 4] = [
        Model::Pinhole,
        Model::Radial3,
        Model::Brown,
        Model::AngleThermal,
    ];

    /// Name as in the camera file and `--model`.
    pub const fn name(self) -> &'static str {
        match self {
            Model::Pinhole => "pinhole",
            Model::Radial3 => "radial3",
            Model::Brown => "brown",
            Model::AngleThermal => "angle_thermal",
        }
    }

    /// Model of a name.
    pub fn from_name(name: &str) -> Option<Model> {
        Model::ALL.iter().copied().find(|m| m.name() == name)
    }

    /// Whether the model uses distortion parameter `p` (the pinhole parameters `f x0 y0 fy`
    /// are used by all models).
    pub const fn uses(self, p: Param) -> bool {
        match p {
            Param::F | Param::X0 | Param::Y0 | Param::Fy => true,
            Param::K1 | Param::K2 | Param::K3 => matches!(self, Model::Radial3 | Model::Brown),
            Param::P1 | Param::P2 | Param::S1 | Param::S2 => matches!(self, Model::Brown),
            Param::A1 | Param::A2 | Param::A3 | Param::A4 | Param::A5 | Param::A6 | Param::A7 => {
                matches!(self, Model::AngleThermal)
            }
        }
    }
}

/// A star-sensor camera: detector size, pinhole parameters and a distortion model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Detector width, pixels.
    pub width: f64,
    /// Detector height, pixels.
    pub height: f64,
    /// Distortion model.
    pub model: Model,
    /// Parameter vector, indexed by [`Param`]. Entries the model does not use are ignored.
    pub params: [f64; N_PARAMS],
    /// Square pixels: `fy` is tied to `f` and `params[Param::Fy]` is ignored.
    pub square_pixels: bool,
    /// Operating temperature, °C, for temperature-dependent models ([`Model::AngleThermal`]);
    /// the other models ignore it.
    pub temp_c: f64,
}

/// The derivatives of [`Camera::pixel_to_vector`] in factored form, from which any column of
/// `∂S/∂params` is a few operations ([`VectorPartials::column`]): a fit that frees six of the
/// eighteen parameters builds six columns instead of eighteen. [`Camera::pixel_to_vector_jac`]
/// assembles the full matrix from it.
///
/// Every model's coefficients (`k1..s2` of the lens models, `a1..a7` of the angle model) act
/// through a 2-vector: the ideal offset `e` for the lens models, `(α, 0)` for the angle model, so
/// `∂S/∂c = G H` with `G = ∂S/∂e` (3x2) and `H = ∂e/∂c` (2x7).
#[derive(Debug, Clone, Copy)]
pub struct VectorPartials {
    /// Body unit vector.
    pub s: Vec3,
    /// `∂S/∂(x, y)`.
    pub ds_dpx: Matrix3x2<f64>,
    /// `∂S/∂fx` and `∂S/∂fy`.
    dfx: Vec3,
    dfy: Vec3,
    square: bool,
    g: Matrix3x2<f64>,
    h: SMatrix<f64, 2, 7>,
    /// Index of the first of the seven coefficients ([`Param::K1`] or [`Param::A1`]);
    /// [`N_PARAMS`] for a model without them.
    coeff0: usize,
}

impl VectorPartials {
    /// `∂S/∂p`.
    #[inline]
    pub fn column(&self, p: Param) -> Vec3 {
        match p {
            Param::F if self.square => self.dfx + self.dfy,
            Param::F => self.dfx,
            Param::Fy if self.square => Vec3::zeros(),
            Param::Fy => self.dfy,
            Param::X0 => -self.ds_dpx.column(0),
            Param::Y0 => -self.ds_dpx.column(1),
            _ => match p.index().checked_sub(self.coeff0) {
                Some(k) if k < 7 => {
                    self.g.column(0) * self.h[(0, k)] + self.g.column(1) * self.h[(1, k)]
                }
                _ => Vec3::zeros(),
            },
        }
    }
}

/// Jacobians of [`Camera::pixel_to_vector_jac`].
#[derive(Debug, Clone, Copy)]
pub struct VectorJacobian {
    /// Body unit vector.
    pub s: Vec3,
    /// `∂S/∂(x, y)`.
    pub ds_dpx: Matrix3x2<f64>,
    /// `∂S/∂params` (columns indexed by [`Param`]).
    pub ds_dp: SMatrix<f64, 3, N_PARAMS>,
}

/// Jacobians of [`Camera::vector_to_pixel_jac`].
#[derive(Debug, Clone, Copy)]
pub struct PixelJacobian {
    /// Pixel position.
    pub px: Vec2,
    /// `∂(x, y)/∂S` (for a general, not necessarily unit, direction `S`).
    pub dpx_ds: Matrix2x3<f64>,
    /// `∂(x, y)/∂params` (columns indexed by [`Param`]).
    pub dpx_dp: SMatrix<f64, 2, N_PARAMS>,
}

impl PixelJacobian {
    /// All zeros (a buffer to write into).
    pub const ZERO: PixelJacobian = PixelJacobian {
        px: Vec2::new(0.0, 0.0),
        dpx_ds: Matrix2x3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        dpx_dp: SMatrix::from_array_storage(nalgebra::ArrayStorage([[0.0; 2]; N_PARAMS])),
    };
}

impl Camera {
    /// A square-pixel camera with no distortion coefficients set.
    pub fn new(width: f64, height: f64, f: f64, x0: f64, y0: f64, model: Model) -> Self {
        let mut params = [0.0; N_PARAMS];
        params[Param::F.index()] = f;
        params[Param::X0.index()] = x0;
        params[Param::Y0.index()] = y0;
        params[Param::Fy.index()] = f;
        // the angle model starts as the pinhole (α = β)
        params[Param::A3.index()] = 1.0;
        Self {
            width,
            height,
            model,
            params,
            square_pixels: true,
            temp_c: 0.0,
        }
    }

    /// The same camera at operating temperature `t_c` (°C).
    #[must_use]
    pub fn at_temperature(mut self, t_c: f64) -> Self {
        self.temp_c = t_c;
        self
    }

    fn angle_a(&self) -> [f64; 7] {
        core::array::from_fn(|k| self.params[Param::A1.index() + k])
    }

    /// Value of a parameter (`fy` reads as `f` for square pixels).
    pub fn get(&self, p: Param) -> f64 {
        if p == Param::Fy && self.square_pixels {
            self.params[Param::F.index()]
        } else {
            self.params[p.index()]
        }
    }

    /// Sets a parameter.
    pub fn set(&mut self, p: Param, value: f64) {
        self.params[p.index()] = value;
    }

    /// Builder form of [`Camera::set`].
    #[must_use]
    pub fn with(mut self, p: Param, value: f64) -> Self {
        self.set(p, value);
        self
    }

    /// Focal length along x, pixels.
    pub fn fx(&self) -> f64 {
        self.params[Param::F.index()]
    }

    /// Focal length along y, pixels.
    pub fn fy(&self) -> f64 {
        self.get(Param::Fy)
    }

    /// Principal point.
    pub fn principal_point(&self) -> Vec2 {
        Vec2::new(
            self.params[Param::X0.index()],
            self.params[Param::Y0.index()],
        )
    }

    /// Whether parameter `p` is a free quantity of this camera (used by the model, and `fy`
    /// only for non-square pixels).
    pub fn has_param(&self, p: Param) -> bool {
        self.model.uses(p) && !(p == Param::Fy && self.square_pixels)
    }

    /// Whether a pixel lies on the detector.
    pub fn in_image(&self, px: &Vec2) -> bool {
        px.x >= 0.0 && px.y >= 0.0 && px.x < self.width && px.y < self.height
    }

    /// Checks that the parameters are finite and the focal lengths and detector size positive.
    pub fn validate(&self) -> Result<(), Error> {
        for p in Param::ALL {
            if self.has_param(p) && !self.params[p.index()].is_finite() {
                return Err(Error::InvalidParameter {
                    name: p.name(),
                    reason: "must be finite",
                });
            }
        }
        if !(self.fx() > 0.0) {
            return Err(Error::InvalidParameter {
                name: "f_px",
                reason: "must be positive",
            });
        }
        if !(self.fy() > 0.0) {
            return Err(Error::InvalidParameter {
                name: "fy_px",
                reason: "must be positive",
            });
        }
        if !(self.width > 0.0 && self.width.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "width",
                reason: "must be positive",
            });
        }
        if !(self.height > 0.0 && self.height.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "height",
                reason: "must be positive",
            });
        }
        Ok(())
    }

    fn radial_k(&self) -> [f64; 3] {
        [self.params[4], self.params[5], self.params[6]]
    }

    fn brown_c(&self) -> brown::Coeffs {
        [
            self.params[4],
            self.params[5],
            self.params[6],
            self.params[7],
            self.params[8],
            self.params[9],
            self.params[10],
        ]
    }

    /// Ideal offset from an observed offset, with `∂e/∂d` and `∂e/∂(k1..s2)` (7 columns).
    /// The angle model has no ideal offset: it is treated as the pinhole here (see
    /// [`Camera::pixel_to_vector`]).
    #[allow(
        clippy::inline_always,
        reason = "in the calibration's per-star loop the call and its 2x7 return copy cost about a tenth of the calibration (scripts/icount)"
    )]
    #[inline(always)]
    pub fn undistort_offset(
        &self,
        d: Vec2,
    ) -> Result<(Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>), Error> {
        match self.model {
            Model::Pinhole | Model::AngleThermal => Ok((d, Matrix2::identity(), SMatrix::zeros())),
            Model::Radial3 => {
                let k = self.radial_k();
                radial3::check_fold(&d, &k)?;
                let (e, de_dd, de_dk) = radial3::undistort(d, &k);
                let mut dc = SMatrix::<f64, 2, 7>::zeros();
                dc.fixed_view_mut::<2, 3>(0, 0).copy_from(&de_dk);
                Ok((e, de_dd, dc))
            }
            Model::Brown => {
                let c = self.brown_c();
                let e = brown::undistort(d, &c)?;
                let (_, j, dc) = brown::distort(e, &c);
                let ji = j
                    .try_inverse()
                    .ok_or(Error::Degenerate("distortion Jacobian is singular"))?;
                Ok((e, ji, -(ji * dc)))
            }
        }
    }

    /// The ratio `q = fx/fy` of angle-proportional to raw y offsets, when the lens model needs
    /// it (non-square pixels and a lens model with distortion).
    fn aspect(&self) -> Option<f64> {
        (!self.square_pixels && matches!(self.model, Model::Radial3 | Model::Brown))
            .then(|| self.fx() / self.fy())
    }

    /// [`Camera::undistort_offset`] on the angle-proportional offset (non-square pixels, see the
    /// module docs), with `∂e/∂q` (`q = fx/fy`; zero for square pixels).
    #[allow(
        clippy::inline_always,
        clippy::type_complexity,
        reason = "the per-star loop of the calibration (as undistort_offset); the tuple is (offset, Jacobian, d/dq)"
    )]
    #[inline(always)]
    pub fn undistort_offset_scaled(
        &self,
        d: Vec2,
    ) -> Result<(Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>, Vec2), Error> {
        self.in_angle_units(d, |x| self.undistort_offset(x))
    }

    /// [`Camera::distort_offset`] on the angle-proportional ideal offset (non-square pixels, see
    /// the module docs), with `∂d/∂q` (`q = fx/fy`; zero for square pixels).
    #[allow(
        clippy::type_complexity,
        reason = "the tuple is (offset, Jacobian, d/dq), as undistort_offset_scaled returns"
    )]
    pub fn distort_offset_scaled(
        &self,
        e: Vec2,
    ) -> Result<(Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>, Vec2), Error> {
        self.in_angle_units(e, |x| self.distort_offset(x))
    }

    /// An offset map `w = M(v)` with its Jacobians (`∂w/∂v`, `∂w/∂(k1..s2)`) applied in
    /// angle-proportional units, `w = S⁻¹ M(S v)`, `S = diag(1, q)`: `∂w/∂v = S⁻¹ J S`,
    /// `∂w/∂c = S⁻¹ C`, `∂w/∂q = S⁻¹ J (0, v_y) - (0, w'_y/q²)`. Without a `q` (square pixels)
    /// the map itself, with `∂w/∂q = 0`.
    #[allow(
        clippy::inline_always,
        clippy::type_complexity,
        reason = "the calibration's per-star loop (as undistort_offset); the tuple is the map's value and Jacobians"
    )]
    #[inline(always)]
    fn in_angle_units(
        &self,
        v: Vec2,
        map: impl Fn(Vec2) -> Result<(Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>), Error>,
    ) -> Result<(Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>, Vec2), Error> {
        let Some(q) = self.aspect() else {
            let (w, j, c) = map(v)?;
            return Ok((w, j, c, Vec2::zeros()));
        };
        let (wp, j, c) = map(Vec2::new(v.x, q * v.y))?;
        let w = Vec2::new(wp.x, wp.y / q);
        let dw_dv = Matrix2::new(j[(0, 0)], q * j[(0, 1)], j[(1, 0)] / q, j[(1, 1)]);
        let mut dw_dc = c;
        for k in 0..7 {
            dw_dc[(1, k)] /= q;
        }
        let jv = j.column(1) * v.y;
        let dw_dq = Vec2::new(jv.x, jv.y / q - wp.y / (q * q));
        Ok((w, dw_dv, dw_dc, dw_dq))
    }

    /// Observed offset from an ideal offset, with `∂d/∂e` and `∂d/∂(k1..s2)` (7 columns).
    pub fn distort_offset(
        &self,
        e: Vec2,
    ) -> Result<(Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>), Error> {
        match self.model {
            Model::Pinhole | Model::AngleThermal => Ok((e, Matrix2::identity(), SMatrix::zeros())),
            Model::Radial3 => {
                let k = self.radial_k();
                let d = radial3::distort(e, &k)?;
                let (_, de_dd, de_dk) = radial3::undistort(d, &k);
                let ji = de_dd
                    .try_inverse()
                    .ok_or(Error::Degenerate("distortion Jacobian is singular"))?;
                let mut dc = SMatrix::<f64, 2, 7>::zeros();
                dc.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-(ji * de_dk)));
                Ok((d, ji, dc))
            }
            Model::Brown => Ok(brown::distort(e, &self.brown_c())),
        }
    }

    /// Body unit vector of a pixel.
    pub fn pixel_to_vector(&self, px: &Vec2) -> Result<Vec3, Error> {
        if !px.x.is_finite() || !px.y.is_finite() {
            return Err(Error::NonFinite("pixel"));
        }
        if self.model == Model::AngleThermal {
            return Ok(self.angle_pixel_to_vector(px, false).s);
        }
        let d = px - self.principal_point();
        // angle-proportional offsets for non-square pixels (module docs)
        let q = self.aspect();
        let d = q.map_or(d, |q| Vec2::new(d.x, q * d.y));
        let e = match self.model {
            Model::Radial3 => {
                let k = self.radial_k();
                radial3::check_fold(&d, &k)?;
                radial3::undistort(d, &k).0
            }
            Model::Brown => brown::undistort(d, &self.brown_c())?,
            _ => d,
        };
        let e = q.map_or(e, |q| Vec2::new(e.x, e.y / q));
        let w = Vec3::new(-e.x / self.fx(), -e.y / self.fy(), 1.0);
        Ok(w / w.norm())
    }

    /// Body unit vector of a pixel with its Jacobians.
    pub fn pixel_to_vector_jac(&self, px: &Vec2) -> Result<VectorJacobian, Error> {
        let p = self.pixel_to_vector_partials(px)?;
        let mut ds_dp = SMatrix::<f64, 3, N_PARAMS>::zeros();
        for q in Param::ALL {
            ds_dp.set_column(q.index(), &p.column(q));
        }
        Ok(VectorJacobian {
            s: p.s,
            ds_dpx: p.ds_dpx,
            ds_dp,
        })
    }

    /// Body unit vector of a pixel with its derivatives in factored form (the Jacobians of
    /// [`Camera::pixel_to_vector_jac`], a column at a time).
    #[allow(
        clippy::inline_always,
        reason = "the calibration's per-star loop, as undistort_offset"
    )]
    #[inline(always)]
    pub fn pixel_to_vector_partials(&self, px: &Vec2) -> Result<VectorPartials, Error> {
        if !px.x.is_finite() || !px.y.is_finite() {
            return Err(Error::NonFinite("pixel"));
        }
        if self.model == Model::AngleThermal {
            return Ok(self.angle_pixel_to_vector(px, true));
        }
        self.pinhole_pixel_to_vector(px)
    }

    /// Pixel of a body direction (need not be unit length).
    pub fn vector_to_pixel(&self, s: &Vec3) -> Result<Vec2, Error> {
        check_direction(s)?;
        if self.model == Model::AngleThermal {
            let mut out = PixelJacobian::ZERO;
            self.angle_vector_to_pixel(s, false, &mut out)?;
            return Ok(out.px);
        }
        // the pixel alone: no Jacobian buffer to clear (twice) for each star
        self.pinhole_pixel(s)
    }

    /// Pixel of a body direction with its Jacobians.
    pub fn vector_to_pixel_jac(&self, s: &Vec3) -> Result<PixelJacobian, Error> {
        let mut out = PixelJacobian::ZERO;
        self.vector_to_pixel_impl(s, &mut out)?;
        Ok(out)
    }

    /// [`Camera::vector_to_pixel_jac`] into `out` (all of it written on success): a loop over
    /// many stars keeps one `out` instead of moving the 44 numbers of each result.
    pub fn vector_to_pixel_jac_into(&self, s: &Vec3, out: &mut PixelJacobian) -> Result<(), Error> {
        self.vector_to_pixel_impl(s, out)
    }

    fn vector_to_pixel_impl(&self, s: &Vec3, out: &mut PixelJacobian) -> Result<(), Error> {
        check_direction(s)?;
        if self.model == Model::AngleThermal {
            return self.angle_vector_to_pixel(s, true, out);
        }
        self.pinhole_vector_to_pixel(s, out)
    }

    /// Half-angle of the field of view along the detector diagonal, radians (pinhole estimate).
    pub fn half_diagonal_fov(&self) -> f64 {
        let hx = 0.5 * self.width / self.fx();
        let hy = 0.5 * self.height / self.fy();
        math::atan(math::sqrt(hx * hx + hy * hy))
    }
}

/// The checks of a body direction before its pixel: finite, and in front of the image plane
/// (`1e-6` of its length keeps the ideal offset finite).
#[inline]
fn check_direction(s: &Vec3) -> Result<(), Error> {
    if !s.x.is_finite() || !s.y.is_finite() || !s.z.is_finite() {
        return Err(Error::NonFinite("direction"));
    }
    if s.z <= 1e-6 * s.norm() {
        return Err(Error::BehindCamera);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn zy3(model: Model) -> Camera {
        let mut c = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, model);
        c.set(Param::K1, 3e-8);
        c.set(Param::K2, 1e-13);
        c.set(Param::K3, 1e-20);
        if model == Model::Brown {
            c.set(Param::P1, 2e-7);
            c.set(Param::P2, -3e-7);
            c.set(Param::S1, 1e-7);
            c.set(Param::S2, -2e-7);
        }
        c
    }

    #[test]
    fn pinhole_follows_eq2() {
        let c = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Pinhole);
        let px = Vec2::new(100.0, 800.0);
        let s = c.pixel_to_vector(&px).unwrap_or_else(|_| Vec3::zeros());
        let n = ((px.x - 512.0f64).powi(2) + (px.y - 512.0f64).powi(2) + 2886.5f64.powi(2)).sqrt();
        assert_relative_eq!(
            s,
            Vec3::new((512.0 - px.x) / n, (512.0 - px.y) / n, 2886.5 / n),
            epsilon = 1e-15
        );
        // x_u = x0 - f X/Z
        assert_relative_eq!(512.0 - 2886.5 * s.x / s.z, px.x, epsilon = 1e-9);
    }

    #[test]
    fn behind_camera_and_nan_are_errors() {
        let c = zy3(Model::Radial3);
        assert_eq!(
            c.vector_to_pixel(&Vec3::new(0.0, 0.0, -1.0)),
            Err(Error::BehindCamera)
        );
        assert!(matches!(
            c.pixel_to_vector(&Vec2::new(f64::NAN, 1.0)),
            Err(Error::NonFinite(_))
        ));
    }

    fn random_camera(model: Model, k: [f64; 7], fy_scale: f64, pp: (f64, f64)) -> Camera {
        let mut c = Camera::new(1024.0, 1024.0, 2886.5, 512.0 + pp.0, 512.0 + pp.1, model);
        for (i, v) in k.iter().enumerate() {
            c.params[4 + i] = *v;
        }
        // angle model: a pinhole plus a few per cent of cubic/quadratic terms and thermal terms
        // scaled from the same random draws (k in ~1e-8 → a in ~1e-2)
        c.params[Param::A1.index()] = k[0] * 2e6;
        c.params[Param::A2.index()] = k[3] * 2e4;
        c.params[Param::A3.index()] = 1.0 + k[4] * 1e4;
        c.params[Param::A4.index()] = k[5] * 1e-3;
        c.params[Param::A5.index()] = k[6] * 1e-2;
        c.params[Param::A6.index()] = k[1] * 1e7;
        c.params[Param::A7.index()] = k[2] * 1e14;
        c.temp_c = -23.0;
        if fy_scale != 1.0 {
            c.square_pixels = false;
            c.set(Param::Fy, 2886.5 * fy_scale);
        }
        c
    }

    fn coeffs() -> impl Strategy<Value = [f64; 7]> {
        (
            -5e-8..5e-8f64,
            -2e-13..2e-13f64,
            -1e-19..1e-19f64,
            -5e-7..5e-7f64,
            -5e-7..5e-7f64,
            -5e-7..5e-7f64,
            -5e-7..5e-7f64,
        )
            .prop_map(|(a, b, c, d, e, f, g)| [a, b, c, d, e, f, g])
    }

    proptest! {
        #[test]
        fn round_trip_whole_field(
            k in coeffs(),
            fys in prop_oneof![Just(1.0), 0.98..1.02f64],
            ppx in -20.0..20.0f64, ppy in -20.0..20.0f64,
            x in 0.0..1024.0f64, y in 0.0..1024.0f64,
            mi in 0usize..4,
        ) {
            let model = Model::ALL[mi];
            let cam = random_camera(model, k, fys, (ppx, ppy));
            let px = Vec2::new(x, y);
            let s = cam.pixel_to_vector(&px).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            prop_assert!((s.norm() - 1.0).abs() < 1e-15);
            let back = cam.vector_to_pixel(&s).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            prop_assert!((back - px).norm() < 1e-9, "{:?} -> {:?}", px, back);
            // and the other way round: vector -> pixel -> vector
            let s2 = cam.pixel_to_vector(&back).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            prop_assert!(crate::angle_between(&s, &s2) * cam.fx() < 1e-9);
        }

        #[test]
        fn jacobians_match_finite_differences(
            k in coeffs(),
            fys in prop_oneof![Just(1.0), 0.98..1.02f64],
            x in 0.0..1024.0f64, y in 0.0..1024.0f64,
            mi in 0usize..4,
        ) {
            let model = Model::ALL[mi];
            let cam = random_camera(model, k, fys, (3.0, -4.0));
            let px = Vec2::new(x, y);
            let j = cam.pixel_to_vector_jac(&px).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            let f = |c: &Camera, p: &Vec2| c.pixel_to_vector(p).unwrap_or_else(|_| Vec3::zeros());
            // pixel
            for i in 0..2 {
                let h = 1e-3;
                let (mut a, mut b) = (px, px);
                a[i] += h; b[i] -= h;
                let fd = (f(&cam, &a) - f(&cam, &b)) / (2.0 * h);
                prop_assert!((fd - j.ds_dpx.column(i)).norm() < 1e-10 * (1.0 + fd.norm()));
            }
            // parameters
            let s = j.s;
            let jp = cam.vector_to_pixel_jac(&s).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            let g = |c: &Camera, v: &Vec3| c.vector_to_pixel(v).unwrap_or_else(|_| Vec2::zeros());
            for p in Param::ALL {
                if !cam.has_param(p) { continue; }
                let v = cam.get(p);
                // steps small enough that every term stays linear at the edge of the field
                let floor = match p {
                    Param::K1 => 1e-10,
                    Param::K2 => 1e-16,
                    Param::K3 => 1e-22,
                    Param::P1 | Param::P2 | Param::S1 | Param::S2 | Param::A5 => 1e-9,
                    Param::A4 => 1e-11,
                    Param::A6 => 1e-8,
                    Param::A1 | Param::A2 | Param::A3 | Param::A7 => 1e-7,
                    _ => 1e-6,
                };
                let h = (1e-5 * v.abs()).max(floor);
                let (mut a, mut b) = (cam, cam);
                a.set(p, v + h); b.set(p, v - h);
                let fd = (f(&a, &px) - f(&b, &px)) / (2.0 * h);
                let an = j.ds_dp.column(p.index()).into_owned();
                // central differences carry a rounding noise of about ε|f|/h
                prop_assert!((fd - an).norm() <= 1e-6 * an.norm() + 1e-15 / h, "{:?}: {} vs {}", p, fd, an);
                let fd2 = (g(&a, &s) - g(&b, &s)) / (2.0 * h);
                let an2 = jp.dpx_dp.column(p.index()).into_owned();
                prop_assert!((fd2 - an2).norm() <= 1e-6 * an2.norm() + 1e-12 / h, "{:?}: {} vs {}", p, fd2, an2);
            }
            // direction
            for i in 0..3 {
                let h = 1e-7;
                let (mut a, mut b) = (s, s);
                a[i] += h; b[i] -= h;
                let fd = (g(&cam, &a) - g(&cam, &b)) / (2.0 * h);
                let an = jp.dpx_ds.column(i).into_owned();
                prop_assert!((fd - an).norm() <= 1e-6 * an.norm() + 1e-6);
            }
        }
    }

    #[test]
    fn non_square_pixels_distort_in_field_angle() {
        // fy/fx = 0.52 (an on-orbit head): a radial lens moves a star at the same field angle by
        // the same angle along x and along y, and the round trip and Jacobians hold
        for model in [Model::Radial3, Model::Brown] {
            let mut cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, model)
                .with(Param::K1, 3e-8)
                .with(Param::K2, -2e-14);
            cam.square_pixels = false;
            cam.set(Param::Fy, 0.52 * 2886.5);
            let theta = 0.08_f64;
            let (st, ct) = (theta.sin(), theta.cos());
            let px = cam.vector_to_pixel(&Vec3::new(-st, 0.0, ct)).unwrap();
            let py = cam.vector_to_pixel(&Vec3::new(0.0, -st, ct)).unwrap();
            let ax = (px.x - 512.0) / cam.fx();
            let ay = (py.y - 512.0) / cam.fy();
            assert!((ax - ay).abs() < 1e-14, "{model:?}: {ax} {ay}");
            assert!((ax - theta.tan()).abs() > 1e-5, "{model:?}: distorted");
            for (x, y) in [(10.0, 1000.0), (900.0, 40.0), (512.0, 700.0)] {
                let p = Vec2::new(x, y);
                let s = cam.pixel_to_vector(&p).unwrap();
                assert!((cam.vector_to_pixel(&s).unwrap() - p).norm() < 1e-9);
                let j = cam.pixel_to_vector_jac(&p).unwrap();
                let jp = cam.vector_to_pixel_jac(&s).unwrap();
                for q in [Param::F, Param::Fy, Param::K1] {
                    let v = cam.get(q);
                    let h = if q == Param::K1 { 1e-12 } else { 1e-4 * v };
                    let (mut a, mut b) = (cam, cam);
                    a.set(q, v + h);
                    b.set(q, v - h);
                    let fd = (a.pixel_to_vector(&p).unwrap() - b.pixel_to_vector(&p).unwrap())
                        / (2.0 * h);
                    let an = j.ds_dp.column(q.index()).into_owned();
                    assert!((fd - an).norm() < 1e-6 * an.norm(), "{q:?}: {fd} {an}");
                    let fd2 = (a.vector_to_pixel(&s).unwrap() - b.vector_to_pixel(&s).unwrap())
                        / (2.0 * h);
                    let an2 = jp.dpx_dp.column(q.index()).into_owned();
                    assert!((fd2 - an2).norm() < 1e-6 * an2.norm(), "{q:?}: {fd2} {an2}");
                }
            }
        }
    }

    #[test]
    fn jacobian_tied_fy_for_square_pixels() {
        let cam = zy3(Model::Radial3);
        assert!(!cam.has_param(Param::Fy));
        assert_eq!(cam.fy(), cam.fx());
    }
}
