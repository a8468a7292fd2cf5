//! Seed 000's sensor and its GEO scenario (sec. 5), the data behind `starcal scenario geo`:
//! the detector starcal models the sensor with (the paper gives none), the angle-model camera
//! of a ray-traced lens, the pixel of a star through the lens at a temperature, and the GEO
//! satellite's frames with their truth.

use starcal_core::camera::angle;
use starcal_core::catalog::Catalog;
use starcal_core::optics::Lens;
use starcal_core::sim::Rng;
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, Vec2, Vec3};
use std::fmt::Write as _;

/// Detector of the seed 000 sensor as starcal models it (the paper gives none): 1024 x 1024
/// pixels of 15 µm, so with f = 45 mm the detector's half side is 9.7° and its half diagonal 13.6°.
pub const DETECTOR_PX: f64 = 1024.0;

/// Pixel pitch, mm.
pub const PITCH_MM: f64 = 0.015;

/// Field angles of the fit, rad: 0 to 12.5° (the 25° field) in 0.25° steps.
pub fn fit_alphas() -> Vec<f64> {
    (0..=50)
        .map(|i| math::deg2rad(0.25 * f64::from(i)))
        .collect()
}

/// Temperatures of the fit, °C: 0 to -50 in 5 °C steps (seed 000 sec. 5).
pub fn fit_temps() -> Vec<f64> {
    // 0 - 5 i, not -5 i: the first is 0 °C, not -0 °C (which prints as "-0")
    (0..=10).map(|i| 0.0 - 5.0 * f64::from(i)).collect()
}

/// The angle-model camera of a lens with coefficients `a` (principal point at the centre).
pub fn angle_camera(lens: &Lens, a: &[f64; 7]) -> Camera {
    let f_px = lens.focal_mm / PITCH_MM;
    let mut c = Camera::new(
        DETECTOR_PX,
        DETECTOR_PX,
        f_px,
        DETECTOR_PX / 2.0,
        DETECTOR_PX / 2.0,
        Model::AngleThermal,
    );
    for (k, p) in Param::ANGLE.iter().enumerate() {
        c.set(*p, a[k]);
    }
    c
}

/// Pixel of a star of body direction `w` imaged by the lens at temperature `t` (`None` when it
/// falls off the detector or beyond the 25° field).
pub fn lens_pixel(tl: &starcal_core::optics::ThermalLens, w: &Vec3) -> Result<Option<Vec2>, Error> {
    let r = (w.x * w.x + w.y * w.y).sqrt();
    let alpha = math::atan2(r, w.z);
    if !(alpha < math::deg2rad(12.5)) || r == 0.0 {
        return Ok(None);
    }
    let h = tl.chief_ray(alpha)?.h_mm;
    let c = DETECTOR_PX / 2.0;
    let px = Vec2::new(c - h * w.x / r / PITCH_MM, c - h * w.y / r / PITCH_MM);
    Ok((px.x >= 0.0 && px.y >= 0.0 && px.x < DETECTOR_PX && px.y < DETECTOR_PX).then_some(px))
}

/// The GEO scenario's options on a command line (`starcal scenario geo`, `starcal-repro geo`),
/// flattened into each command's arguments.
#[cfg(feature = "clap")]
#[derive(Debug, Clone, clap::Args)]
pub struct GeoScenarioArgs {
    /// Lens prescription (default: seed 000's lens, data/lens/sxg_double_gauss_45.toml,
    /// built into the binary).
    #[arg(long)]
    pub lens: Option<std::path::PathBuf>,
    /// Target stars per frame (paper: 3).
    #[arg(long, allow_negative_numbers = true, default_value_t = 3)]
    pub stars: usize,
    /// Centroid noise, pixels.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.02)]
    pub noise_px: f64,
    /// Keep every n-th frame (1: a frame every 0.5 s, 2881 frames).
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub stride: usize,
}

#[cfg(feature = "clap")]
impl GeoScenarioArgs {
    /// Checks the options ([`crate::options::geo`]).
    pub fn check(&self) -> Result<(), Error> {
        crate::options::geo(self.stars, self.noise_px, self.stride)
    }

    /// The lens (`--lens`, or the bundled one).
    pub fn lens(&self) -> Result<Lens, Error> {
        crate::files::load_lens_arg(self.lens.as_deref())
    }

    /// The files the scenario reads (the lens, if given).
    pub fn inputs(&self) -> Vec<&std::path::Path> {
        self.lens.iter().map(std::path::PathBuf::as_path).collect()
    }

