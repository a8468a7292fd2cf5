//! Prescriptions, their state at a temperature, and the ray tracer (see [`super`] for the
//! conventions and the thermal model).

use super::glass::{n_air, Glass, GlassCatalog};
use crate::{math, Error, Vec3};
use alloc::string::String;
use alloc::vec::Vec;

/// Expansion of aluminium housings, K⁻¹ (the default housing).
pub const ALUMINIUM_CTE: f64 = 23.6e-6;

/// The medium between the glass elements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Medium {
    /// Vacuum (a star sensor in orbit): index 1.
    Vacuum,
    /// Air at this pressure in standard atmospheres (a ground test), at the lens temperature.
    Air {
        /// Pressure, atmospheres.
        p_rel: f64,
    },
}

/// One surface as written in a prescription.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceSpec {
    /// Radius of curvature, mm (`f64::INFINITY` or 0 for a plane).
    pub radius_mm: f64,
    /// Axial distance to the next surface (for the last surface: to the detector), mm.
    pub thickness_mm: f64,
    /// Glass after this surface (`None`: a gap).
    pub glass: Option<String>,
    /// Aperture stop.
    pub stop: bool,
}

/// A lens prescription at its reference temperature.
#[derive(Debug, Clone, PartialEq)]
pub struct Prescription {
    /// Name.
    pub name: String,
    /// Where the design comes from.
    pub source: String,
    /// Design wavelength, µm.
    pub wavelength_um: f64,
    /// Temperature at which the geometry is given, °C.
    pub t_ref_c: f64,
    /// Medium between elements.
    pub medium: Medium,
    /// Expansion of the housing (gaps, detector distance), K⁻¹.
    pub housing_cte_per_k: f64,
    /// Scale the whole prescription to this paraxial focal length at `t_ref_c`, mm.
    pub scale_to_efl_mm: Option<f64>,
    /// Put the detector at the paraxial focus at `t_ref_c` (replaces the last thickness).
    pub refocus: bool,
    /// Nominal focal length of eq. 12 (`β = atan(ρ / f)`), mm; default the paraxial EFL at
    /// `t_ref_c`.
    pub focal_mm: Option<f64>,
    /// Working f-number (informational; not used by the chief-ray trace).
    pub f_number: Option<f64>,
    /// Surfaces in order; the image plane follows the last.
    pub surfaces: Vec<SurfaceSpec>,
}

/// A prescription with its glasses resolved, scaled and focused.
#[derive(Debug, Clone, PartialEq)]
pub struct Lens {
    /// The prescription after scaling and refocusing.
    pub prescription: Prescription,
    glasses: Vec<Option<Glass>>,
    /// Nominal focal length used for the emergent angle (eq. 12), mm.
    pub focal_mm: f64,
}

/// The lens at one temperature: curvatures, vertex positions and indices.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalLens {
    /// Temperature, °C.
    pub t_c: f64,
    /// Curvature of each surface, mm⁻¹.
    pub c: Vec<f64>,
    /// Vertex `z` of each surface, mm.
    pub z: Vec<f64>,
    /// Index after each surface.
    pub n_after: Vec<f64>,
    /// Index of object space.
    pub n_object: f64,
    /// Detector plane `z`, mm.
    pub z_image: f64,
    /// Index of the stop surface.
    pub stop: usize,
}

/// The chief ray of one field angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChiefRay {
    /// Field angle, rad.
    pub alpha: f64,
    /// Image height on the detector, mm: distance of the image point from the axis, on the side
    /// opposite to the star (`>= 0` for `α >= 0`).
    pub h_mm: f64,
    /// Angle of the ray to the axis after the last surface, rad.
    pub exit_angle: f64,
    /// Height at which the ray crosses the plane of the first vertex, mm.
    pub y_entrance: f64,
}

fn curvature(radius: f64) -> f64 {
    if radius == 0.0 || !radius.is_finite() {
        0.0
    } else {
        1.0 / radius
    }
}

