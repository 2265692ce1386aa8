//! A fixed real-time heap for the allocations the QP solver makes inside the tick.
//!
//! clarabel 0.11 allocates (404 bytes) and frees in every `solve()`, whatever its settings. The
//! controller's own code allocates nothing after `Controller::new()`, but the solver's allocation
//! must not reach the system allocator either: [`RtAllocator`] is a global allocator that serves
//! every allocation made inside [`scope`] on the current thread from a preallocated TLSF pool
//! (O(1), bounded, as embedded Rust does it) and passes everything else to the system allocator.
//!
//! A binary opts in with
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOCATOR: rt_controller::rt_heap::RtAllocator = rt_controller::rt_heap::RtAllocator;
//! ```
//!
//! Without it, [`scope`] still works but its allocations go to whatever allocator is installed,
//! and [`stats`] reports `installed: false`. The allocator also counts, per thread, how often it
//! called the system allocator, which is how the tests prove the tick never does.

use core::alloc::{GlobalAlloc, Layout};
use core::cell::{Cell, UnsafeCell};
use core::mem::MaybeUninit;
use core::ptr::{NonNull, null_mut};
use core::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::alloc::System;

/// Size of the real-time pool, bytes.
pub const POOL_BYTES: usize = 64 * 1024;

type Tlsf = rlsf::Tlsf<'static, u16, u16, 12, 16>;

struct Pool {
    lock: AtomicBool,
    memory: UnsafeCell<[MaybeUninit<u8>; POOL_BYTES]>,
    tlsf: UnsafeCell<Option<Tlsf>>,
}

// Safety: `memory` and `tlsf` are only touched while `lock` is held.
unsafe impl Sync for Pool {}

static POOL: Pool = Pool {
    lock: AtomicBool::new(false),
    memory: UnsafeCell::new([MaybeUninit::uninit(); POOL_BYTES]),
    tlsf: UnsafeCell::new(None),
};

static INSTALLED: AtomicBool = AtomicBool::new(false);
static IN_USE: AtomicUsize = AtomicUsize::new(0);
static HIGH_WATER: AtomicUsize = AtomicUsize::new(0);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static FAILURES: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static IN_SCOPE: Cell<bool> = const { Cell::new(false) };
    static SYSTEM_CALLS: Cell<u64> = const { Cell::new(0) };
}

impl Pool {
    fn contains(&self, ptr: *mut u8) -> bool {
        let start = self.memory.get() as usize;
        (start..start + POOL_BYTES).contains(&(ptr as usize))
    }

    fn with<R>(&self, f: impl FnOnce(&mut Tlsf) -> R) -> R {
        while self.lock.compare_exchange_weak(false, true, Ordering::Acquire, Ordering::Relaxed).is_err() {
            core::hint::spin_loop();
        }
        // Safety: the lock is held, so this is the only reference to `tlsf` and `memory`.
        let tlsf = unsafe { &mut *self.tlsf.get() };
        let tlsf = tlsf.get_or_insert_with(|| {
            let mut t = Tlsf::new();
            // Safety: the pool memory is handed to the TLSF exactly once, here, and never
            // referenced otherwise.
            t.insert_free_block(unsafe { &mut *self.memory.get() });
            t
        });
        let r = f(tlsf);
        self.lock.store(false, Ordering::Release);
        r
    }
}

fn in_scope() -> bool {
    IN_SCOPE.try_with(Cell::get).unwrap_or(false)
}

fn count_system_call() {
    let _ = SYSTEM_CALLS.try_with(|c| c.set(c.get() + 1));
}

/// Runs `f` with this thread's allocations served from the real-time pool.
pub fn scope<R>(f: impl FnOnce() -> R) -> R {
    let outer = IN_SCOPE.with(|s| s.replace(true));
    let r = f();
    IN_SCOPE.with(|s| s.set(outer));
    r
}

/// How often this thread has called the system allocator through [`RtAllocator`].
pub fn system_calls_on_this_thread() -> u64 {
    SYSTEM_CALLS.with(Cell::get)
}

/// The real-time pool's figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtHeapStats {
    /// Whether [`RtAllocator`] is the global allocator (it has served at least one call).
    pub installed: bool,
    /// Size of the pool, bytes.
    pub pool_bytes: usize,
    /// Bytes allocated from the pool now.
    pub in_use: usize,
    /// Most bytes ever allocated from the pool at once.
    pub high_water: usize,
    /// Allocations served from the pool so far.
    pub allocations: usize,
    /// Allocations the pool could not serve (each would have aborted the process).
    pub failures: usize,
}

/// The pool's figures now.
pub fn stats() -> RtHeapStats {
    RtHeapStats {
        installed: INSTALLED.load(Ordering::Relaxed),
        pool_bytes: POOL_BYTES,
        in_use: IN_USE.load(Ordering::Relaxed),
        high_water: HIGH_WATER.load(Ordering::Relaxed),
        allocations: ALLOCATIONS.load(Ordering::Relaxed),
        failures: FAILURES.load(Ordering::Relaxed),
    }
}

/// The global allocator that routes [`scope`]d allocations to the real-time pool.
pub struct RtAllocator;

impl RtAllocator {
    fn pool_alloc(layout: Layout) -> *mut u8 {
        match POOL.with(|t| t.allocate(layout)) {
            Some(p) => {
                let now = IN_USE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
                HIGH_WATER.fetch_max(now, Ordering::Relaxed);
                ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
                p.as_ptr()
            }
            None => {
                FAILURES.fetch_add(1, Ordering::Relaxed);
                null_mut()
            }
        }
    }
}

// Safety: every pointer is either from the TLSF pool (recognised by address) or from `System`,
// and is returned to the one it came from.
unsafe impl GlobalAlloc for RtAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        INSTALLED.store(true, Ordering::Relaxed);
        if in_scope() {
            return Self::pool_alloc(layout);
        }
        count_system_call();
        // Safety: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if POOL.contains(ptr) {
            IN_USE.fetch_sub(layout.size(), Ordering::Relaxed);
            // Safety: `ptr` came from this pool's `allocate` with `layout`.
            POOL.with(|t| unsafe { t.deallocate(NonNull::new_unchecked(ptr), layout.align()) });
            return;
        }
        count_system_call();
        // Safety: `ptr` came from `System` with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !POOL.contains(ptr) && !in_scope() {
            count_system_call();
            // Safety: `ptr` came from `System` with `layout`.
            return unsafe { System.realloc(ptr, layout, new_size) };
        }
        // Moving between pool and system, or within the pool: allocate, copy, free.
        // Safety: the new layout is valid because the caller's is, with a size the caller chose.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        // Safety: as in `alloc` and `dealloc`.
        unsafe {
            let new = self.alloc(new_layout);
            if !new.is_null() {
                core::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                self.dealloc(ptr, layout);
            }
            new
        }
    }
}
