//! A physical thermal lens in place of seed 000's ZEMAX model: a sequential real-ray tracer for
//! rotationally symmetric systems of spherical surfaces, glass indices from Sellmeier and
//! SCHOTT formula A, and thermal expansion of glass and housing.
//!
//! # Frames and units
//!
//! The optical axis is the lens frame's `+z`, light travels towards `+z` (object space at `z < 0`),
//! the first surface vertex is at `z = 0`; lengths in millimetres, wavelengths in micrometres,
//! temperatures in °C. Light of a star at field angle `α` travels along
//! `(0, sin α, cos α)` (the lens is rotationally symmetric, so one meridian is enough) and its chief
//! ray meets the fixed detector plane at height `h(α, t) >= 0`, on the side opposite to the star
//! (the image is inverted). In the star-sensor body frame of the crate docs (boresight `+Z`,
//! detector offsets `(x, y) = ((x_px - x0) p, (y_px - y0) p)` for pixel pitch `p`) a star of body
//! direction `W` is imaged at `(x, y) = -h (W_x, W_y) / sqrt(W_x² + W_y²)`, and conversely
//! `W = (-x sin α / ρ, -y sin α / ρ, cos α)`, `ρ = sqrt(x² + y²)`: seed 000 eq. 13 with its `z`
//! sign corrected (printed as `-cos α`, a mirror image of this frame).
//!
//! # Thermal model
//!
//! The prescription is given at `t_ref_c`. At temperature `t` (`ΔT = t - t_ref`):
//! - glass indices follow [`glass::Glass::n_abs`] (absolute index; the medium is vacuum unless the
//!   prescription says `medium = "air"`, then the gaps have the index of air at `t`);
//! - radii scale by `1 + α_g ΔT` with `α_g` the expansion of the glass the surface belongs to
//!   (the glass after it, else the glass before it), glass thicknesses by their glass's `α_g`;
//! - air gaps and the detector distance scale by the housing's `α_h` (aluminium, 23.6e-6 /K,
//!   unless the prescription gives `housing_cte_per_k`).
//!
//! # Rays
//!
//! [`ThermalLens::trace`] is an exact sequential trace (sphere intersection, vector Snell's
//! law; a ray that misses a surface or is totally reflected is an error). The chief ray of a
//! field angle is the ray through the centre of the stop surface, found by a secant iteration
//! on its height at the first vertex plane ([`ThermalLens::chief_ray`]). Paraxial quantities come
//! from a `y-nu` trace and, independently, from the 2x2 ray-transfer (ABCD) matrix.
//!
//! Not modelled: vignetting (no clear apertures), the centroid shift of coma and other
//! aberrations (the image point is the chief ray's), and stress birefringence.

pub mod glass;
pub mod lens;

pub use glass::{Glass, GlassCatalog};
pub use lens::{AngleSample, ChiefRay, Lens, Medium, Prescription, SurfaceSpec, ThermalLens};
