//! [`KeepWarm`]: a global allocator that keeps a few large freed blocks for the next request
//! of the same layout, so that a run's trace lands in memory the previous run already paid to
//! fault in.
//!
//! Why: a full trace of S1 is about 1.7 MB in 13 columns. The C library hands blocks that
//! large to the kernel on `free` and maps fresh ones on the next `malloc`, so every new trace
//! takes one page fault per 4 KiB it writes (about 400 for S1). On the project's VM a fault
//! costs about 5 us, which made a run into a new trace take twice as long as the same run into
//! reused columns. Tuning loops (`twmr compare`, the optimiser, a notebook calling `sim.run`
//! again and again) run the same scenario, so the same column sizes, many times: kept blocks
//! serve them.
//!
//! What it keeps: at most [`SLOTS`] blocks of at least [`MIN_BYTES`], [`CAP_BYTES`] in all,
//! matched by exact size and alignment (a block is only ever given back to the System
//! allocator with the layout it was made with). The oldest kept block makes room for a new
//! one. Zeroed allocations (`vec![0.0; n]`) always come fresh from the System allocator,
//! whose zero pages cost nothing until written. Smaller blocks go straight to the System
//! allocator, which already reuses them.
//!
//! The lock is only ever tried, never waited for: a thread that finds it taken uses the System
//! allocator directly. So no thread can block another, and a child forked while the lock was
//! held (Python's `multiprocessing`) just never uses the cache.
//!
//! Install it in the final artifact (`ismc-py`'s extension module, `ismc-bench`):
//!
//! ```
//! #[global_allocator]
//! static ALLOC: ismc_sim::warm::KeepWarm = ismc_sim::warm::KeepWarm::new();
//!
//! fn main() {
//!     // a large block freed and one of the same size asked for again: the allocator hands it
//!     // out (from its cache; `tests/warm_alloc.rs` counts the page faults that shows) with
//!     // the new contents, not the old
//!     let a = vec![1u8; 1 << 20];
//!     drop(a);
//!     let b = vec![2u8; 1 << 20];
//!     assert!(b.iter().all(|&v| v == 2));
//! }
//! ```
#![allow(unsafe_code)]

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::alloc::{GlobalAlloc, Layout, System};

/// Blocks smaller than this [bytes] are not kept.
pub const MIN_BYTES: usize = 64 * 1024;
/// At most this many blocks are kept.
pub const SLOTS: usize = 32;
/// At most this many bytes are kept in all.
pub const CAP_BYTES: usize = 32 * 1024 * 1024;

#[derive(Clone, Copy)]
struct Slot {
    ptr: *mut u8,
    size: usize,
    align: usize,
    /// When it was kept (larger is newer); 0 for an empty slot.
    stamp: u64,
}

const EMPTY: Slot = Slot {
    ptr: core::ptr::null_mut(),
    size: 0,
    align: 0,
    stamp: 0,
};

struct Cache {
    slots: [Slot; SLOTS],
    bytes: usize,
    clock: u64,
}

/// The allocator: the System allocator, with large freed blocks kept for reuse (see the
/// module docs).
pub struct KeepWarm {
    locked: AtomicBool,
    cache: UnsafeCell<Cache>,
    kept_bytes: AtomicUsize,
    reused: AtomicUsize,
}

// SAFETY: `cache` is only read or written by the thread that holds `locked` (acquired by a
// compare-exchange with Acquire ordering, released with a Release store), so no two threads
// touch it at once; the raw pointers in it are blocks nobody else owns (freed by their
// owners, not yet handed out again).
unsafe impl Sync for KeepWarm {}

impl KeepWarm {
    /// An allocator with an empty cache.
    pub const fn new() -> Self {
        Self {
            locked: AtomicBool::new(false),
            cache: UnsafeCell::new(Cache {
                slots: [EMPTY; SLOTS],
                bytes: 0,
                clock: 0,
            }),
            kept_bytes: AtomicUsize::new(0),
            reused: AtomicUsize::new(0),
        }
    }

