//! Screening of wrong identifications by interstar-angle voting, without heap.
//!
//! A rigid rotation preserves every angle between two stars, so a correctly identified star
//! agrees with the catalog on its angles to (almost) every other correct star, while a wrongly
//! identified one disagrees with all of them. With a pair error `e_ij ≥ 0` (for instance the
//! relative interstar-angle error `|θ_body - θ_catalog| / θ_catalog`, or an EKF pair's normalised
//! innovation), star `i` scores the median of its pair errors,
//!
//! ```text
//! s_i = median_j e_ij,      outlier  ⇔  s_i > max(floor, factor · median_k s_k),
//! ```
//!
//! which holds every correct star below the threshold as long as fewer than half of the stars
//! are wrong (its median partner is then correct), whatever a common scale error of an
//! uncalibrated camera adds to all pairs alike. This is the angle-consistency check of star
//! identification (e.g. Liebe, IEEE AES Magazine 7(6), 1992) in a form that needs no tolerance
//! tuned to the camera. Frames of fewer than four stars are not screened (two partners cannot
//! outvote one). For very large frames each star votes with at most [`MAX_PARTNERS`] partners
//! spread evenly over the frame, so the cost stays `O(n)`.

/// Most partners a star is compared with.
pub const MAX_PARTNERS: usize = 63;

/// Most stars whose partners [`partner_scores`] takes together: the longest [`Column`].
pub(crate) const PARTNER_BLOCK: usize = 256;

/// The pairs of one partner offset `k` over consecutive stars `i0, i0 + 1, ...` of a frame of
/// `n` stars: pair `a` is `(i0 + a, (i0 + a + k) mod n)`. [`partner_scores`] asks for the errors
/// of a column of pairs at a time, so that a screen whose error is costly can compute a
/// column's errors together (the interstar angles of [`super::screen_pairs`], in batches).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Column {
    i0: usize,
    k: usize,
    n: usize,
}

impl Column {
    /// The column's first star `i0` and its partner offset `k`.
    #[cfg(feature = "alloc")]
    pub(crate) fn start(&self) -> (usize, usize) {
        (self.i0, self.k)
    }

    /// Pair `a` of the column (`(i + k) mod n` without a division).
    #[inline]
    pub(crate) fn pair(&self, a: usize) -> (usize, usize) {
        let i = self.i0 + a;
        (
            i,
            if i + self.k >= self.n {
                i + self.k - self.n
            } else {
                i + self.k
            },
        )
    }
}

/// Median of `v` (reordered in place; the lower middle element for an even count).
fn median(v: &mut [f64]) -> f64 {
    let mid = (v.len() - 1) / 2;
    // the element a sort would put in the middle, found without sorting the rest
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// Flags the outliers among `n` stars from the pair errors `err(i, j)` (symmetric, finite, ≥ 0;
/// a non-finite error counts as infinite). `scratch` and `scores` need at least
/// `min(n, MAX_PARTNERS + 1)` and `n` elements, `out` at least `n`. Returns the number flagged.
pub fn screen(
    n: usize,
    err: impl Fn(usize, usize) -> f64,
    floor: f64,
    factor: f64,
    scratch: &mut [f64],
    scores: &mut [f64],
    out: &mut [bool],
) -> usize {
    for o in out.iter_mut().take(n) {
        *o = false;
    }
    if n < 4 || scores.len() < n || out.len() < n || scratch.len() < n.min(MAX_PARTNERS + 1) {
        return 0;
    }
    partner_scores(n, &mut by_pair(&err), scratch, scores);
    flag(n, floor, factor, scratch, scores, out)
}

/// A column's errors ([`Column`]) from the error of one pair.
pub(super) fn by_pair(err: &impl Fn(usize, usize) -> f64) -> impl FnMut(Column, &mut [f64]) + '_ {
    move |col, out| {
        for (a, o) in out.iter_mut().enumerate() {
            let (i, j) = col.pair(a);
            *o = err(i, j);
        }
    }
}

