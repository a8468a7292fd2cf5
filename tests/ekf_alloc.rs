//! The EKF update loop must not touch the heap: a counting global allocator wraps the system
//! allocator in this test binary, and the count must not move while frames are processed.
#![allow(unsafe_code)] // the GlobalAlloc impl below only forwards to `System`

use starcal_core::ekf::{Ekf, EkfConfig, EkfStar, FrameEstimate, FrameSpan, UpdateForm};
use starcal_core::{Camera, Model, Param, Vec2, Vec3};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // only the test's own thread is counted (the harness allocates on others)
    static COUNT_HERE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if COUNT_HERE.with(std::cell::Cell::get) {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn ekf_update_does_not_allocate() {
    let mut cam = Camera::new(1024.0, 1024.0, 3000.0, 512.0, 512.0, Model::AngleThermal);
    cam.set(Param::A1, 0.49);
    let x0 = [0.49, -0.02, 1.0, 0.0, 0.0, 0.0, 0.0];
    // ten stars on a ring, built before counting starts
    let stars: Vec<EkfStar> = (0..10)
        .map(|k| {
            let ph = f64::from(k) * 0.6;
            let w = Vec3::new(0.1 * ph.cos(), 0.1 * ph.sin(), 1.0).normalize();
            EkfStar {
                px: cam.vector_to_pixel(&w).unwrap_or_else(|_| Vec2::zeros()),
                inertial: w,
            }
        })
        .collect();
    for form in [UpdateForm::SequentialJoseph, UpdateForm::Information] {
        let mut f = Ekf::<10>::new(
            x0,
            EkfConfig {
                form,
                ..EkfConfig::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let before = ALLOCS.load(Ordering::SeqCst);
        COUNT_HERE.with(|c| c.set(true));
        let mut ok = 0;
        for k in 0..1000 {
            let n = 2 + k % 9;
            ok += usize::from(f.update(&cam, &stars[..n], -0.05 * k as f64).is_ok());
        }
        COUNT_HERE.with(|c| c.set(false));
        let after = ALLOCS.load(Ordering::SeqCst);
        assert_eq!(ok, 1000);
        assert_eq!(after - before, 0, "{form:?}: the update loop allocated");
        // the sequence in one call, its output in slots the caller owns, allocates nothing
        let spans: Vec<FrameSpan> = (0..200)
            .map(|k| FrameSpan {
                start: 0,
                end: 2 + k % 9,
                temp_c: -0.25 * k as f64,
            })
            .collect();
        let mut out = vec![FrameEstimate::default(); spans.len()];
        let before = ALLOCS.load(Ordering::SeqCst);
        COUNT_HERE.with(|c| c.set(true));
        let run = f.filter_inplace(&cam, &stars, &spans, &mut out);
        COUNT_HERE.with(|c| c.set(false));
        let after = ALLOCS.load(Ordering::SeqCst);
        assert!(run.is_ok() && out[199].x == f.x, "{run:?}");
        assert_eq!(after - before, 0, "{form:?}: filter_inplace allocated");
        // and the counter does count: a Vec allocates
        COUNT_HERE.with(|c| c.set(true));
        let v: Vec<f64> = std::hint::black_box(vec![1.0; 8]);
        COUNT_HERE.with(|c| c.set(false));
        assert!(ALLOCS.load(Ordering::SeqCst) > after && v.len() == 8);
    }
}
