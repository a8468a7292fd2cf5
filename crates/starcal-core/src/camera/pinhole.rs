//! The pinhole projection of seed 001 eq. 2 (`x_u = x0 - f X/Z`, `y_u = y0 - f Y/Z`) with the
//! polynomial distortion of the camera's model (`radial3`, `brown`) applied to the offset from
//! the principal point, in angle-proportional units for non-square pixels (see the module docs
//! of [`super`]): pixel to body direction and back, each with its Jacobians. The angle model of
//! seed 000 has its own projection ([`super::angle`]).

use super::{brown, radial3, Camera, Model, Param, PixelJacobian, VectorPartials, N_PARAMS};
use crate::{Error, Vec2, Vec3};
use nalgebra::{Matrix2x3, Matrix3x2, SMatrix};

impl Camera {
    /// Body unit vector of a pixel with its derivatives, for the pinhole models.
    #[allow(
        clippy::inline_always,
        reason = "the calibration's per-star loop, as undistort_offset"
    )]
    #[inline(always)]
    pub(super) fn pinhole_pixel_to_vector(&self, px: &Vec2) -> Result<VectorPartials, Error> {
        let (fx, fy) = (self.fx(), self.fy());
        let d = px - self.principal_point();
        // (the square-pixel path calls the plain model: this is the calibration's per-star loop)
        let (e, de_dd, de_dc, de_dq) = if self.aspect().is_some() {
            self.undistort_offset_scaled(d)?
        } else {
            let (e, de_dd, de_dc) = self.undistort_offset(d)?;
            (e, de_dd, de_dc, Vec2::zeros())
        };
        let w = Vec3::new(-e.x / fx, -e.y / fy, 1.0);
        let n = w.norm();
        let s = w / n;
        // ∂S/∂W = (I - S Sᵀ) / |W|; W depends on e, fx, fy through its first two components
        // only, so only the first two columns of ∂S/∂W are needed.
        let c0 = (Vec3::x() - s * s.x) / n;
        let c1 = (Vec3::y() - s * s.y) / n;
        let ds_de = Matrix3x2::from_columns(&[c0 * (-1.0 / fx), c1 * (-1.0 / fy)]);
        // non-square pixels: e also depends on q = fx/fy (∂q/∂fx = 1/fy, ∂q/∂fy = -q/fy)
        let (mut dfx, mut dfy) = (c0 * (e.x / (fx * fx)), c1 * (e.y / (fy * fy)));
        if !self.square_pixels {
            let ds_dq = ds_de * de_dq;
            dfx += ds_dq / fy;
            dfy -= ds_dq * (fx / (fy * fy));
        }
        Ok(VectorPartials {
            s,
            ds_dpx: ds_de * de_dd,
            dfx,
            dfy,
            square: self.square_pixels,
            g: ds_de,
            h: de_dc,
            coeff0: if matches!(self.model, Model::Radial3 | Model::Brown) {
                Param::K1.index()
            } else {
                N_PARAMS
            },
        })
    }

    /// Pixel of a body direction in front of the camera, for the pinhole models: the pixel
    /// alone, with no Jacobian to fill (the same operations as the pixel of
    /// [`Camera::pinhole_vector_to_pixel`]).
    #[inline]
    pub(super) fn pinhole_pixel(&self, s: &Vec3) -> Result<Vec2, Error> {
        let (fx, fy) = (self.fx(), self.fy());
        let iz = 1.0 / s.z;
        let e = Vec2::new(-fx * s.x * iz, -fy * s.y * iz);
        // angle-proportional offsets for non-square pixels (module docs)
        let q = self.aspect();
        let e = q.map_or(e, |q| Vec2::new(e.x, q * e.y));
        let d = match self.model {
            Model::Radial3 => radial3::distort(e, &self.radial_k())?,
            Model::Brown => brown::distort(e, &self.brown_c()).0,
            _ => e,
        };
        let d = q.map_or(d, |q| Vec2::new(d.x, d.y / q));
        Ok(self.principal_point() + d)
    }

    /// Pixel of a body direction in front of the camera with its Jacobians (all of `out`
    /// written on success), for the pinhole models.
    #[inline]
    pub(super) fn pinhole_vector_to_pixel(
        &self,
        s: &Vec3,
        out: &mut PixelJacobian,
    ) -> Result<(), Error> {
        let (fx, fy) = (self.fx(), self.fy());
        let iz = 1.0 / s.z;
        let e = Vec2::new(-fx * s.x * iz, -fy * s.y * iz);
        let pp = self.principal_point();
        *out = PixelJacobian {
            px: Vec2::zeros(),
            dpx_ds: Matrix2x3::zeros(),
            dpx_dp: SMatrix::zeros(),
        };
        let (d, dd_de, dd_dc, dd_dq) = self.distort_offset_scaled(e)?;
        out.px = pp + d;
        let de_ds = Matrix2x3::new(
            -fx * iz,
            0.0,
            fx * s.x * iz * iz,
            0.0,
            -fy * iz,
            fy * s.y * iz * iz,
        );
        out.dpx_ds = dd_de * de_ds;
        let mut dfx = dd_de.column(0) * (e.x / fx);
        let mut dfy = dd_de.column(1) * (e.y / fy);
        if !self.square_pixels {
            // d also depends on q = fx/fy
            dfx += dd_dq / fy;
            dfy -= dd_dq * (fx / (fy * fy));
        }
        if self.square_pixels {
            out.dpx_dp.set_column(Param::F.index(), &(dfx + dfy));
        } else {
            out.dpx_dp.set_column(Param::F.index(), &dfx);
            out.dpx_dp.set_column(Param::Fy.index(), &dfy);
        }
        out.dpx_dp[(0, Param::X0.index())] = 1.0;
        out.dpx_dp[(1, Param::Y0.index())] = 1.0;
        if matches!(self.model, Model::Radial3 | Model::Brown) {
            out.dpx_dp.fixed_view_mut::<2, 7>(0, 4).copy_from(&dd_dc);
        }
        Ok(())
    }
}
