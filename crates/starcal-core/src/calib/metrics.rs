//! Accuracy metrics of a calibration: the interstar-angle statistic (seed 001 eq. 19) and pixel
//! residuals (eq. 20).
//!
//! **Interstar angles.** For stars `i, j` of one frame, `χ = ∠(S_i, S_j)` from the camera model and
//! `γ = ∠(V_i, V_j)` from the catalog. Two statistics are reported:
//! - `delta_r_arcsec`: the plain RMS of `χ - γ` over all pairs `i < j` (of all frames);
//! - `delta_r_eq19_arcsec`: eq. 19 as printed, `ΔR = (1/√N) sqrt(2/(N(N+1)) ΣΣ (χ - γ)²)`,
//!   with the double sum over pairs `i < j`. Read literally (all ordered `i, j`) the sum counts each
//!   pair twice and `ΔR` is `√2` larger; the ZY-3 figures of the paper (2.376") are reproduced
//!   only with `i < j` (see the README's validation section). For several frames the per-frame
//!   values are combined as an RMS weighted by pairs.
//!
//! **Pixel residuals** (eq. 20): `Δ = x' - x`, where `x'` is the projection of the catalog
//! direction through the attitude and camera, `x` the observed (or, in simulation, a reference)
//! pixel.

use super::Frame;
use crate::{math, Camera, Components, Error, Quaternion, Vec2, Vec3, ARCSEC_PER_RAD};
use alloc::vec::Vec;

/// Accuracy figures of a camera + attitudes on a set of frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Metrics {
    /// RMS of the interstar-angle error over all star pairs, arc-seconds.
    pub delta_r_arcsec: f64,
    /// Seed 001 eq. 19 with the double sum over `i < j`, arc-seconds.
    pub delta_r_eq19_arcsec: f64,
    /// RMS length of the 2-D pixel residual, pixels.
    pub rms_px: f64,
    /// Mean `|Δx|`, pixels.
    pub mean_abs_x_px: f64,
    /// Mean `|Δy|`, pixels.
    pub mean_abs_y_px: f64,
    /// Max `|Δx|`, pixels.
    pub max_abs_x_px: f64,
    /// Max `|Δy|`, pixels.
    pub max_abs_y_px: f64,
    /// Stars used.
    pub n_stars: usize,
    /// Stars whose catalog direction the camera could not image (left out of the pixel
    /// residuals; a camera whose distortion folds inside the field, or wrong identifications).
    pub n_unimaged: usize,
    /// Star pairs used.
    pub n_pairs: usize,
}

/// One star's pixel residual (eq. 20).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Residual {
    /// Frame index (position in the input).
    pub frame: usize,
    /// Star index within the frame.
    pub star: usize,
    /// Observed pixel.
    pub observed: Vec2,
    /// Predicted pixel `x'`.
    pub predicted: Vec2,
    /// `x' - x`.
    pub delta: Vec2,
}

/// Frames with more stars than this use a sample of their pairs in [`interstar_errors`].
pub const ALL_PAIRS_MAX_STARS: usize = 2000;
/// Partners of each star in the pair sample of a large frame.
pub const SAMPLED_PARTNERS: usize = 64;

/// The pairs `(i, j)`, `i != j`, of a frame of `n` stars: every pair `i < j` up to
/// [`ALL_PAIRS_MAX_STARS`] stars, else each star with [`SAMPLED_PARTNERS`] partners spread evenly
/// over the frame (so a frame of 10⁵ stars costs 6.4 × 10⁶ pairs instead of 5 × 10⁹).
pub fn pairs(n: usize) -> impl Iterator<Item = (usize, usize)> {
    let stride = partner_stride(n);
    (0..n).flat_map(move |i| {
        let (all, some) = match stride {
            None => (Some((i + 1..n).map(move |j| (i, j))), None),
            Some(s) => (
                None,
                Some((1..=SAMPLED_PARTNERS).map(move |k| (i, (i + k * s) % n))),
            ),
        };
        all.into_iter().flatten().chain(some.into_iter().flatten())
    })
}

