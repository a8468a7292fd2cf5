//! A simulator of "real" data with hidden effects, for testing the diagnosis blind.
//!
//! Each effect is produced by its physics, not by the diagnosis's correction terms:
//! - lens terms (`decentering`, `thin_prism`, `radial_high_order`) by the distortion polynomial of
//!   seed 000 eq. 1-4 applied to the camera's image offset, the radial term as the `k3` of the
//!   seed 001 model that the trusted model holds fixed;
//! - `detector_tilt` by intersecting the image ray with a detector plane rotated about its x and
//!   y axes (exact, not the first-order pattern the diagnosis fits);
//! - `pixel_scale_asymmetry` by `fy = f (1 + e)`;
//! - thermal effects by a camera at each frame's temperature (`f`, `x0, y0`, `k1` linear in `T`);
//! - `pixel_phase_bias` by centroiding: a Gaussian PSF integrated over the pixels (error
//!   functions) of a 5 × 5 window and its centre of mass, so the bias is the true S-curve with
//!   all its harmonics;
//! - `centroid_magnitude_bias` by a shift linear in magnitude;
//! - `misidentified_stars` by giving some stars the catalog direction of a star 0.2-0.6° away;
//! - `centroid_noise` by a larger noise than the camera file states;
//! - `atmospheric_refraction` by Saemundsson's formula (Sky & Telescope 72, 70, 1986;
//!   Meeus, *Astronomical Algorithms*, eq. 16.4) `R = 1.02' / tan(h + 10.3/(h + 5.11))`, `h` the
//!   true altitude in degrees, scaled by a pressure factor, for a camera at latitude 40° pointed
//!   15-60° from the zenith at times 5 minutes apart (the diagnosis fits `A tan z`).

use super::{DataFrame, Dataset, Effect, Star};
use crate::catalog::Catalog;
use crate::sim::Rng;
use crate::{math, Camera, Error, Mat3, Model, Param, Quaternion, Vec2, Vec3};
use alloc::format;
use alloc::string::String;
use alloc::vec;
use alloc::vec::Vec;

/// One dataset of the blind suite.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name (not shown to the diagnosis).
    pub name: String,
    /// Hidden effects with their strengths (see [`strength_unit`]).
    pub effects: Vec<(Effect, f64)>,
    /// Frames.
    pub n_frames: usize,
    /// Most stars per frame (the brightest).
    pub max_stars: usize,
    /// Trusted centroid noise, pixels.
    pub noise_px: f64,
    /// Seed.
    pub seed: u64,
    /// The trusted camera of the camera file, if not the truth [`suite_camera`] (poor nominal
    /// values the trusted fit must get past).
    pub nominal: Option<Camera>,
    /// The trusted model's free parameters, if not [`SUITE_FREE`].
    pub free: Option<Vec<Param>>,
}

impl Scenario {
    /// A scenario against the suite's trusted camera and free parameters.
    pub fn new(
        name: &str,
        effects: Vec<(Effect, f64)>,
        n_frames: usize,
        max_stars: usize,
        noise_px: f64,
        seed: u64,
    ) -> Self {
        Self {
            name: String::from(name),
            effects,
            n_frames,
            max_stars,
            noise_px,
            seed,
            nominal: None,
            free: None,
        }
    }

    /// The camera file's nominal camera.
    pub fn trusted_camera(&self) -> Camera {
        self.nominal.unwrap_or_else(suite_camera)
    }

    /// The trusted model's free parameters.
    pub fn trusted_free(&self) -> Vec<Param> {
        self.free.clone().unwrap_or_else(|| SUITE_FREE.to_vec())
    }
}