    /// The scenario's settings with these options and the `seed` of the noise.
    pub fn options(&self, seed: u64) -> GeoOptions {
        GeoOptions {
            stars: self.stars,
            noise_px: self.noise_px,
            stride: self.stride,
            seed,
            ..GeoOptions::default()
        }
    }
}

/// Settings of the GEO scenario of seed 000 sec. 5.
#[derive(Debug, Clone, Copy)]
pub struct GeoOptions {
    /// Target stars per frame (the paper: 3).
    pub stars: usize,
    /// Centroid noise, pixels (1-sigma per axis).
    pub noise_px: f64,
    /// Faintest magnitude (Hp).
    pub mag_limit: f64,
    /// Seconds between frames (the paper: 0.5 s).
    pub dt_s: f64,
    /// Keep every `stride`-th frame.
    pub stride: usize,
    /// Random seed of the noise.
    pub seed: u64,
    /// Image the stars through the fitted angle model (exact truth a1..a7, for NEES) instead
    /// of the ray-traced lens.
    pub through_model: bool,
}

impl Default for GeoOptions {
    fn default() -> Self {
        Self {
            stars: 3,
            noise_px: 0.02,
            mag_limit: 6.5,
            dt_s: 0.5,
            stride: 1,
            seed: 2000,
            through_model: false,
        }
    }
}

/// One frame of the scenario.
#[derive(Debug, Clone)]
pub struct GeoFrame {
    /// Time since the start, s.
    pub time_s: f64,
    /// Lens temperature, °C.
    pub temp_c: f64,
    /// True attitude `q_body_from_inertial`.
    pub q: Quaternion,
    /// `(hip, observed pixel, inertial unit vector)` of the target stars.
    pub stars: Vec<(u32, Vec2, Vec3)>,
}

/// The scenario: frames, the true angle-model coefficients and the ground (0 °C) coefficients the
/// filter starts from.
pub struct Geo {
    /// Frames.
    pub frames: Vec<GeoFrame>,
    /// a1..a7 fitted to the lens over 0..-50 °C (the truth the EKF should find).
    pub truth_a: [f64; 7],
    /// a1..a7 fitted at 0 °C without thermal terms (the ground calibration, `x(0)`).
    pub ground_a: [f64; 7],
    /// The angle-model camera with the ground coefficients.
    pub camera: Camera,
}

impl Geo {
    /// The frames as OBS.csv rows (`frame,star,x_px,y_px,ra_deg,dec_deg,temp_c,time_s`).
    pub fn obs_csv(&self) -> String {
        let mut obs = String::from("frame,star,x_px,y_px,ra_deg,dec_deg,temp_c,time_s\n");
        for (k, f) in self.frames.iter().enumerate() {
            for (hip, px, v) in &f.stars {
                let (ra, dec) = starcal_core::vec_to_radec(v);
                let _ = writeln!(
                    obs,
                    "{k},{hip},{:.6},{:.6},{:.9},{:.9},{:.4},{:.3}",
                    px.x,
                    px.y,
                    math::rad2deg(ra),
                    math::rad2deg(dec),
                    f.temp_c,
                    f.time_s
                );
            }
        }
        obs
    }

    /// The frames as observations, exactly as `starcal ekf` reads them from `obs.csv`.
    pub fn observations(&self) -> Result<starcal_core::io::Observations, Error> {
        starcal_core::io::parse_obs(self.obs_csv().as_bytes(), "scenario obs.csv")
    }
}

