//! [`Latest`]: a single-writer, many-reader "latest value" cell in which
//! neither side ever blocks or waits for the other — the receiver thread
//! publishes each decoded state, readers copy out the newest one.
//!
//! It is a multi-slot buffer (a generalised triple buffer), not a seqlock:
//! a slot is never written while any reader may be copying it, so there is no
//! data race at all (the unsafe code passes Miri's race detector). The writer
//! writes into a slot that is neither the published one nor held by a
//! reader, then publishes its index. A reader takes the published index,
//! registers itself on that slot, re-checks that it is still the published
//! one (else retries), copies, and deregisters. With [`SLOTS`] slots the
//! writer always finds a free slot unless `SLOTS − 1` readers are copying at
//! the same instant; then it drops that one publication and counts it
//! ([`Latest::dropped`]) rather than wait.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering};

/// Slots per cell.
pub const SLOTS: usize = 8;

/// A latest-value cell for a `Copy` value.
pub struct Latest<T: Copy> {
    slots: [UnsafeCell<T>; SLOTS],
    readers: [AtomicU32; SLOTS],
    published: AtomicUsize,
    version: AtomicU64,
    dropped: AtomicU64,
}

// SAFETY: a slot is written only by the single writer (see `publish`), and
// only while it is neither published nor registered by a reader; a reader
// copies a slot only while registered on it and after having seen it
// published (SeqCst on `published` and `readers` orders the two sides, see
// `publish` and `read`). `T: Copy` has no drop glue; `T: Send` lets copies
// cross threads.
unsafe impl<T: Copy + Send> Sync for Latest<T> {}
// SAFETY: moving the cell moves plain `T`s.
unsafe impl<T: Copy + Send> Send for Latest<T> {}

impl<T: Copy> Latest<T> {
    /// A cell whose published value is `value` (version 0).
    pub fn new(value: T) -> Self {
        Latest {
            slots: core::array::from_fn(|_| UnsafeCell::new(value)),
            readers: core::array::from_fn(|_| AtomicU32::new(0)),
            published: AtomicUsize::new(0),
            version: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    /// Number of publications so far.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// Publications dropped because every free slot was being read.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Publishes a new value. Never blocks. Must only be called from one
    /// thread at a time (the crate upholds this: only the receiver thread of
    /// a client publishes). Returns false if the value was dropped.
    pub(crate) fn publish(&self, value: &T) -> bool {
        let cur = self.published.load(Ordering::SeqCst);
        for k in 1..SLOTS {
            let s = (cur + k) % SLOTS;
            if self.readers[s].load(Ordering::SeqCst) != 0 {
                continue;
            }
            // SAFETY: single writer; slot `s` is not the published one and
            // no reader is registered on it. A reader that registers from now
            // on re-checks `published` before copying and sees `cur` (≠ s)
            // until the store below, which happens after this write, so it
            // retries instead of copying (SeqCst: its registration and
            // re-check are ordered against our check above and our store).
            unsafe { *self.slots[s].get() = *value };
            self.published.store(s, Ordering::SeqCst);
            self.version.fetch_add(1, Ordering::Release);
            return true;
        }
        self.dropped.fetch_add(1, Ordering::Relaxed);
        false
    }

    /// Copies the newest published value out; returns it and the version at
    /// the time of the copy (≥ the version of the value).
    pub fn read(&self) -> (T, u64) {
        loop {
            let s = self.published.load(Ordering::SeqCst);
            self.readers[s].fetch_add(1, Ordering::SeqCst);
            if self.published.load(Ordering::SeqCst) == s {
                let version = self.version.load(Ordering::Acquire);
                // SAFETY: we are registered on `s` and saw it published after
                // registering: the writer wrote it before publishing it, and
                // will not write it again while we are registered (it checks
                // `readers[s]` and never writes the published slot).
                let v = unsafe { *self.slots[s].get() };
                self.readers[s].fetch_sub(1, Ordering::SeqCst);
                return (v, version);
            }
            self.readers[s].fetch_sub(1, Ordering::SeqCst);
            core::hint::spin_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn readers_never_see_torn_or_old_values() {
        const N: u64 = if cfg!(miri) { 300 } else { 50_000 };
        let cell = Arc::new(Latest::new([0u64; 64]));
        let w = {
            let cell = cell.clone();
            std::thread::spawn(move || {
                for i in 1..=N {
                    cell.publish(&[i; 64]);
                }
            })
        };
        // 3 readers never hold more than 3 slots: no publication is dropped
        let readers: Vec<_> = (0..3)
            .map(|_| {
                let cell = cell.clone();
                std::thread::spawn(move || {
                    let mut last = 0;
                    while last < N {
                        let (v, _) = cell.read();
                        assert!(v.iter().all(|&x| x == v[0]), "torn read");
                        assert!(v[0] >= last, "went back in time");
                        last = v[0];
                    }
                })
            })
            .collect();
        w.join().unwrap();
        for r in readers {
            r.join().unwrap();
        }
        let (v, n) = cell.read();
        assert_eq!((v[0], n, cell.dropped()), (N, N, 0));
    }
}