impl Lens {
    /// Resolves the glasses of `p` in `catalog`, applies `scale_to_efl_mm` and `refocus`.
    pub fn new(p: Prescription, catalog: &GlassCatalog) -> Result<Lens, Error> {
        if p.surfaces.is_empty() {
            return Err(Error::InvalidParameter {
                name: "surface",
                reason: "a prescription needs at least one surface",
            });
        }
        if !(p.wavelength_um > 0.2 && p.wavelength_um < 3.0) {
            return Err(Error::InvalidParameter {
                name: "wavelength_um",
                reason: "must lie in 0.2..3 µm",
            });
        }
        if p.surfaces.iter().filter(|s| s.stop).count() != 1 {
            return Err(Error::InvalidParameter {
                name: "stop",
                reason: "exactly one surface must be the stop",
            });
        }
        let mut glasses = Vec::with_capacity(p.surfaces.len());
        for s in &p.surfaces {
            glasses.push(match &s.glass {
                None => None,
                Some(g) => Some(catalog.get(g).cloned().ok_or(Error::InvalidParameter {
                    name: "glass",
                    reason: "not in the glass catalog",
                })?),
            });
        }
        let mut lens = Lens {
            focal_mm: 0.0,
            prescription: p,
            glasses,
        };
        let t0 = lens.prescription.t_ref_c;
        if let Some(target) = lens.prescription.scale_to_efl_mm {
            let efl = lens.at(t0).paraxial_efl();
            if !(efl.is_finite() && efl > 0.0) {
                return Err(Error::Degenerate("the lens has no positive focal length"));
            }
            let k = target / efl;
            for s in &mut lens.prescription.surfaces {
                s.radius_mm *= k;
                s.thickness_mm *= k;
            }
        }
        if lens.prescription.refocus {
            let bfl = lens.at(t0).paraxial_bfl();
            if let Some(last) = lens.prescription.surfaces.last_mut() {
                last.thickness_mm = bfl;
            }
        }
        lens.focal_mm = lens
            .prescription
            .focal_mm
            .unwrap_or_else(|| lens.at(t0).paraxial_efl());
        Ok(lens)
    }

    /// The lens at temperature `t_c`.
    pub fn at(&self, t_c: f64) -> ThermalLens {
        let p = &self.prescription;
        let dt = t_c - p.t_ref_c;
        let lambda = p.wavelength_um;
        let gap_index = match p.medium {
            Medium::Vacuum => 1.0,
            Medium::Air { p_rel } => n_air(lambda, t_c, p_rel),
        };
        let n = p.surfaces.len();
        let mut c = Vec::with_capacity(n);
        let mut z = Vec::with_capacity(n);
        let mut n_after = Vec::with_capacity(n);
        let mut zc = 0.0;
        let mut stop = 0;
        for (k, s) in p.surfaces.iter().enumerate() {
            let own = self.glasses[k].as_ref().or(if k > 0 {
                self.glasses[k - 1].as_ref()
            } else {
                None
            });
            let cte_r = own.map_or(p.housing_cte_per_k, |g| g.cte_per_k);
            c.push(curvature(s.radius_mm) / (1.0 + cte_r * dt));
            z.push(zc);
            let (cte_t, idx) = match &self.glasses[k] {
                Some(g) => (g.cte_per_k, g.n_abs(lambda, t_c)),
                None => (p.housing_cte_per_k, gap_index),
            };
            n_after.push(idx);
            zc += s.thickness_mm * (1.0 + cte_t * dt);
            if s.stop {
                stop = k;
            }
        }
        ThermalLens {
            t_c,
            c,
            z,
            n_after,
            n_object: gap_index,
            z_image: zc,
            stop,
        }
    }

    /// Emergent angle of seed 000 eq. 12 for an image height `h_mm`:
    /// `β = arccos(f / sqrt(x² + y² + f²)) = atan(ρ / f)`.
    pub fn beta(&self, h_mm: f64) -> f64 {
        math::atan2(math::abs(h_mm), self.focal_mm)
    }
}

impl ThermalLens {
    fn n_before(&self, k: usize) -> f64 {
        if k == 0 {
            self.n_object
        } else {
            self.n_after[k - 1]
        }
    }

