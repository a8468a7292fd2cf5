use super::*;
use crate::catalog::Catalog;
use crate::sim::{random_frame, Rng, SimOptions};
use crate::Model;

fn truth() -> Camera {
    Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3)
        .with(Param::K1, 3e-8)
        .with(Param::K2, 1e-13)
        .with(Param::K3, 1e-20)
}

fn nominal() -> Camera {
    Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3)
}

fn frames(
    cam: &Camera,
    n_frames: usize,
    n_stars: usize,
    noise: f64,
    seed: u64,
) -> (Vec<Frame>, Vec<Quaternion>) {
    let cat = Catalog::bundled().unwrap_or_default();
    let mut rng = Rng::new(seed);
    let opts = SimOptions {
        mag_limit: 7.0,
        noise_px: noise,
        max_stars: Some(n_stars),
        ..SimOptions::default()
    };
    let mut out = Vec::new();
    let mut qs = Vec::new();
    for _ in 0..n_frames {
        let (q, stars) = random_frame(cam, &cat, &opts, n_stars, &mut rng)
            .unwrap_or((Quaternion::IDENTITY, Vec::new()));
        out.push(crate::sim::to_frame(&stars, true));
        qs.push(q);
    }
    (out, qs)
}

fn ok<T>(r: Result<T, Error>) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("unexpected error: {e}"),
    }
}

#[test]
fn noise_free_single_frame_recovers_truth() {
    let t = truth();
    let (fr, qs) = frames(&t, 1, 18, 0.0, 11);
    for formulation in [Formulation::Rodrigues, Formulation::Euler] {
        for solver in [Solver::GaussNewton, Solver::LevenbergMarquardt] {
            let mut o = CalibOptions::all_free(&nominal());
            o.formulation = formulation;
            o.solver = solver;
            o.tolerance = 1e-9;
            let r = ok(calibrate(&nominal(), &fr, &o));
            assert!(r.converged, "{formulation:?} {solver:?}");
            assert!(
                (r.camera.fx() - 2886.5).abs() < 1e-5,
                "{formulation:?} {solver:?}: f = {}",
                r.camera.fx()
            );
            assert!((r.camera.get(Param::X0) - 512.0).abs() < 1e-5);
            assert!((r.camera.get(Param::K1) - 3e-8).abs() < 1e-12);
            assert!(r.attitudes[0].angle_to(qs[0]) * crate::ARCSEC_PER_RAD < 1e-4);
            let m = ok(metrics(&r.camera, &fr, &r.attitudes, None));
            assert!(m.delta_r_arcsec < 1e-4 && m.rms_px < 1e-5, "{m:?}");
        }
    }
}

#[test]
fn multi_frame_with_noise_is_consistent() {
    let t = truth();
    let (fr, qs) = frames(&t, 8, 25, 0.05, 12);
    let r = ok(calibrate(
        &nominal(),
        &fr,
        &CalibOptions::all_free(&nominal()),
    ));
    assert!(r.converged);
    for (i, p) in r.free.iter().enumerate() {
        let err = r.camera.get(*p) - t.get(*p);
        assert!(
            err.abs() < 5.0 * r.sigma[i],
            "{p:?}: err {err} sigma {}",
            r.sigma[i]
        );
    }
    // noise estimate ≈ 0.05 px / f in radians
    let s_px = r.sigma0 * 2886.5;
    assert!((s_px - 0.05).abs() < 0.01, "{s_px}");
    for (i, (q, qt)) in r.attitudes.iter().zip(&qs).enumerate() {
        let e = q.error_angles(*qt) * crate::ARCSEC_PER_RAD;
        let s = r.attitude_sigma_arcsec[i];
        for k in 0..3 {
            assert!(
                e[k].abs() < 5.0 * s[k],
                "frame {i} axis {k}: err {} sigma {}",
                e[k],
                s[k]
            );
        }
    }
    // correlation matrix: unit diagonal, symmetric
    let n = r.free.len();
    for i in 0..n {
        assert!((r.correlation[i * n + i] - 1.0).abs() < 1e-12);
        for j in 0..n {
            assert!((r.correlation[i * n + j] - r.correlation[j * n + i]).abs() < 1e-12);
        }
    }
}

#[test]
fn fixed_parameters_stay_fixed() {
    let t = truth();
    let (fr, _) = frames(&t, 2, 20, 0.02, 13);
    let o = CalibOptions::all_free(&nominal())
        .fix(Param::K3)
        .fix(Param::X0);
    let r = ok(calibrate(&nominal(), &fr, &o));
    assert_eq!(r.camera.get(Param::K3), 0.0);
    assert_eq!(r.camera.get(Param::X0), 512.0);
    assert!(!r.free.contains(&Param::K3));
}