    /// Bytes kept for reuse right now.
    pub fn kept_bytes(&self) -> usize {
        self.kept_bytes.load(Ordering::Relaxed)
    }

    /// Allocations served from kept blocks so far.
    pub fn reused(&self) -> usize {
        self.reused.load(Ordering::Relaxed)
    }

    /// Run `f` on the cache if the lock is free; `None` if another thread holds it.
    fn with_cache<R>(&self, f: impl FnOnce(&mut Cache) -> R) -> Option<R> {
        if self
            .locked
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            return None;
        }
        // SAFETY: this thread holds the lock (see `unsafe impl Sync`), so this is the only
        // reference to the cache until the Release store below; `f` cannot call back into the
        // allocator's cache (it only calls `System`, which does not call us).
        let r = f(unsafe { &mut *self.cache.get() });
        self.locked.store(false, Ordering::Release);
        Some(r)
    }
}

impl Default for KeepWarm {
    fn default() -> Self {
        Self::new()
    }
}

// SAFETY: every block handed out is either a fresh System allocation of exactly `layout`, or a
// block the System allocator made with exactly `layout` (the same size and alignment; kept
// when its owner freed it, and handed to one new owner only, under the lock). So `dealloc` and
// `realloc` may give any block to the System allocator with the layout they are given, as the
// `GlobalAlloc` contract requires.
unsafe impl GlobalAlloc for KeepWarm {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() >= MIN_BYTES {
            let hit = self.with_cache(|c| {
                let i = c.slots.iter().position(|s| {
                    s.stamp != 0 && s.size == layout.size() && s.align == layout.align()
                })?;
                let s = core::mem::replace(&mut c.slots[i], EMPTY);
                c.bytes -= s.size;
                self.kept_bytes.store(c.bytes, Ordering::Relaxed);
                Some(s.ptr)
            });
            if let Some(Some(p)) = hit {
                self.reused.fetch_add(1, Ordering::Relaxed);
                return p;
            }
        }
        // SAFETY: the caller's contract (non-zero size) is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if layout.size() >= MIN_BYTES && layout.size() <= CAP_BYTES {
            let evicted = self.with_cache(|c| {
                let mut evicted = [EMPTY; SLOTS];
                let mut n = 0;
                // make room: the oldest kept blocks go back to the System allocator
                while c.bytes + layout.size() > CAP_BYTES || c.slots.iter().all(|s| s.stamp != 0) {
                    let Some(old) = c
                        .slots
                        .iter()
                        .enumerate()
                        .filter(|(_, s)| s.stamp != 0)
                        .min_by_key(|(_, s)| s.stamp)
                        .map(|(i, _)| i)
                    else {
                        break;
                    };
                    let s = core::mem::replace(&mut c.slots[old], EMPTY);
                    c.bytes -= s.size;
                    evicted[n] = s;
                    n += 1;
                }
                c.clock += 1;
                let free = c.slots.iter().position(|s| s.stamp == 0);
                if let Some(i) = free {
                    c.slots[i] = Slot {
                        ptr,
                        size: layout.size(),
                        align: layout.align(),
                        stamp: c.clock,
                    };
                    c.bytes += layout.size();
                }
                self.kept_bytes.store(c.bytes, Ordering::Relaxed);
                (evicted, n, free.is_some())
            });
            if let Some((evicted, n, kept)) = evicted {
                for s in &evicted[..n] {
                    // SAFETY: a kept block, made by System with exactly this size and
                    // alignment (checked when it was kept), and now owned by nobody.
                    unsafe {
                        System.dealloc(s.ptr, Layout::from_size_align_unchecked(s.size, s.align))
                    };
                }
                if kept {
                    return;
                }
            }
        }
        // SAFETY: `ptr` was handed out by this allocator for `layout` (the caller's contract),
        // so System made it with `layout` (see the impl's comment).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract is passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: `ptr` was made by System with `layout` (see the impl's comment); the rest of
        // the caller's contract is passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
