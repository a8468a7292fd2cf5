//! Work on several threads with the results of one: [`map`] and [`join`].
//!
//! Each result goes to its item's place, so what a caller gets does not depend on the thread
//! count or the schedule (the diagnosis, the screen of a large frame). Without `std` (no
//! threads) both run their work in order on the caller's thread. A worker that panics (a bug)
//! is [`Error::WorkerPanicked`], never a result without its share of the work.

use crate::Error;
use alloc::vec::Vec;

/// Runs `f` over `items` on up to `threads` threads (0: one a core), keeping the order. The
/// threads take the next item as they finish one (items cost unequal times: an effect's fit
/// with its folds against another that is skipped at once), and each result goes to its item's
/// place. `what` names the work in the error of a worker that panics.
pub(crate) fn map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    what: &'static str,
    f: impl Fn(&T) -> R + Sync,
) -> Result<Vec<R>, Error> {
    #[cfg(feature = "std")]
    {
        let n = thread_count(threads).min(items.len());
        if n > 1 {
            let next = core::sync::atomic::AtomicUsize::new(0);
            let (f, next) = (&f, &next);
            let parts: Vec<std::thread::Result<Vec<(usize, R)>>> = std::thread::scope(|s| {
                let hs: Vec<_> = (0..n)
                    .map(|_| {
                        s.spawn(move || {
                            let mut done = Vec::new();
                            loop {
                                let i = next.fetch_add(1, core::sync::atomic::Ordering::Relaxed);
                                let Some(item) = items.get(i) else { break };
                                done.push((i, f(item)));
                            }
                            done
                        })
                    })
                    .collect();
                hs.into_iter()
                    .map(std::thread::ScopedJoinHandle::join)
                    .collect()
            });
            let mut slots: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
            for part in parts {
                for (i, r) in part.map_err(|_| Error::WorkerPanicked(what))? {
                    slots[i] = Some(r);
                }
            }
            return slots
                .into_iter()
                .collect::<Option<Vec<R>>>()
                .ok_or(Error::WorkerPanicked(what));
        }
    }
    let _ = (threads, what);
    Ok(items.iter().map(f).collect())
}

/// The threads `threads` asks for (0: one a core); 1 without `std`.
pub(crate) fn thread_count(threads: usize) -> usize {
    #[cfg(feature = "std")]
    {
        if threads == 0 {
            std::thread::available_parallelism().map_or(1, core::num::NonZeroUsize::get)
        } else {
            threads
        }
    }
    #[cfg(not(feature = "std"))]
    {
        let _ = threads;
        1
    }
}

/// `(a(), b())`, side by side on two threads when `threads` allows more than one ([`map`]'s
/// count), else one after the other. `what` names the work in the error of a worker that
/// panics.
pub(crate) fn join<A: Send, B: Send>(
    threads: usize,
    what: &'static str,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> Result<(A, B), Error> {
    #[cfg(feature = "std")]
    if thread_count(threads) > 1 {
        let (ra, rb) = std::thread::scope(|s| {
            let (ha, hb) = (s.spawn(a), s.spawn(b));
            (ha.join(), hb.join())
        });
        let panicked = |_| Error::WorkerPanicked(what);
        return Ok((ra.map_err(panicked)?, rb.map_err(panicked)?));
    }
    let _ = (threads, what);
    Ok((a(), b()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_worker_that_panics_is_an_error_not_a_missing_share() {
        let items: Vec<u32> = (0..64).collect();
        let ok = map(&items, 4, "a test", |&i| i * 2).unwrap();
        assert_eq!(ok, items.iter().map(|i| i * 2).collect::<Vec<_>>());
        let r = map(&items, 4, "a test", |&i| {
            assert!(i != 40, "a bug in one worker");
            i
        });
        assert_eq!(r, Err(Error::WorkerPanicked("a test")));
    }

    #[test]
    fn two_tasks_side_by_side_give_their_results_in_order_or_the_panic() {
        for threads in [0, 1, 2] {
            assert_eq!(join(threads, "a test", || 3, || "b"), Ok((3, "b")));
        }
        let r = join(
            2,
            "a test",
            || 1,
            || -> u32 { panic!("a bug in one worker") },
        );
        assert_eq!(r, Err(Error::WorkerPanicked("a test")));
    }
}