    /// Paraxial effective focal length (y-nu trace of a ray parallel to the axis), mm.
    pub fn paraxial_efl(&self) -> f64 {
        // power = -n'u' / y1 with n'u' the reduced angle in image space and y1 = 1
        let (_, nu) = self.ynu();
        -1.0 / nu
    }

    /// Paraxial back focal length: last vertex to the paraxial focus, mm.
    pub fn paraxial_bfl(&self) -> f64 {
        let (y, nu) = self.ynu();
        let n_img = self.n_after.last().copied().unwrap_or(1.0);
        -y * n_img / nu
    }

    /// `(y_last, n'u'_last)` of a paraxial ray entering at height 1 parallel to the axis.
    fn ynu(&self) -> (f64, f64) {
        let mut y = 1.0;
        let mut nu = 0.0;
        let nsurf = self.c.len();
        for k in 0..nsurf {
            let (n1, n2) = (self.n_before(k), self.n_after[k]);
            nu -= y * self.c[k] * (n2 - n1);
            if k + 1 < nsurf {
                y += nu / n2 * (self.z[k + 1] - self.z[k]);
            }
        }
        (y, nu)
    }

    /// Effective focal length from the 2x2 ray-transfer matrix `[y, nu]` of the system
    /// (an independent computation of [`ThermalLens::paraxial_efl`]), mm.
    pub fn abcd_efl(&self) -> f64 {
        // M = Π (refraction R_k, transfer T_k); R = [[1, 0], [-φ, 1]], T = [[1, t/n], [0, 1]]
        let mut m = [[1.0, 0.0], [0.0, 1.0]];
        let nsurf = self.c.len();
        for k in 0..nsurf {
            let phi = self.c[k] * (self.n_after[k] - self.n_before(k));
            let r = [[1.0, 0.0], [-phi, 1.0]];
            m = mul2(&r, &m);
            if k + 1 < nsurf {
                let t = (self.z[k + 1] - self.z[k]) / self.n_after[k];
                m = mul2(&[[1.0, t], [0.0, 1.0]], &m);
            }
        }
        -1.0 / m[1][0]
    }

    /// Traces a ray from point `p` with unit direction `d` (before the first surface) through
    /// every surface; returns the point on surface `upto` (or on the detector plane for
    /// `upto = None`) and the direction there.
    pub fn trace(&self, p: Vec3, d: Vec3, upto: Option<usize>) -> Result<(Vec3, Vec3), Error> {
        let mut p = p;
        let mut d = d;
        let last = upto.unwrap_or(self.c.len() - 1);
        for k in 0..=last {
            // intersection with the sphere c(x²+y²+z²) - 2z = 0 in vertex coordinates
            let c = self.c[k];
            let q = Vec3::new(p.x, p.y, p.z - self.z[k]);
            let f = c * q.dot(&q) - 2.0 * q.z;
            let g = d.z - c * q.dot(&d);
            let disc = g * g - c * f;
            if disc < 0.0 || !disc.is_finite() {
                return Err(Error::Degenerate("ray misses a lens surface"));
            }
            let den = g + math::sqrt(disc);
            if den == 0.0 {
                return Err(Error::Degenerate("ray grazes a lens surface"));
            }
            let s = f / den;
            let hit = q + d * s;
            let normal = Vec3::new(-c * hit.x, -c * hit.y, 1.0 - c * hit.z);
            p = Vec3::new(hit.x, hit.y, hit.z + self.z[k]);
            if upto == Some(k) {
                return Ok((p, d));
            }
            let (n1, n2) = (self.n_before(k), self.n_after[k]);
            let mu = n1 / n2;
            let cos_i = d.dot(&normal);
            let rad = 1.0 - mu * mu * (1.0 - cos_i * cos_i);
            if rad < 0.0 {
                return Err(Error::Degenerate("total internal reflection"));
            }
            d = d * mu + normal * (math::sqrt(rad) - mu * cos_i);
            d /= d.norm();
        }
        // to the detector plane
        if d.z <= 0.0 {
            return Err(Error::Degenerate("ray does not reach the detector"));
        }
        let s = (self.z_image - p.z) / d.z;
        Ok((p + d * s, d))
    }

