//! The EKF over a sequence of frames in one call, with an in-place output (as adskalman's
//! `filter_inplace`): the caller owns the stars, the frames' spans and the output slots, so the
//! loop allocates nothing and a front end (the CLI's `ekf`, Python's `update_batch`) does not
//! write it again.

use super::{Ekf, EkfStar, UpdateReport, NX};
use crate::{Camera, Error};

/// One frame of a sequence: its stars are `stars[start..end]` of the slice given to
/// [`Ekf::filter_inplace`], observed at `temp_c`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameSpan {
    /// First star of the frame.
    pub start: usize,
    /// One past the frame's last star.
    pub end: usize,
    /// Temperature of the frame, °C.
    pub temp_c: f64,
}

/// What [`Ekf::filter_inplace`] writes for each frame: the update's report and the estimate
/// after it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameEstimate {
    /// What the update did.
    pub report: UpdateReport,
    /// Estimate `a1..a7` after the frame.
    pub x: [f64; NX],
    /// Its 1-sigma ([`Ekf::sigma`]).
    pub sigma: [f64; NX],
    /// Its covariance ([`Ekf::covariance`]).
    pub covariance: [[f64; NX]; NX],
}

/// A frame of [`Ekf::filter_inplace`] that failed: its index in the sequence and the error.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameError {
    /// Index of the frame in the sequence.
    pub frame: usize,
    /// Why its update failed.
    pub error: Error,
}

impl<const N: usize> Ekf<N> {
    /// Runs [`Ekf::update_many`] over `frames` in order, writing each frame's report and
    /// estimate into the slot of `out` with the same index. `out` must have a slot per frame
    /// and every span must lie within `stars` (checked first; nothing is run otherwise). At
    /// the first frame that fails, returns its index with the error: the filter is as after
    /// the frames before it, whose slots are written; the later slots are left as they were.
    pub fn filter_inplace(
        &mut self,
        camera: &Camera,
        stars: &[EkfStar],
        frames: &[FrameSpan],
        out: &mut [FrameEstimate],
    ) -> Result<(), FrameError> {
        if out.len() != frames.len() {
            return Err(FrameError {
                frame: 0,
                error: Error::LengthMismatch {
                    expected: frames.len(),
                    got: out.len(),
                },
            });
        }
        if let Some(k) = frames
            .iter()
            .position(|f| f.start > f.end || f.end > stars.len())
        {
            return Err(FrameError {
                frame: k,
                error: Error::InvalidParameter {
                    name: "frames",
                    reason: "a frame's span of stars lies outside the stars given",
                },
            });
        }
        for (k, (f, slot)) in frames.iter().zip(out.iter_mut()).enumerate() {
            let report = self
                .update_many(camera, &stars[f.start..f.end], f.temp_c)
                .map_err(|error| FrameError { frame: k, error })?;
            // one covariance for both (the information form's is an inverse)
            let p = self.p_scaled();
            *slot = FrameEstimate {
                report,
                x: self.x,
                sigma: self.sigma_of(&p),
                covariance: self.unscaled_covariance(&p),
            };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::EkfConfig;
    use super::*;
    use crate::{Model, Param, Vec2};

    const X0: [f64; NX] = [1e-4, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0];

    fn camera() -> Camera {
        let mut c = Camera::new(2048.0, 2048.0, 2000.0, 1024.0, 1024.0, Model::AngleThermal);
        for (p, v) in Param::ANGLE.iter().zip([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]) {
            c.set(*p, v);
        }
        c
    }

    /// Appends a frame of `n` stars to `stars[..*len]`: pixels on a spiral and their
    /// directions through `c` itself.
    fn push_frame(c: &Camera, n: usize, phase: f64, stars: &mut [EkfStar], len: &mut usize) {
        for i in 0..n {
            let t = phase + i as f64 * core::f64::consts::TAU / n as f64;
            let r = 300.0 + 40.0 * i as f64;
            let px = Vec2::new(1024.0 + r * t.cos(), 1024.0 + r * t.sin());
            stars[*len] = EkfStar {
                px,
                inertial: c.pixel_to_vector(&px).unwrap(),
            };
            *len += 1;
        }
    }

    #[test]
    fn the_sequence_in_one_call_is_the_updates_one_by_one() {
        let c = camera();
        let (mut stars, mut len) = ([EkfStar::default(); 64], 0);
        let mut spans = [FrameSpan::default(); 6];
        for (k, span) in spans.iter_mut().enumerate() {
            let start = len;
            push_frame(&c, 5 + k, 0.3 * k as f64, &mut stars, &mut len);
            *span = FrameSpan {
                start,
                end: len,
                temp_c: -5.0 * k as f64,
            };
        }
        let mut a = Ekf::<8>::new(X0, EkfConfig::default()).unwrap();
        let mut b = a.clone();
        let mut out = [FrameEstimate::default(); 6];
        a.filter_inplace(&c, &stars[..len], &spans, &mut out)
            .unwrap();
        for (f, o) in spans.iter().zip(&out) {
            let r = b.update_many(&c, &stars[f.start..f.end], f.temp_c).unwrap();
            assert_eq!(o.report, r);
            assert_eq!(o.x, b.x);
            assert_eq!(o.sigma, b.sigma());
            assert_eq!(o.covariance, b.covariance());
        }
        assert_eq!(a, b);
    }

    #[test]
    fn a_failed_frame_is_named_and_the_frames_before_it_stay_applied() {
        let c = camera();
        let (mut stars, mut len) = ([EkfStar::default(); 8], 0);
        push_frame(&c, 6, 0.0, &mut stars, &mut len);
        push_frame(&c, 1, 0.5, &mut stars, &mut len);
        let spans = [
            FrameSpan {
                start: 0,
                end: 6,
                temp_c: 0.0,
            },
            FrameSpan {
                start: 6,
                end: 7,
                temp_c: 0.0,
            },
        ];
        let mut f = Ekf::<8>::new(X0, EkfConfig::default()).unwrap();
        let mut out = [FrameEstimate::default(); 2];
        let e = f
            .filter_inplace(&c, &stars[..len], &spans, &mut out)
            .unwrap_err();
        assert_eq!(e.frame, 1);
        assert!(matches!(e.error, Error::TooFewStars { .. }));
        assert_eq!(f.frames, 1);
        assert_eq!(out[0].x, f.x);
        assert_eq!(out[1], FrameEstimate::default());
        // a span outside the stars, or too few slots: refused before any update
        let bad = [FrameSpan {
            start: 0,
            end: 9,
            temp_c: 0.0,
        }];
        let mut one = [FrameEstimate::default(); 1];
        assert!(f.filter_inplace(&c, &stars[..len], &bad, &mut one).is_err());
        assert!(f
            .filter_inplace(&c, &stars[..len], &spans, &mut one)
            .is_err());
        assert_eq!(f.frames, 1);
    }
}
