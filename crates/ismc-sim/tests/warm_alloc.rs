//! `ismc_sim::warm::KeepWarm` as this test binary's global allocator: large blocks come back
//! for the same layout, zeroed ones are zero, contents survive, the cap holds, and a second
//! run into a new trace takes almost none of the first run's page faults.
#![allow(unsafe_code)]

use ismc_sim::warm::{KeepWarm, CAP_BYTES, MIN_BYTES, SLOTS};
use std::alloc::{GlobalAlloc, Layout};

#[global_allocator]
static ALLOC: KeepWarm = KeepWarm::new();

/// The tests of this binary run on parallel threads, and all share `ALLOC`'s cache: one test's
/// blocks taken or evicted by another make the reuse and page-fault counts flaky (the
/// page-fault test failed about one run in six). Each test holds this lock throughout.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Hold [`SERIAL`] (a test that panicked while holding it does not block the others).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Minor page faults of the calling thread so far (`/proc/thread-self/stat`, field 10).
fn minor_faults() -> u64 {
    let s = std::fs::read_to_string("/proc/thread-self/stat").expect("procfs");
    // the command name (field 2) is in parentheses and may hold spaces: count after it
    let rest = &s[s.rfind(')').expect("stat format") + 2..];
    rest.split(' ')
        .nth(7)
        .expect("minflt")
        .parse()
        .expect("a number")
}

#[test]
fn a_freed_large_block_serves_the_next_request_of_its_layout_only() {
    let _serial = serial();
    // sizes no other test here uses, so that the tests running beside it cannot take them
    let a = vec![1.5f64; 100_003];
    let pa = a.as_ptr();
    drop(a);
    let other = Vec::<f64>::with_capacity(100_004);
    assert_ne!(
        other.as_ptr(),
        pa,
        "a different size must not get the kept block"
    );
    let mut b = Vec::<f64>::with_capacity(100_003);
    assert_eq!(b.as_ptr(), pa, "the same layout gets the kept block back");
    // and it is an ordinary block: written, grown (realloc), read back
    b.extend((0..100_003).map(|i| i as f64));
    b.extend((0..200_000).map(|i| -(i as f64)));
    assert_eq!(b[99_999], 99_999.0);
    assert_eq!(b[100_003 + 7], -7.0);
    assert_eq!(b.len(), 300_003);
}

#[test]
fn zeroed_requests_are_zero_even_after_a_dirty_block_of_their_size_was_kept() {
    let _serial = serial();
    let dirty = vec![7u8; 300_001];
    drop(std::hint::black_box(dirty));
    let z = vec![0u8; 300_001];
    assert!(z.iter().all(|&b| b == 0));
}

#[test]
fn small_blocks_are_not_kept_and_the_cap_holds() {
    let _serial = serial();
    let small = Layout::from_size_align(MIN_BYTES - 8, 8).unwrap();
    // SAFETY: a non-zero layout, freed with the same layout
    unsafe {
        let p = ALLOC.alloc(small);
        assert!(!p.is_null());
        let before = ALLOC.kept_bytes();
        ALLOC.dealloc(p, small);
        assert!(ALLOC.kept_bytes() <= before, "a small block was kept");
    }
    // more than the cap, and more blocks than slots: the cache never holds more than either
    let big = Layout::from_size_align(CAP_BYTES / 8 + 24, 16).unwrap();
    let blocks: Vec<*mut u8> = (0..2 * SLOTS)
        // SAFETY: a non-zero layout
        .map(|_| unsafe { ALLOC.alloc(big) })
        .collect();
    for p in blocks {
        assert!(!p.is_null());
        // SAFETY: made above with `big`, freed once
        unsafe { ALLOC.dealloc(p, big) };
        assert!(ALLOC.kept_bytes() <= CAP_BYTES);
    }
    // the newest blocks were kept (the oldest made room): 7 of these fit under the cap
    let again: Vec<*mut u8> = (0..7)
        // SAFETY: a non-zero layout
        .map(|_| unsafe { ALLOC.alloc(big) })
        .collect();
    for p in again {
        // SAFETY: made above with `big`, freed once
        unsafe { ALLOC.dealloc(p, big) };
    }
}

#[test]
fn a_second_run_into_a_new_trace_takes_almost_none_of_the_first_runs_page_faults() {
    let _serial = serial();
    let sc = ismc_sim::Scenario::default(); // 10 s at 1 kHz: columns of 80 KB and more
    let trace = ismc_sim::simulate(&sc).expect("runs");
    drop(trace);
    let f0 = minor_faults();
    let first = ismc_sim::simulate(&sc).expect("runs");
    let f1 = minor_faults();
    drop(first);
    let reused_before = ALLOC.reused();
    let second = ismc_sim::simulate(&sc).expect("runs");
    let f2 = minor_faults();
    assert!(ALLOC.reused() > reused_before);
    let (a, b) = (f1 - f0, f2 - f1);
    assert_eq!(second.time.len(), sc.n_ticks());
    // the reference: what the same bytes cost from fresh pages (a zeroed block is always
    // fresh), written one byte per 4 KiB
    let bytes = second.time.len() * 170; // the planar columns: 170 bytes a tick
    let g0 = minor_faults();
    let mut fresh = vec![0u8; bytes];
    for i in (0..bytes).step_by(4096) {
        fresh[i] = 1;
    }
    std::hint::black_box(&fresh);
    let fresh_faults = minor_faults() - g0;
    assert!(
        fresh_faults > 100,
        "fresh pages did not fault: {fresh_faults}"
    );
    // the first run here already reuses the warm-up's blocks
    assert!(
        a * 10 < fresh_faults,
        "first: {a} faults, fresh {fresh_faults}"
    );
    assert!(
        b * 10 < fresh_faults,
        "second: {b} faults, fresh {fresh_faults}"
    );
}