#[test]
fn attitude_only_matches_quest() {
    let t = truth();
    let (fr, _) = frames(&t, 1, 15, 0.05, 14);
    let r = ok(calibrate(&t, &fr, &CalibOptions::attitude_only()));
    let q0 = ok(initial_attitudes(&t, &fr))[0];
    assert!(r.attitudes[0].angle_to(q0) * crate::ARCSEC_PER_RAD < 0.1);
    assert_eq!(r.camera, t);
}

#[test]
fn too_few_stars_is_an_error() {
    let t = truth();
    let (mut fr, _) = frames(&t, 1, 18, 0.05, 15);
    fr[0].stars.truncate(4); // 8 equations for 9 unknowns
    assert!(matches!(
        calibrate(&nominal(), &fr, &CalibOptions::all_free(&nominal())),
        Err(Error::TooFewStars { .. })
    ));
}

#[test]
fn works_near_180_degree_rotations() {
    // A QUEST attitude near 180° about any axis is no problem for the relative parameterisation.
    let t = truth();
    let (fr, qs) = frames(&t, 6, 18, 0.0, 16);
    let r = ok(calibrate(
        &nominal(),
        &fr,
        &CalibOptions::all_free(&nominal()),
    ));
    for (q, qt) in r.attitudes.iter().zip(&qs) {
        assert!(q.angle_to(*qt) < 1e-8);
    }
}

#[test]
fn angle_thermal_model_plugs_into_calibration() {
    let a_true = [0.45, -0.02, 1.0012, 3e-12, 2e-10, -2e-6, -5e-5];
    let mut truth = Camera::new(1024.0, 1024.0, 3000.0, 512.0, 512.0, Model::AngleThermal);
    for (k, p) in Param::ANGLE.iter().enumerate() {
        truth.set(*p, a_true[k]);
    }
    let cat = Catalog::bundled().unwrap();
    let mut rng = Rng::new(31);
    let opts = SimOptions {
        mag_limit: 7.0,
        noise_px: 0.02,
        max_stars: Some(25),
        ..SimOptions::default()
    };
    let mut frames = Vec::new();
    for k in 0..24 {
        let t = -50.0 * f64::from(k) / 23.0;
        let (_, stars) = random_frame(&truth.at_temperature(t), &cat, &opts, 25, &mut rng).unwrap();
        let mut f = crate::sim::to_frame(&stars, true);
        f.temp_c = Some(t);
        frames.push(f);
    }
    let nominal = Camera::new(1024.0, 1024.0, 3000.0, 512.0, 512.0, Model::AngleThermal);
    let mut o = CalibOptions::all_free(&nominal);
    assert!(!o.free[Param::A4.index()] && o.free[Param::A1.index()] && !o.free[Param::F.index()]);
    for p in [Param::A4, Param::A5, Param::A6] {
        o.free[p.index()] = true;
    }
    let r = ok(calibrate(&nominal, &frames, &o));
    assert!(r.converged);
    for (i, p) in r.free.iter().enumerate() {
        let err = r.camera.get(*p) - truth.get(*p);
        assert!(
            err.abs() < 5.0 * r.sigma[i],
            "{p:?}: {} vs {} (sigma {})",
            r.camera.get(*p),
            truth.get(*p),
            r.sigma[i]
        );
    }
    let m = ok(metrics(&r.camera, &frames, &r.attitudes, None));
    assert!(m.rms_px < 0.04, "{m:?}");
}

proptest::proptest! {
    /// `RodriguesColumns` leaves out only the terms with a zero factor: its dots and Gram matrix
    /// equal the full three-term dots with the columns (to the bit, but for the sign of a zero),
    /// also where a product vanishes.
    #[test]
    fn rodrigues_columns_are_the_full_dots(
        s in proptest::array::uniform3(-2.0f64..2.0),
        x in proptest::array::uniform3(-1e3f64..1e3),
        zero in 0usize..7,
    ) {
        let mut s = Vec3::from(s);
        let mut x = Vec3::from(x);
        if zero < 3 {
            s[zero] = 0.0;
        } else if zero < 6 {
            x[zero - 3] = 0.0;
        }
        let cols = [
            Vec3::new(0.0, s.z, -s.y),
            Vec3::new(s.z, 0.0, -s.x),
            Vec3::new(s.y, -s.x, 0.0),
        ];
        let rod = RodriguesColumns(s);
        let (dots, gram) = (rod.dots(&x), rod.gram());
        for c in 0..3 {
            proptest::prop_assert_eq!(dots[c], x.dot(&cols[c]));
            for k in 0..=c {
                proptest::prop_assert_eq!(gram[c][k], cols[c].dot(&cols[k]));
            }
        }
    }
}