/// [`screen`] with buffers of its own, the partners of a large frame taken in blocks of stars
/// (see [`partner_scores`]) and the errors asked for a [`Column`] of pairs at a time
/// (`errs()(col, out)` fills `out[a]` with the error of `col.pair(a)`, `out.len() <=
/// PARTNER_BLOCK`): the same flags as [`screen`] with that error.
///
/// A frame of at least [`SPLIT_STARS`] stars is scored on up to `threads` threads (0: one a
/// core), each taking a run of consecutive stars with an `errs()` of its own. A star's score is
/// the median of its own pairs' errors, so the scores, and the flags, are those of one thread.
/// Errors: [`crate::Error::WorkerPanicked`] (a bug in `errs`).
#[cfg(feature = "alloc")]
pub(crate) fn screen_columns<E: FnMut(Column, &mut [f64])>(
    n: usize,
    errs: impl Fn() -> E + Sync,
    floor: f64,
    factor: f64,
    out: &mut [bool],
    threads: usize,
) -> Result<usize, crate::Error> {
    for o in out.iter_mut().take(n) {
        *o = false;
    }
    if n < 4 || out.len() < n {
        return Ok(0);
    }
    let mut scratch = alloc::vec![0.0; n.min(MAX_PARTNERS + 1)];
    // room for the partners' errors of PARTNER_BLOCK stars (of all stars in a small frame)
    let block_len = n.min(PARTNER_BLOCK) * (n - 1).min(MAX_PARTNERS);
    let pieces = if n >= SPLIT_STARS {
        crate::par::thread_count(threads).min(n / PARTNER_BLOCK)
    } else {
        1
    };
    // runs of whole blocks, the last one shorter (one run of every star on one thread)
    let run = n.div_ceil(pieces).div_ceil(PARTNER_BLOCK) * PARTNER_BLOCK;
    let starts: alloc::vec::Vec<usize> = (0..n).step_by(run).collect();
    let parts = crate::par::map(&starts, pieces, "the interstar-angle screen", |&lo| {
        let mut block = alloc::vec![0.0; block_len];
        let mut scores = alloc::vec![0.0; run.min(n - lo)];
        partner_scores_of(n, &mut errs(), &mut block, lo, &mut scores);
        scores
    })?;
    Ok(flag(n, floor, factor, &mut scratch, &parts.concat(), out))
}

/// Stars of a frame from which [`screen_columns`] shares the scoring among threads: below
/// it a thread costs more than it saves.
#[cfg(feature = "alloc")]
const SPLIT_STARS: usize = 4 * PARTNER_BLOCK;

/// Each star's score `s_i`, the median of its errors to its partners `j = i + k (mod n)`,
/// `k = 1, 1 + s, 1 + 2s, ...` (at most [`MAX_PARTNERS`] of them, `s` spreading them over the
/// frame). Star by star the partners of a large frame lie far apart in its data, and each error
/// loads theirs from another part of memory; with a `block` of room for the errors of several
/// stars they are taken partner by partner over consecutive stars (an error is a function of
/// its pair, so the order of its calls changes nothing), each `k` reading consecutive stars: a
/// [`Column`] of at most [`PARTNER_BLOCK`] pairs, whose errors `errs` gives together. `block`
/// needs room for one star's errors, `min(n - 1, MAX_PARTNERS)`.
///
/// The block is stored by columns, each column's errors written where `errs` puts them, and a
/// star's errors gathered for its median (the median of the same values, whatever their order).
/// Long columns let the processor fetch a partner run ahead of its use: the screen of 10⁵ stars
/// (`cargo bench -p starcal-benches --bench core -- screen_pairs`) took 233-260 ms with columns
/// of 256 stars stored so, against 392 ms with columns of 32 written into rows, for 2 % fewer
/// instructions.
pub(super) fn partner_scores(
    n: usize,
    errs: &mut impl FnMut(Column, &mut [f64]),
    block: &mut [f64],
    scores: &mut [f64],
) {
    partner_scores_of(n, errs, block, 0, &mut scores[..n]);
}

/// [`partner_scores`] of the stars `lo..lo + scores.len()` only, star `lo + a`'s into
/// `scores[a]`.
fn partner_scores_of(
    n: usize,
    errs: &mut impl FnMut(Column, &mut [f64]),
    block: &mut [f64],
    lo: usize,
    scores: &mut [f64],
) {
    let stride = if n - 1 > MAX_PARTNERS {
        (n - 1).div_ceil(MAX_PARTNERS)
    } else {
        1
    };
    // the partners' offsets k: the same for every star
    let m = (n - 1).div_ceil(stride).min(MAX_PARTNERS);
    let clean = |e: f64| if e.is_finite() { e.max(0.0) } else { f64::MAX };
    let rows = (block.len() / m).min(PARTNER_BLOCK);
    let mut row = [0.0; MAX_PARTNERS];
    let end = lo + scores.len();
    let mut i0 = lo;
    while i0 < end {
        let r = rows.min(end - i0);
        // the block by columns, partner t of its r stars at t r..(t + 1) r
        for (t, col) in block[..r * m].chunks_exact_mut(r).enumerate() {
            errs(
                Column {
                    i0,
                    k: 1 + t * stride,
                    n,
                },
                col,
            );
            for e in col.iter_mut() {
                *e = clean(*e);
            }
        }
        for a in 0..r {
            for (t, x) in row[..m].iter_mut().enumerate() {
                *x = block[t * r + a];
            }
            scores[i0 - lo + a] = median(&mut row[..m]);
        }
        i0 += r;
    }
}