/// The spacing `s` of the partners `i + k s (mod n)`, `k = 1..=`[`SAMPLED_PARTNERS`], of each
/// star of a frame of `n` stars whose pairs are sampled; `None` when every pair is taken.
fn partner_stride(n: usize) -> Option<usize> {
    (n > ALL_PAIRS_MAX_STARS).then(|| (n - 1) / SAMPLED_PARTNERS)
}

/// Stars of a sampled frame whose pair angles [`pair_angles`] computes together: their
/// [`SAMPLED_PARTNERS`] angles each fill a 16 kB block, which stays in the level-1 cache.
const PAIR_BLOCK: usize = 32;

/// The angles `∠(d_i, d_j)` of the pairs [`pairs`]`(d.len())` in that order, handed to
/// `f(index, angles)` a run of consecutive pairs at a time (`index`: the first one's, counting
/// the pairs from 0): the same values as `angle_between(&d[i], &d[j])` in a loop over [`pairs`]
/// (computed by the crate's `Components`, the directions by component).
///
/// Every pair `i < j` walks `d` in order. In a sampled frame the partners `j = i + k s (mod n)`
/// of consecutive stars lie `s` apart for each `k`: taken star by star (`k` inner) each pair
/// loads a direction from another part of the frame, which for 10⁵ stars (2.4 MB of
/// directions) misses the cache at about every third pair, half of the time of the interstar
/// statistics. Here a block of `PAIR_BLOCK` (32) stars is taken partner by partner (`k` outer,
/// the stars inner, so each `k` reads a run of consecutive directions) into a buffer that is
/// then handed out star by star: the order of the angles, and so any sum `f` forms over them,
/// is that of [`pairs`].
pub fn pair_angles(d: &[Vec3], mut f: impl FnMut(usize, &[f64])) {
    let n = d.len();
    let mut buf = [0.0; PAIR_BLOCK * SAMPLED_PARTNERS];
    let comp = Components::of(d);
    let Some(stride) = partner_stride(n) else {
        let mut idx = 0;
        for (i, a) in d.iter().enumerate() {
            let mut j = i + 1;
            while j < n {
                let out = &mut buf[..(n - j).min(PAIR_BLOCK * SAMPLED_PARTNERS)];
                comp.angles_from(out, a, j);
                f(idx, out);
                idx += out.len();
                j += out.len();
            }
        }
        return;
    };
    let mut col = [0.0; PAIR_BLOCK];
    let mut i0 = 0;
    while i0 < n {
        let m = PAIR_BLOCK.min(n - i0);
        for k in 1..=SAMPLED_PARTNERS {
            // i + k s < 2n: k s <= n - 1
            comp.angles_offset(&mut col[..m], i0, k * stride);
            for (r, &x) in col[..m].iter().enumerate() {
                buf[r * SAMPLED_PARTNERS + k - 1] = x;
            }
        }
        f(i0 * SAMPLED_PARTNERS, &buf[..m * SAMPLED_PARTNERS]);
        i0 += m;
    }
}