    /// The chief ray of field angle `alpha` (rad, in `[0, π/2)`), through the stop centre.
    pub fn chief_ray(&self, alpha: f64) -> Result<ChiefRay, Error> {
        if !(0.0..1.5).contains(&alpha) {
            return Err(Error::InvalidParameter {
                name: "alpha",
                reason: "field angle must lie in [0, 1.5) rad",
            });
        }
        let (sa, ca) = math::sin_cos(alpha);
        let d = Vec3::new(0.0, sa, ca);
        let back = 50.0;
        let start = |y0: f64| Vec3::new(0.0, y0 - back * sa / ca, -back);
        let at_stop =
            |y0: f64| -> Result<f64, Error> { Ok(self.trace(start(y0), d, Some(self.stop))?.0.y) };
        // secant on the stop height, from two nearby guesses
        let (mut y_a, mut y_b) = (0.0, -0.01);
        let (mut g_a, mut g_b) = (at_stop(y_a)?, at_stop(y_b)?);
        let mut ok = false;
        for _ in 0..60 {
            let den = g_b - g_a;
            if den == 0.0 {
                ok = math::abs(g_b) < 1e-12;
                break;
            }
            let y_c = y_b - g_b * (y_b - y_a) / den;
            y_a = y_b;
            g_a = g_b;
            y_b = y_c;
            g_b = at_stop(y_b)?;
            if math::abs(g_b) < 1e-13 {
                ok = true;
                break;
            }
        }
        if !ok {
            return Err(Error::NoConvergence {
                what: "chief ray through the stop",
                iterations: 60,
            });
        }
        let (img, dir) = self.trace(start(y_b), d, None)?;
        Ok(ChiefRay {
            alpha,
            h_mm: img.y,
            exit_angle: math::atan2(math::sqrt(dir.x * dir.x + dir.y * dir.y), dir.z),
            y_entrance: y_b,
        })
    }
}

