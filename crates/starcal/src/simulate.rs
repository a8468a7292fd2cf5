//! Simulated observations (`starcal simulate`): random attitudes over the bundled Hipparcos-2
//! catalog or a synthetic sky, the camera's carried effects applied to the pixels
//! ([`starcal_core::sim::simulate`]), written as an OBS.csv and a truth CSV.

use starcal_core::sim::{Rng, SimOptions, Sky};
use starcal_core::{math, Camera, Error};
use std::fmt::Write as _;

/// `starcal simulate` output: the OBS.csv text and the truth CSV text.
pub fn simulate_csv(
    camera: &Camera,
    effects: Option<&starcal_core::diagnose::carried::Carried>,
    sky: Sky<'_>,
    opts: &SimOptions,
    frames: usize,
    stars: usize,
    seed: u64,
) -> Result<(String, String), Error> {
    let mut rng = Rng::new(seed);
    let sim = starcal_core::sim::simulate(camera, effects, sky, opts, frames, stars, &mut rng)?;
    // frames at the effects' reference temperature and time, written when an effect needs them
    let (temp_c, time_s) = effects.map_or(
        (None, None),
        starcal_core::diagnose::carried::Carried::simulation_conditions,
    );
    let mut header = String::from("frame,star,x_px,y_px,ra_deg,dec_deg,mag");
    if temp_c.is_some() {
        header.push_str(",temp_c");
    }
    if time_s.is_some() {
        header.push_str(",time_s");
    }
    let carried = effects.map_or(String::new(), |e| {
        format!(", the camera's effects {}", e.names().join(" + "))
    });
    let what = match sky {
        Sky::Catalog(_) => "",
        Sky::Synthetic => ", synthetic stars numbered per frame",
    };
    let mut csv = format!(
        "# simulated by starcal (seed {seed}, noise {} px, Hp <= {}, epoch {}{carried}{what})\n{header}\n",
        opts.noise_px, opts.mag_limit, opts.epoch
    );
    let mut tcsv = String::from("frame,star,x_true_px,y_true_px,q0,q1,q2,q3\n");
    for (f, (q, st)) in sim.iter().enumerate() {
        for s in st {
            let (ra, dec) = starcal_core::vec_to_radec(&s.inertial);
            let _ = write!(
                csv,
                "{f},{},{:.6},{:.6},{:.9},{:.9},{:.3}",
                s.hip,
                s.observed_px.x,
                s.observed_px.y,
                math::rad2deg(ra),
                math::rad2deg(dec),
                s.mag
            );
            if let Some(t) = temp_c {
                let _ = write!(csv, ",{t}");
            }
            if let Some(t) = time_s {
                let _ = write!(csv, ",{t}");
            }
            csv.push('\n');
            let _ = writeln!(
                tcsv,
                "{f},{},{:.9},{:.9},{:.15},{:.15},{:.15},{:.15}",
                s.hip, s.true_px.x, s.true_px.y, q.w, q.x, q.y, q.z
            );
        }
    }
    Ok((csv, tcsv))
}