/// What the strength of an injected effect means.
pub const fn strength_unit(e: Effect) -> &'static str {
    match e {
        Effect::Decentering => "p1 (px^-1), p2 = -0.6 p1",
        Effect::ThinPrism => "s1 (px^-1), s2 = 0.7 s1",
        Effect::RadialHighOrder => "k3 (px^-6)",
        Effect::DetectorTilt => "tilt about y (rad), about x = -0.5 of it",
        Effect::PixelScaleAsymmetry => "fy/f - 1",
        Effect::ThermalFocal => "df/f per C",
        Effect::ThermalPrincipalPoint => "dx0/dT (px/C), dy0/dT = -0.5 of it",
        Effect::ThermalDistortion => "dk1/dT (px^-2/C)",
        Effect::CentroidMagnitudeBias => "dx/dmag (px/mag), dy = 0.5 of it",
        Effect::PixelPhaseBias => "PSF sigma (px)",
        Effect::MisidentifiedStars => "fraction of stars",
        Effect::CentroidNoise => "true noise / trusted noise",
        Effect::AtmosphericRefraction => "pressure / 1010 hPa",
        Effect::FrameScaleVariation => {
            "scale RMS over frames (> 0: each frame's drawn N(0, s^2); < 0: even and odd frames differ by |s|, mixed crops)"
        }
        Effect::FocalDriftTime => "df/f per hour (frames without temperatures)",
        Effect::AnisotropicNoise => "sigma_x / sigma_y (sigma_y the trusted noise)",
        Effect::NoiseVsMagnitude => {
            "s of sigma^2 = (sigma0/2)^2 + 3/4 sigma0^2 10^(0.4 s (m - 5)): 1 photon-limited, 2 background-limited"
        }
    }
}

/// The trusted camera of the suite: a 1024² sensor with a 20.3° field (the ZY-3 geometry of
/// seed 001) and a modest radial distortion; the trusted model calibrates `f, k1, k2` and takes
/// the principal point from the lab. (With `x0, y0` free, a tilted detector is to first order a
/// principal-point shift plus a rotation, and decentering differs from thin prism only by that
/// tilt pattern: the three cannot be told apart, see the diagnosis's `alternatives`.)
pub fn suite_camera() -> Camera {
    Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3)
        .with(Param::K1, 5e-9)
        .with(Param::K2, -2e-15)
}

/// The trusted model's free parameters in the suite.
pub const SUITE_FREE: [Param; 3] = [Param::F, Param::K1, Param::K2];

/// Reference temperature of the suite's thermal effects, °C.
const T_REF: f64 = 10.0;
/// Reference magnitude of the magnitude bias.
const M_REF: f64 = 5.0;

fn strength(s: &Scenario, e: Effect) -> Option<f64> {
    s.effects.iter().find(|x| x.0 == e).map(|x| x.1)
}

fn phi(x: f64) -> f64 {
    0.5 * (1.0 + libm::erf(x / core::f64::consts::SQRT_2))
}

/// Centre of mass of a Gaussian PSF of width `sigma` centred at `c`, integrated over the pixels
/// of the 5 × 5 window around the pixel that holds `c`.
pub fn psf_centroid(c: Vec2, sigma: f64) -> Vec2 {
    let ix = libm::floor(c.x);
    let iy = libm::floor(c.y);
    let w = |i: f64, cc: f64| phi((i + 1.0 - cc) / sigma) - phi((i - cc) / sigma);
    let mut sx = 0.0;
    let mut sy = 0.0;
    let mut wx = 0.0;
    let mut wy = 0.0;
    for k in -2..=2 {
        let i = ix + f64::from(k);
        let a = w(i, c.x);
        sx += a * (i + 0.5);
        wx += a;
        let j = iy + f64::from(k);
        let b = w(j, c.y);
        sy += b * (j + 0.5);
        wy += b;
    }
    Vec2::new(sx / wx, sy / wy)
}

/// Image offset `e` (pixels from the principal point, focal length `f`) seen on a detector
/// tilted by `ty` about its y axis and `tx` about its x axis: the ray through the pinhole meets
/// the rotated plane through the nominal focus.
fn tilt(e: Vec2, f: f64, tx: f64, ty: f64) -> Vec2 {
    let r = crate::quat::ypr_matrix(0.0, ty, tx); // R2(ty) R1(tx)
    let rt: Mat3 = r.transpose();
    let n = rt * Vec3::z();
    let a1 = rt * Vec3::x();
    let a2 = rt * Vec3::y();
    let p = Vec3::new(e.x / f, e.y / f, 1.0);
    let c = Vec3::z();
    let t = n.dot(&c) / n.dot(&p);
    let q = p * t - c;
    Vec2::new(q.dot(&a1) * f, q.dot(&a2) * f)
}

/// Saemundsson's refraction for true altitude `h` (radians), radians.
fn saemundsson(h: f64) -> f64 {
    let hd = math::rad2deg(h);
    let r_arcmin = 1.02 / math::tan(math::deg2rad(hd + 10.3 / (hd + 5.11)));
    math::deg2rad(r_arcmin / 60.0)
}

/// Site latitude of the refraction scenario.
const SITE_LAT_DEG: f64 = 40.0;