/// Seed 000 sec. 5: a GEO satellite pitching at 360°/24 h from 10° to 16° with yaw = roll = 10°,
/// a frame every 0.5 s, temperature falling linearly from 0 to -50 °C, the target stars between 3°
/// and 9° from the boresight imaged through the ray-traced lens at the frame's temperature.
pub fn geo_scenario(lens: &Lens, o: &GeoOptions) -> Result<Geo, Error> {
    crate::options::geo(o.stars, o.noise_px, o.stride)?;
    let samples = lens.sample(&fit_alphas(), &fit_temps())?;
    let col = |f: fn(&starcal_core::optics::AngleSample) -> f64| {
        samples.iter().map(f).collect::<Vec<_>>()
    };
    let (truth_a, _) = angle::fit(&col(|s| s.alpha), &col(|s| s.beta), &col(|s| s.t_c), true)?;
    let s0: Vec<_> = samples.iter().filter(|s| s.t_c == 0.0).collect();
    let (ground_a, _) = angle::fit(
        &s0.iter().map(|s| s.alpha).collect::<Vec<_>>(),
        &s0.iter().map(|s| s.beta).collect::<Vec<_>>(),
        &s0.iter().map(|s| s.t_c).collect::<Vec<_>>(),
        false,
    )?;
    let cat = Catalog::bundled()?.brighter_than(o.mag_limit);
    let rate = math::deg2rad(360.0 / 86400.0);
    let span = math::deg2rad(6.0);
    let n_frames = (span / (rate * o.dt_s)).round() as usize + 1;
    let (lo, hi) = (math::cos(math::deg2rad(9.0)), math::cos(math::deg2rad(3.0)));
    let mut rng = Rng::new(o.seed);
    let mut frames = Vec::new();
    for k in (0..n_frames).step_by(o.stride.max(1)) {
        let time_s = k as f64 * o.dt_s;
        // + 0.0 turns the -0.0 of the first frame into 0.0
        let temp_c = -50.0 * k as f64 / (n_frames - 1).max(1) as f64 + 0.0;
        let pitch = math::deg2rad(10.0) + rate * time_s;
        let q = Quaternion::from_ypr(math::deg2rad(10.0), pitch, math::deg2rad(10.0));
        let tl = lens.at(temp_c);
        let model_cam = angle_camera(lens, &truth_a).at_temperature(temp_c);
        let a = q.to_dcm();
        let mut cand: Vec<(f64, u32, Vec3, Vec3)> = cat
            .stars
            .iter()
            .filter_map(|s| {
                let v = s.direction_at(2000.0);
                let w = a * v;
                (w.z >= lo && w.z <= hi).then_some((s.mag, s.hip, v, w))
            })
            .collect();
        cand.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let mut stars = Vec::with_capacity(o.stars);
        for (_, hip, v, w) in cand {
            if stars.len() == o.stars {
                break;
            }
            let px = if o.through_model {
                Some(model_cam.vector_to_pixel(&w)?).filter(|p| model_cam.in_image(p))
            } else {
                lens_pixel(&tl, &w)?
            };
            if let Some(px) = px {
                let noise = Vec2::new(rng.normal(), rng.normal()) * o.noise_px;
                stars.push((hip, px + noise, v));
            }
        }
        if stars.len() < 2 {
            return Err(Error::TooFewStars {
                needed: 2,
                got: stars.len(),
            });
        }
        frames.push(GeoFrame {
            time_s,
            temp_c,
            q,
            stars,
        });
    }
    Ok(Geo {
        frames,
        truth_a,
        ground_a,
        camera: angle_camera(lens, &ground_a),
    })
}

/// Writes the scenario: `DIR/obs.csv` (with `temp_c`, `time_s`), `DIR/camera.toml` (the angle
/// model with the ground coefficients) and `DIR/truth.csv` (true quaternion and a1..a7 per frame).
pub fn write_geo(
    dir: &std::path::Path,
    geo: &Geo,
    o: &GeoOptions,
    lens: &Lens,
) -> Result<(), Error> {
    let obs = format!(
        "# seed 000 GEO scenario: {} frames, {} target stars, centroid noise {} px, lens '{}'\n{}",
        geo.frames.len(),
        o.stars,
        o.noise_px,
        lens.prescription.name,
        geo.obs_csv()
    );
    let mut truth = String::from("frame,time_s,temp_c,q0,q1,q2,q3,a1,a2,a3,a4,a5,a6,a7\n");
    for (k, f) in geo.frames.iter().enumerate() {
        let q = f.q.to_array();
        let _ = write!(
            truth,
            "{k},{:.3},{:.4},{:.15},{:.15},{:.15},{:.15}",
            f.time_s, f.temp_c, q[0], q[1], q[2], q[3]
        );
        for a in geo.truth_a {
            let _ = write!(truth, ",{a:.15e}");
        }
        truth.push('\n');
    }
    let mut cam = format!(
        "# seed 000 star sensor: angle-temperature model, ground coefficients (0 C fit, no thermal terms)\nmodel = \"angle_thermal\"\nwidth = {DETECTOR_PX}\nheight = {DETECTOR_PX}\nfocal_mm = {}\npixel_pitch_um = {}\nx0_px = {}\ny0_px = {}\nnoise_px = {}\nt_ref_c = 0.0\n",
        lens.focal_mm,
        PITCH_MM * 1000.0,
        DETECTOR_PX / 2.0,
        DETECTOR_PX / 2.0,
        o.noise_px.max(0.01)
    );
    for (k, a) in geo.ground_a.iter().enumerate() {
        let _ = writeln!(cam, "a{} = {a:.15e}", k + 1);
    }
    crate::files::write_file(&dir.join("obs.csv"), &obs)?;
    crate::files::write_file(&dir.join("truth.csv"), &truth)?;
    crate::files::write_file(&dir.join("camera.toml"), &cam)?;
    Ok(())
}