fn mul2(a: &[[f64; 2]; 2], b: &[[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::string::ToString;

    fn surf(r: f64, t: f64, g: Option<&str>, stop: bool) -> SurfaceSpec {
        SurfaceSpec {
            radius_mm: r,
            thickness_mm: t,
            glass: g.map(ToString::to_string),
            stop,
        }
    }

    fn presc(surfaces: Vec<SurfaceSpec>) -> Prescription {
        Prescription {
            name: "test".into(),
            source: "test".into(),
            wavelength_um: 0.5876,
            t_ref_c: 20.0,
            medium: Medium::Vacuum,
            housing_cte_per_k: ALUMINIUM_CTE,
            scale_to_efl_mm: None,
            refocus: false,
            focal_mm: None,
            f_number: None,
            surfaces,
        }
    }

    #[test]
    fn thick_singlet_matches_lensmaker() {
        let cat = GlassCatalog::bundled().unwrap();
        let p = presc(vec![
            surf(50.0, 5.0, Some("N-SK16"), true),
            surf(-80.0, 90.0, None, false),
        ]);
        let lens = Lens::new(p, &cat).unwrap();
        let tl = lens.at(20.0);
        let n = tl.n_after[0];
        let (c1, c2, t) = (1.0 / 50.0, -1.0 / 80.0, 5.0);
        let f = 1.0 / ((n - 1.0) * (c1 - c2 + (n - 1.0) * t * c1 * c2 / n));
        assert!((tl.paraxial_efl() - f).abs() < 1e-9 * f);
        assert!((tl.abcd_efl() - f).abs() < 1e-9 * f);
        // thin-lens limit
        let p = presc(vec![
            surf(50.0, 1e-6, Some("N-SK16"), true),
            surf(-80.0, 90.0, None, false),
        ]);
        let tl = Lens::new(p, &cat).unwrap().at(20.0);
        let thin = 1.0 / ((tl.n_after[0] - 1.0) * (c1 - c2));
        assert!((tl.paraxial_efl() - thin).abs() < 1e-6 * thin);
    }

    #[test]
    fn real_ray_agrees_with_paraxial_near_the_axis() {
        let cat = GlassCatalog::bundled().unwrap();
        let mut p = presc(vec![
            surf(50.0, 5.0, Some("N-SK16"), true),
            surf(-80.0, 0.0, None, false),
        ]);
        p.refocus = true;
        let lens = Lens::new(p, &cat).unwrap();
        let tl = lens.at(20.0);
        let a = 1e-4;
        let cr = tl.chief_ray(a).unwrap();
        assert!(
            (cr.h_mm / math::tan(a) - tl.paraxial_efl()).abs() < 1e-4,
            "{} {}",
            cr.h_mm / a,
            tl.paraxial_efl()
        );
        // the chief ray passes through the stop centre
        let (sa, ca) = math::sin_cos(0.2);
        let cr = tl.chief_ray(0.2).unwrap();
        let at_stop = tl
            .trace(
                Vec3::new(0.0, cr.y_entrance - 50.0 * sa / ca, -50.0),
                Vec3::new(0.0, sa, ca),
                Some(tl.stop),
            )
            .unwrap()
            .0;
        assert!(at_stop.y.abs() < 1e-12);
    }

    #[test]
    fn flat_plate_shifts_but_does_not_deviate() {
        // a plane-parallel plate leaves the direction unchanged (Snell's law both ways)
        let cat = GlassCatalog::bundled().unwrap();
        let p = presc(vec![
            surf(0.0, 10.0, Some("SF1"), true),
            surf(0.0, 20.0, None, false),
        ]);
        let tl = Lens::new(p, &cat).unwrap().at(20.0);
        let d = Vec3::new(0.0, 0.3, 1.0).normalize();
        let (_, out) = tl.trace(Vec3::new(0.0, 0.0, -1.0), d, None).unwrap();
        assert!((out - d).norm() < 1e-15);
    }

    #[test]
    fn thermal_expansion_scales_the_housing() {
        let cat = GlassCatalog::bundled().unwrap();
        let p = presc(vec![
            surf(50.0, 5.0, Some("N-SK16"), true),
            surf(-80.0, 90.0, None, false),
        ]);
        let lens = Lens::new(p, &cat).unwrap();
        let (a, b) = (lens.at(20.0), lens.at(-30.0));
        let g = cat.get("N-SK16").unwrap();
        assert!((b.z[1] / a.z[1] - (1.0 - 50.0 * g.cte_per_k)).abs() < 1e-15);
        assert!(
            ((b.z_image - b.z[1]) / (a.z_image - a.z[1]) - (1.0 - 50.0 * ALUMINIUM_CTE)).abs()
                < 1e-15
        );
        assert!(
            b.n_after[0] < a.n_after[0],
            "N-SK16 index falls when cooled (D0 < 0)? check sign"
        );
    }
}

/// One traced sample of the lens: field angle, image height and emergent angle at a temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleSample {
    /// Field angle α, rad.
    pub alpha: f64,
    /// Emergent angle β of eq. 12, rad.
    pub beta: f64,
    /// Temperature, °C.
    pub t_c: f64,
    /// Image height, mm.
    pub h_mm: f64,
}

impl Lens {
    /// Traces every field angle (rad) at every temperature (°C): the "imaging data" of seed 000
    /// sec. 3 that the angle model is fitted to.
    pub fn sample(&self, alphas: &[f64], temps: &[f64]) -> Result<Vec<AngleSample>, Error> {
        let mut out = Vec::with_capacity(alphas.len() * temps.len());
        for &t in temps {
            let tl = self.at(t);
            for &a in alphas {
                let cr = tl.chief_ray(a)?;
                out.push(AngleSample {
                    alpha: a,
                    beta: self.beta(cr.h_mm),
                    t_c: t,
                    h_mm: cr.h_mm,
                });
            }
        }
        Ok(out)
    }
}