/// An attitude pointing the boresight at altitude `alt`, azimuth `az` (from north through east)
/// for the zenith `z`, with roll `roll`.
pub(crate) fn pointing(z: &Vec3, alt: f64, az: f64, roll: f64) -> Quaternion {
    let pole = Vec3::z();
    let north = (pole - z * pole.dot(z)).normalize();
    let east = north.cross(z);
    let b = (north * math::cos(az) + east * math::sin(az)) * math::cos(alt) + z * math::sin(alt);
    let mut x = north.cross(&b);
    if x.norm() < 1e-9 {
        x = east;
    }
    let x = x.normalize();
    let y = b.cross(&x);
    let (s, c) = math::sin_cos(roll);
    let xr = x * c + y * s;
    let yr = b.cross(&xr);
    let a = Mat3::from_rows(&[xr.transpose(), yr.transpose(), b.transpose()]);
    Quaternion::from_dcm(&a)
}

/// Simulates a scenario: the "real" data and the trusted camera (nominal, noise in
/// `scenario.noise_px`).
pub fn generate(s: &Scenario, catalog: &Catalog) -> Result<Dataset, Error> {
    let nominal = suite_camera();
    let mut rng = Rng::new(s.seed);
    let noise = s.noise_px * strength(s, Effect::CentroidNoise).unwrap_or(1.0);
    let refraction = strength(s, Effect::AtmosphericRefraction);
    let lst0 = rng.uniform_in(0.0, 2.0 * core::f64::consts::PI);
    let lat = math::deg2rad(SITE_LAT_DEG);
    let mut temps: Vec<f64> = (0..s.n_frames)
        .map(|k| T_REF - 20.0 + 40.0 * (k as f64 + 0.5) / s.n_frames as f64)
        .collect();
    rng.shuffle(&mut temps);
    // per-frame plate scales (mixed crops or zoom)
    let scales: Vec<f64> = match strength(s, Effect::FrameScaleVariation) {
        Some(v) if v < 0.0 => (0..s.n_frames)
            .map(|k| if k % 2 == 0 { 0.0 } else { -v })
            .collect(),
        Some(v) => (0..s.n_frames).map(|_| v * rng.normal()).collect(),
        None => vec![0.0; s.n_frames],
    };
    let drift = strength(s, Effect::FocalDriftTime);
    let t_mid = 150.0 * s.n_frames.saturating_sub(1) as f64;
    let mut frames = Vec::with_capacity(s.n_frames);
    let mut tries = 0;
    while frames.len() < s.n_frames {
        tries += 1;
        if tries > 100 * s.n_frames + 1000 {
            return Err(Error::TooFewStars { needed: 20, got: 0 });
        }
        let k = frames.len();
        let time = 300.0 * k as f64;
        // a thermal test sweeps -10..30 C evenly (in a shuffled order), centred on the
        // reference temperature of the nominal camera
        let temp = temps[k];
        let dt = temp - T_REF;
        let zenith = crate::radec_to_vec(lst0 + super::effects::EARTH_RATE * time, lat);
        let q = if refraction.is_some() {
            let alt = math::deg2rad(rng.uniform_in(30.0, 75.0));
            let az = rng.uniform_in(0.0, 2.0 * core::f64::consts::PI);
            pointing(
                &zenith,
                alt,
                az,
                rng.uniform_in(0.0, core::f64::consts::TAU),
            )
        } else {
            rng.attitude()
        };
        // the camera at the frame's temperature
        let mut cam = nominal;
        if let Some(c) = strength(s, Effect::ThermalFocal) {
            cam.set(Param::F, nominal.get(Param::F) * (1.0 + c * dt));
        }
        if let Some(c) = drift {
            cam.set(
                Param::F,
                cam.get(Param::F) * (1.0 + c * (time - t_mid) / 3600.0),
            );
        }
        cam.set(Param::F, cam.get(Param::F) * (1.0 + scales[k]));
        if let Some(a) = strength(s, Effect::ThermalPrincipalPoint) {
            cam.set(Param::X0, nominal.get(Param::X0) + a * dt);
            cam.set(Param::Y0, nominal.get(Param::Y0) - 0.5 * a * dt);
        }
        if let Some(c) = strength(s, Effect::ThermalDistortion) {
            cam.set(Param::K1, nominal.get(Param::K1) + c * dt);
        }
        if let Some(k3) = strength(s, Effect::RadialHighOrder) {
            cam.set(Param::K3, k3);
        }
        if let Some(e) = strength(s, Effect::PixelScaleAsymmetry) {
            cam.square_pixels = false;
            cam.set(Param::Fy, cam.get(Param::F) * (1.0 + e));
        }
        let a = q.to_dcm();
        let cos_max = math::cos(cam.half_diagonal_fov() * 1.1);
        let mut vis: Vec<(f64, Vec3, Vec2)> = Vec::new();
        for st in &catalog.stars {
            if st.mag > 7.0 {
                continue;
            }
            let v = st.direction_at(2020.0);
            let mut w = v;
            if let Some(pf) = refraction {
                let cz = v.dot(&zenith);
                if cz < 0.2 {
                    continue;
                }
                let h = math::asin(cz.min(1.0));
                let r = saemundsson(h) * pf;
                let up = zenith - v * cz;
                let nu = up.norm();
                if nu > 1e-12 {
                    w = (v * math::cos(r) + up / nu * math::sin(r)).normalize();
                }
            }
            let b = a * w;
            if b.z < cos_max {
                continue;
            }
            let Ok(px) = cam.vector_to_pixel(&b) else {
                continue;
            };
            // lens and detector terms on the image offset
            let pp = cam.principal_point();
            let mut e = px - pp;
            let (u, vv) = (e.x, e.y);
            let r2 = u * u + vv * vv;
            if let Some(p1) = strength(s, Effect::Decentering) {
                let p2 = -0.6 * p1;
                e += Vec2::new(
                    p1 * (3.0 * u * u + vv * vv) + 2.0 * p2 * u * vv,
                    p2 * (u * u + 3.0 * vv * vv) + 2.0 * p1 * u * vv,
                );
            }
            if let Some(s1) = strength(s, Effect::ThinPrism) {
                e += Vec2::new(s1 * r2, 0.7 * s1 * r2);
            }
            if let Some(t) = strength(s, Effect::DetectorTilt) {
                e = tilt(e, cam.get(Param::F), -0.5 * t, t);
            }
            let mut p = pp + e;
            if let Some(sig) = strength(s, Effect::PixelPhaseBias) {
                p = psf_centroid(p, sig);
            }
            if let Some(b) = strength(s, Effect::CentroidMagnitudeBias) {
                p += Vec2::new(b, 0.5 * b) * (st.mag - M_REF);
            }
            let m = 3.0;
            if p.x < m || p.y < m || p.x > cam.width - m || p.y > cam.height - m {
                continue;
            }
            vis.push((st.mag, v, p));
        }
        if vis.len() < 20 {
            continue;
        }
        vis.sort_by(|x, y| x.0.total_cmp(&y.0));
        vis.truncate(s.max_stars);
        let mis = strength(s, Effect::MisidentifiedStars).unwrap_or(0.0);
        let aniso = strength(s, Effect::AnisotropicNoise).unwrap_or(1.0);
        let by_mag = strength(s, Effect::NoiseVsMagnitude);
        let stars = vis
            .iter()
            .enumerate()
            .map(|(i, (mag, v, p))| {
                let mut inertial = *v;
                if mis > 0.0 && rng.uniform() < mis {
                    // a neighbour's direction: 0.2-0.6 deg away in a random direction
                    let d = math::deg2rad(rng.uniform_in(0.2, 0.6));
                    let ang = rng.uniform_in(0.0, 2.0 * core::f64::consts::PI);
                    let e1 = v.cross(&Vec3::z()).normalize();
                    let e2 = v.cross(&e1);
                    inertial = (v * math::cos(d)
                        + (e1 * math::cos(ang) + e2 * math::sin(ang)) * math::sin(d))
                    .normalize();
                }
                // the star's noise: larger along x, growing with magnitude above a floor
                let sig = by_mag.map_or(noise, |g| {
                    noise * math::sqrt(0.25 + 0.75 * libm::pow(10.0, 0.4 * g * (*mag - M_REF)))
                });
                Star {
                    px: p + Vec2::new(aniso * rng.normal(), rng.normal()) * sig,
                    inertial,
                    mag: Some(*mag),
                    label: format!("{}", i + 1),
                }
            })
            .collect();
        frames.push(DataFrame {
            label: format!("f{:03}", k + 1),
            stars,
            // a drift with time is the case of frames without temperature telemetry
            temp_c: drift.is_none().then_some(temp),
            time_s: Some(time),
        });
    }
    Ok(Dataset { frames })
}