/// The flags of [`screen`] from the stars' scores: above `max(floor, factor · median score)`.
fn flag(
    n: usize,
    floor: f64,
    factor: f64,
    scratch: &mut [f64],
    scores: &[f64],
    out: &mut [bool],
) -> usize {
    let len = n.min(scratch.len());
    scratch[..len].copy_from_slice(&scores[..len]);
    let reference = if n <= scratch.len() {
        median(&mut scratch[..n])
    } else {
        // more stars than scratch: the median of an even spread of the scores
        let step = n.div_ceil(scratch.len());
        let mut m = 0;
        let mut i = 0;
        while i < n && m < scratch.len() {
            scratch[m] = scores[i];
            m += 1;
            i += step;
        }
        median(&mut scratch[..m])
    };
    let threshold = floor.max(factor * reference);
    let mut count = 0;
    for i in 0..n {
        if scores[i] > threshold {
            out[i] = true;
            count += 1;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.0);
        assert_eq!(median(&mut [5.0]), 5.0);
    }

    #[test]
    fn wrong_stars_are_outvoted_whatever_the_common_error() {
        // 12 stars, 0, 5 and 9 wrong: their pairs are off by 1e-2, the others by a common 1e-4
        let bad = [0usize, 5, 9];
        let err = |i: usize, j: usize| {
            if bad.contains(&i) || bad.contains(&j) {
                1e-2 + 1e-4 * ((i + j) % 3) as f64
            } else {
                1e-4 * (1.0 + 0.1 * ((i * j) % 5) as f64)
            }
        };
        let mut s = [0.0; 12];
        let mut sc = [0.0; 12];
        let mut out = [false; 12];
        assert_eq!(screen(12, err, 0.0, 5.0, &mut s, &mut sc, &mut out), 3);
        for (i, o) in out.iter().enumerate() {
            assert_eq!(*o, bad.contains(&i), "{i}");
        }
        // nothing wrong: nothing flagged; three stars: not screened
        let n = screen(12, |_, _| 1e-4, 0.0, 5.0, &mut s, &mut sc, &mut out);
        assert_eq!(n, 0);
        assert_eq!(
            screen(3, |_, _| 1.0, 0.0, 5.0, &mut s, &mut sc, &mut out),
            0
        );
        // a floor keeps noise-level scatter from being flagged
        let noisy = |i: usize, j: usize| if i == 2 || j == 2 { 3e-6 } else { 1e-7 };
        assert_eq!(screen(12, noisy, 1e-5, 5.0, &mut s, &mut sc, &mut out), 0);
    }

    #[test]
    fn large_frames_vote_with_a_bounded_number_of_partners() {
        let n = 1000;
        let err = |i: usize, j: usize| {
            if i % 10 == 0 || j % 10 == 0 {
                1.0
            } else {
                1e-3
            }
        };
        let mut s = [0.0; MAX_PARTNERS + 1];
        let mut sc = [0.0; 1000];
        let mut out = [false; 1000];
        let k = screen(n, err, 0.0, 5.0, &mut s, &mut sc, &mut out);
        assert_eq!(k, 100);
        assert!(out.iter().enumerate().all(|(i, &o)| o == (i % 10 == 0)));
    }

    #[cfg(feature = "alloc")]
    #[test]
    fn blocks_of_stars_flag_what_star_by_star_flags() {
        // errors that differ from pair to pair, every 7th star wrong; frames of one block, of
        // several with a short last one, and below the sampling
        let err = |i: usize, j: usize| {
            let base = 1e-4 * (1.0 + ((i * 31 + j * 17) % 13) as f64 / 13.0);
            if i % 7 == 3 || j % 7 == 3 {
                base + 1e-2
            } else {
                base
            }
        };
        // and frames scored on several threads, in runs of whole blocks and a shorter last one
        for n in [40, 64, 65, 1000, 32 * 5 + 9, SPLIT_STARS, 2000, 5001] {
            let mut s = [0.0; MAX_PARTNERS + 1];
            let mut sc = vec![0.0; n];
            let mut want = vec![false; n];
            let k = screen(n, err, 0.0, 5.0, &mut s, &mut sc, &mut want);
            for threads in [1, 2, 3, 0] {
                let mut got = vec![true; n];
                assert_eq!(
                    screen_columns(n, || by_pair(&err), 0.0, 5.0, &mut got, threads),
                    Ok(k),
                    "n = {n}, {threads} threads"
                );
                assert_eq!(got, want, "n = {n}, {threads} threads");
            }
            assert_eq!(k, (0..n).filter(|i| i % 7 == 3).count(), "n = {n}");
        }
    }

    #[cfg(feature = "alloc")]
    #[test]
    fn a_run_of_stars_scores_as_the_whole_frame_does() {
        // the runs the threads take: each star's score is its own, wherever its run starts
        let err = |i: usize, j: usize| 1e-4 * (1.0 + ((i * 31 + j * 17) % 13) as f64 / 13.0);
        let n = 3000;
        let block = |n: usize| vec![0.0; n.min(PARTNER_BLOCK) * (n - 1).min(MAX_PARTNERS)];
        let mut whole = vec![0.0; n];
        partner_scores(n, &mut by_pair(&err), &mut block(n), &mut whole);
        for (lo, len) in [(0, 256), (256, 1000), (1280, 1720), (2999, 1), (7, 300)] {
            let mut run = vec![f64::NAN; len];
            partner_scores_of(n, &mut by_pair(&err), &mut block(n), lo, &mut run);
            let bits = |s: &[f64]| s.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&run), bits(&whole[lo..lo + len]), "{lo}..{}", lo + len);
        }
    }
}