/// The median, over pairs of the frame's first 12 stars, of the catalog's interstar separation
/// over the image's through `camera`: 1 for a consistent frame, 1/57.3 for a catalog given in
/// radians where degrees were meant. Separations are chords `|a - b|` of the unit vectors, which
/// differ from the angles by under 0.5 % up to 20 degrees, immaterial for a units check (and
/// each star's direction is computed once, so the check costs well under a microsecond for a
/// frame). `None` for frames of fewer than three stars.
pub fn scale_ratio(camera: &Camera, frame: &Frame) -> Option<f64> {
    const TAKE: usize = 12;
    if frame.stars.len() < 3 {
        return None;
    }
    let cam = frame.camera(camera);
    let mut body = [None; TAKE];
    for (b, s) in body.iter_mut().zip(&frame.stars) {
        *b = cam.pixel_to_vector(&s.px).ok();
    }
    let take = &frame.stars[..frame.stars.len().min(TAKE)];
    let mut ratios = [0.0; TAKE * (TAKE - 1) / 2];
    let mut n = 0;
    for (a, si) in take.iter().enumerate() {
        for (b, sj) in take.iter().enumerate().skip(a + 1) {
            let (Some(bi), Some(bj)) = (body[a], body[b]) else {
                continue;
            };
            let img = (bi - bj).norm();
            let cat = (si.inertial - sj.inertial).norm();
            if img > 1e-9 && cat.is_finite() {
                ratios[n] = cat / img;
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let r = &mut ratios[..n];
    let (_, m, _) = r.select_nth_unstable_by(n / 2, f64::total_cmp);
    Some(*m)
}

/// How far a frame's [`scale_ratio`] may stray from 1 (as a factor either way) before the units
/// checks of the OBS reader and of [`super::Grouped`] call the catalog and the image
/// inconsistent.
pub(crate) const SCALE_BAND: f64 = 1.5;

/// The frame's [`scale_ratio`] when it is outside `(1 / SCALE_BAND, SCALE_BAND)`: the one test of
/// both units checks.
pub(crate) fn scale_mismatch(camera: &Camera, frame: &Frame) -> Option<f64> {
    scale_ratio(camera, frame).filter(|m| !(*m > 1.0 / SCALE_BAND && *m < SCALE_BAND))
}

/// Interstar-angle errors `χ - γ` (radians) of every pair `i < j` of each frame (of a sample of
/// pairs for frames of more than [`ALL_PAIRS_MAX_STARS`] stars, see [`pairs`]).
pub fn interstar_errors(camera: &Camera, frames: &[Frame]) -> Result<Vec<Vec<f64>>, Error> {
    let mut out = Vec::with_capacity(frames.len());
    for fr in frames {
        let cam = fr.camera(camera);
        let s: Vec<_> = fr
            .stars
            .iter()
            .map(|o| cam.pixel_to_vector(&o.px))
            .collect::<Result<_, _>>()?;
        let mut e = Vec::new();
        pair_angles(&s, |_, chi| e.extend_from_slice(chi));
        let v: Vec<_> = fr.stars.iter().map(|o| o.inertial).collect();
        pair_angles(&v, |k, gamma| {
            for (x, g) in e.iter_mut().skip(k).zip(gamma) {
                *x -= g;
            }
        });
        out.push(e);
    }
    Ok(out)
}

/// What an [`Error::Star`] says of a star whose catalog direction the camera cannot image.
pub const OFF_FIELD: &str = "its catalog direction does not reach the detector through the camera (a wrong identification, or a calibration that one spoiled)";

/// Pixel residuals of every star: catalog directions projected through `attitudes` and `camera`,
/// against `reference` pixels (`None`: the observed pixels of `frames`). A star whose catalog
/// direction the camera cannot image is an [`Error::Star`] naming it.
pub fn residuals(
    camera: &Camera,
    frames: &[Frame],
    attitudes: &[Quaternion],
    reference: Option<&[Vec<Vec2>]>,
) -> Result<Vec<Residual>, Error> {
    let (res, _) = residuals_with(camera, frames, attitudes, reference, false)?;
    Ok(res)
}

/// [`residuals`] of the stars the camera can image, with the number it cannot.
pub fn imaged_residuals(
    camera: &Camera,
    frames: &[Frame],
    attitudes: &[Quaternion],
    reference: Option<&[Vec<Vec2>]>,
) -> Result<(Vec<Residual>, usize), Error> {
    residuals_with(camera, frames, attitudes, reference, true)
}

fn residuals_with(
    camera: &Camera,
    frames: &[Frame],
    attitudes: &[Quaternion],
    reference: Option<&[Vec<Vec2>]>,
    skip_unimaged: bool,
) -> Result<(Vec<Residual>, usize), Error> {
    if attitudes.len() != frames.len() {
        return Err(Error::LengthMismatch {
            expected: frames.len(),
            got: attitudes.len(),
        });
    }
    let mut out = Vec::new();
    let mut unimaged = 0;
    for (f, (fr, q)) in frames.iter().zip(attitudes).enumerate() {
        let cam = fr.camera(camera);
        let a = q.to_dcm();
        for (i, s) in fr.stars.iter().enumerate() {
            let obs = match reference {
                Some(r) => *r
                    .get(f)
                    .and_then(|v| v.get(i))
                    .ok_or(Error::LengthMismatch {
                        expected: fr.stars.len(),
                        got: r.get(f).map_or(0, Vec::len),
                    })?,
                None => s.px,
            };
            let pred = match cam.vector_to_pixel(&(a * s.inertial)) {
                Ok(p) => p,
                Err(_) if skip_unimaged => {
                    unimaged += 1;
                    continue;
                }
                Err(_) => {
                    return Err(Error::Star {
                        frame: f,
                        star: i,
                        what: OFF_FIELD,
                    })
                }
            };
            out.push(Residual {
                frame: f,
                star: i,
                observed: obs,
                predicted: pred,
                delta: pred - obs,
            });
        }
    }
    Ok((out, unimaged))
}

/// All metrics of `camera` with `attitudes` on `frames`; pixel residuals against `reference`
/// pixels when given (e.g. the noise-free positions of a simulation), else against the observed.
pub fn metrics(
    camera: &Camera,
    frames: &[Frame],
    attitudes: &[Quaternion],
    reference: Option<&[Vec<Vec2>]>,
) -> Result<Metrics, Error> {
    let (res, n_unimaged) = imaged_residuals(camera, frames, attitudes, reference)?;
    let mut m = Metrics {
        n_unimaged,
        ..Metrics::default()
    };
    let n = res.len().max(1) as f64;
    let mut ss = 0.0;
    for r in &res {
        let (dx, dy) = (math::abs(r.delta.x), math::abs(r.delta.y));
        m.mean_abs_x_px += dx / n;
        m.mean_abs_y_px += dy / n;
        m.max_abs_x_px = m.max_abs_x_px.max(dx);
        m.max_abs_y_px = m.max_abs_y_px.max(dy);
        ss += r.delta.dot(&r.delta);
    }
    m.rms_px = math::sqrt(ss / n);
    m.n_stars = res.len();
    let errs = interstar_errors(camera, frames)?;
    let (mut sum_all, mut eq19_w) = (0.0, 0.0);
    for (fr, e) in frames.iter().zip(&errs) {
        let nn = fr.stars.len() as f64;
        let mut s: f64 = e.iter().map(|x| x * x).sum();
        let mut n_pairs = e.len();
        if fr.stars.len() > ALL_PAIRS_MAX_STARS && !e.is_empty() {
            // a sample of the pairs: scale its mean square to all of them
            n_pairs = fr.stars.len() * (fr.stars.len() - 1) / 2;
            s *= n_pairs as f64 / e.len() as f64;
        }
        sum_all += s;
        m.n_pairs += n_pairs;
        let eq19 = (1.0 / math::sqrt(nn)) * math::sqrt(2.0 / (nn * (nn + 1.0)) * s);
        eq19_w += eq19 * eq19 * n_pairs as f64;
    }
    if m.n_pairs > 0 {
        m.delta_r_arcsec = math::sqrt(sum_all / m.n_pairs as f64) * ARCSEC_PER_RAD;
        m.delta_r_eq19_arcsec = math::sqrt(eq19_w / m.n_pairs as f64) * ARCSEC_PER_RAD;
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::angle_between;

    /// `n` unit directions scattered over a cap of about 10 degrees.
    fn dirs(n: usize) -> Vec<Vec3> {
        (0..n)
            .map(|i| {
                let (a, b) = (i as f64 * 0.618_034, i as f64 * 0.414_214);
                let (x, y) = (0.1 * math::sin(a * 7.0), 0.1 * math::cos(b * 5.0));
                Vec3::new(x, y, 1.0).normalize()
            })
            .collect()
    }

    #[test]
    fn pair_angles_are_the_angles_of_the_pairs_in_their_order() {
        // all pairs, a sampled frame, and a sampled frame whose last block is short
        for n in [2, 10, ALL_PAIRS_MAX_STARS + 1, 3 * PAIR_BLOCK * 41 + 7] {
            let d = dirs(n);
            let want: Vec<f64> = pairs(n).map(|(i, j)| angle_between(&d[i], &d[j])).collect();
            let mut got = Vec::new();
            pair_angles(&d, |k, a| {
                assert_eq!(k, got.len(), "n = {n}: the pairs come in order");
                got.extend_from_slice(a);
            });
            assert_eq!(got.len(), want.len(), "n = {n}");
            assert!(
                got.iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "n = {n}: the same bits"
            );
        }
    }
}