/// A poor nominal camera for the suite's truth: f 3 % long, the principal point 30 px off in x
/// and y, no distortion; and the free parameters that calibrate them (f, x0, y0, k1, k2).
pub fn poor_nominal() -> (Camera, Vec<Param>) {
    let truth = suite_camera();
    let mut nominal = truth;
    nominal.set(Param::F, truth.get(Param::F) * 1.03);
    nominal.set(Param::X0, truth.get(Param::X0) + 30.0);
    nominal.set(Param::Y0, truth.get(Param::Y0) - 30.0);
    nominal.set(Param::K1, 0.0);
    nominal.set(Param::K2, 0.0);
    let free = alloc::vec![Param::F, Param::X0, Param::Y0, Param::K1, Param::K2];
    (nominal, free)
}

/// The blind suite: every effect of the library at two seeds, null datasets, weak versions
/// (below detection), moderate ones (just above the target's 50 in `-2 ln L`), combinations,
/// structured effects under real noise (anisotropic, growing with magnitude), groups of frames
/// at two plate scales, and null datasets against a poor nominal camera ([`poor_nominal`]).
/// Strengths are physical values of the size star trackers show (see [`strength_unit`]).
pub fn suite() -> Vec<Scenario> {
    let base = |name: &str, effects: Vec<(Effect, f64)>, seed: u64| {
        Scenario::new(name, effects, 40, 60, 0.05, seed)
    };
    let strong: [(Effect, f64); 17] = [
        (Effect::Decentering, 1.5e-7),
        (Effect::ThinPrism, 2.5e-7),
        (Effect::RadialHighOrder, 5e-20),
        (Effect::DetectorTilt, 2e-3),
        (Effect::PixelScaleAsymmetry, 2e-4),
        (Effect::ThermalFocal, 1e-5),
        (Effect::ThermalPrincipalPoint, 0.25),
        (Effect::ThermalDistortion, 5e-11),
        (Effect::CentroidMagnitudeBias, 0.04),
        (Effect::PixelPhaseBias, 0.3),
        (Effect::MisidentifiedStars, 0.01),
        (Effect::CentroidNoise, 1.5),
        (Effect::AtmosphericRefraction, 1.0),
        (Effect::FrameScaleVariation, 2e-4),
        (Effect::FocalDriftTime, 1e-4),
        (Effect::AnisotropicNoise, 2.0),
        (Effect::NoiseVsMagnitude, 1.0),
    ];
    let mut out = Vec::new();
    for (i, (e, v)) in strong.iter().enumerate() {
        for k in 0..2u64 {
            out.push(base(
                &format!("{}_{}", e.name(), k + 1),
                alloc::vec![(*e, *v)],
                1000 + 10 * i as u64 + k,
            ));
        }
    }
    for k in 0..4u64 {
        out.push(base(&format!("null_{}", k + 1), Vec::new(), 2000 + k));
    }
    let weak: [(Effect, f64); 4] = [
        (Effect::ThinPrism, 3e-8),
        (Effect::DetectorTilt, 1e-4),
        (Effect::ThermalFocal, 7.5e-7),
        (Effect::CentroidMagnitudeBias, 3.5e-3),
    ];
    for (i, (e, v)) in weak.iter().enumerate() {
        out.push(base(
            &format!("weak_{}", e.name()),
            alloc::vec![(*e, *v)],
            3000 + i as u64,
        ));
    }
    // near the target's edge: each lowers -2 ln L by roughly 50-100, chi2/dof by 1-2 %
    let moderate: [(Effect, f64); 5] = [
        (Effect::Decentering, 2.5e-8),
        (Effect::ThinPrism, 6.6e-8),
        (Effect::DetectorTilt, 2e-4),
        (Effect::ThermalFocal, 1.8e-6),
        (Effect::CentroidMagnitudeBias, 0.009),
    ];
    for (i, (e, v)) in moderate.iter().enumerate() {
        out.push(base(
            &format!("moderate_{}", e.name()),
            alloc::vec![(*e, *v)],
            3500 + i as u64,
        ));
    }
    out.push(base(
        "combined_thin_prism_thermal_focal",
        alloc::vec![(Effect::ThinPrism, 2.5e-7), (Effect::ThermalFocal, 1e-5)],
        4000,
    ));
    out.push(base(
        "combined_misidentified_magnitude_bias",
        alloc::vec![
            (Effect::MisidentifiedStars, 0.01),
            (Effect::CentroidMagnitudeBias, 0.04)
        ],
        4001,
    ));
    // real noise under structured effects: the structured effect is still named (first)
    out.push(base(
        "noise_anisotropic_under_thin_prism",
        alloc::vec![(Effect::ThinPrism, 2.5e-7), (Effect::AnisotropicNoise, 2.0)],
        4100,
    ));
    out.push(base(
        "noise_vs_magnitude_under_decentering",
        alloc::vec![
            (Effect::Decentering, 1.5e-7),
            (Effect::NoiseVsMagnitude, 1.0)
        ],
        4101,
    ));
    out.push(base(
        "noise_vs_magnitude_under_magnitude_bias",
        alloc::vec![
            (Effect::CentroidMagnitudeBias, 0.04),
            (Effect::NoiseVsMagnitude, 1.0)
        ],
        4102,
    ));
    // groups of frames at two plate scales (mixed crops or binning): 0.1 % and 1 %
    out.push(base(
        "mixed_scale_small",
        alloc::vec![(Effect::FrameScaleVariation, -1e-3)],
        4200,
    ));
    out.push(base(
        "mixed_scale_large",
        alloc::vec![(Effect::FrameScaleVariation, -1e-2)],
        4201,
    ));
    // null data against a poor nominal camera (f 3 % long, principal point 30 px off, no
    // distortion) whose model calibrates them: no effect may be named
    for k in 0..2u64 {
        let mut s = base(&format!("null_bad_nominal_{}", k + 1), Vec::new(), 4300 + k);
        let (nominal, free) = poor_nominal();
        s.nominal = Some(nominal);
        s.free = Some(free);
        out.push(s);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psf_centroid_has_an_s_curve_and_no_bias_at_centre_and_edge() {
        let c = psf_centroid(Vec2::new(10.5, 20.5), 0.3);
        assert!((c - Vec2::new(10.5, 20.5)).norm() < 1e-12);
        let e = psf_centroid(Vec2::new(11.0, 20.5), 0.3);
        assert!((e.x - 11.0).abs() < 1e-9);
        // a quarter pixel off centre the centre of mass is pulled to the pixel centre
        let q = psf_centroid(Vec2::new(10.25, 20.5), 0.3);
        assert!(q.x > 10.25 + 0.01, "{}", q.x);
        // a wider PSF is sampled well: the bias falls as exp(-2 pi^2 sigma^2)
        let w = psf_centroid(Vec2::new(10.25, 20.5), 0.6);
        assert!((w.x - 10.25).abs() < 3e-3, "{}", w.x);
        assert!((w.x - 10.25).abs() < 0.1 * (q.x - 10.25));
    }

    #[test]
    fn tilt_is_exact_at_centre_and_first_order_quadratic() {
        let f = 2886.5;
        assert!(tilt(Vec2::zeros(), f, 1e-3, 2e-3).norm() < 1e-9);
        let e = Vec2::new(400.0, -300.0);
        let t = tilt(e, f, 0.0, 1e-3);
        // displacement ~ -e (tau . e)/f to first order, up to the cos(tau) foreshortening
        let d = t - e;
        let pred = -e * (e.x * 1e-3 / f);
        assert!((d - pred).norm() < 0.05 * pred.norm() + 1e-3, "{d} {pred}");
    }

    #[test]
    fn saemundsson_matches_published_values() {
        // Meeus ex.: 1.02'/tan(h + 10.3/(h+5.11)) gives ~ 34.5' at the horizon, ~1' at 45 deg
        approx::assert_relative_eq!(
            saemundsson(0.0) * crate::ARCSEC_PER_RAD / 60.0,
            28.9,
            epsilon = 0.2
        );
        let r45 = saemundsson(math::deg2rad(45.0)) * crate::ARCSEC_PER_RAD;
        assert!((r45 - 61.0).abs() < 1.5, "{r45}");
    }

    #[test]
    fn generation_is_deterministic_and_has_metadata() {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario::new("t", Vec::new(), 3, 30, 0.05, 5);
        let a = generate(&s, &cat).unwrap();
        let b = generate(&s, &cat).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.frames.len(), 3);
        assert!(a
            .frames
            .iter()
            .all(|f| f.stars.len() >= 20 && f.temp_c.is_some()));
    }
}
