//! A single-writer sequence lock: the receiver thread publishes the latest
//! state, any number of readers copy it out without ever blocking the writer
//! (and without a syscall). A reader retries only if the writer was writing
//! during its copy (a few hundred nanoseconds).

use core::cell::UnsafeCell;
use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicU64, Ordering, fence};

/// A seqlock around a `Copy` value. Exactly one thread may call
/// `SeqLock::write` (the crate's receiver thread); any thread may read.
pub struct SeqLock<T: Copy> {
    seq: AtomicU64,
    data: UnsafeCell<T>,
}

// SAFETY: readers only ever copy `T` out as `MaybeUninit<T>` and keep a copy
// only when the sequence number shows no write overlapped it; `T: Copy` has
// no drop glue and no interior references, and `T: Send` lets values move
// between threads.
unsafe impl<T: Copy + Send> Sync for SeqLock<T> {}
// SAFETY: as above; moving the lock moves a plain `T`.
unsafe impl<T: Copy + Send> Send for SeqLock<T> {}

impl<T: Copy> SeqLock<T> {
    /// A lock holding `value` (sequence 0).
    pub fn new(value: T) -> Self {
        SeqLock {
            seq: AtomicU64::new(0),
            data: UnsafeCell::new(value),
        }
    }

    /// Number of completed writes.
    pub fn version(&self) -> u64 {
        self.seq.load(Ordering::Acquire) / 2
    }

    /// Publishes a new value. Must only be called from one thread at a time
    /// (the crate upholds this: only the receiver thread writes).
    pub(crate) fn write(&self, value: &T) {
        let s = self.seq.load(Ordering::Relaxed);
        debug_assert!(s.is_multiple_of(2), "two writers on one seqlock");
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        // SAFETY: single writer (see above). Concurrent readers copy the
        // bytes as `MaybeUninit<T>` and discard torn copies, the pattern of
        // crossbeam's `AtomicCell` fallback.
        unsafe { core::ptr::write_volatile(self.data.get(), *value) };
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// Copies the latest value out; returns it and the write count.
    pub fn read(&self) -> (T, u64) {
        loop {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 % 2 == 1 {
                core::hint::spin_loop();
                continue;
            }
            // SAFETY: the copy may race with a write; it is kept only if the
            // sequence is unchanged (no write overlapped), and is never
            // interpreted as `T` before that check.
            let copy: MaybeUninit<T> =
                unsafe { core::ptr::read_volatile(self.data.get() as *const MaybeUninit<T>) };
            fence(Ordering::Acquire);
            let s2 = self.seq.load(Ordering::Relaxed);
            if s1 == s2 {
                // SAFETY: no write overlapped the copy, so it is a whole `T`
                // written by `write` (or `new`).
                return (unsafe { copy.assume_init() }, s1 / 2);
            }
            core::hint::spin_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn readers_never_see_torn_values() {
        const N: u64 = if cfg!(miri) { 200 } else { 20_000 };
        let lock = Arc::new(SeqLock::new([0u64; 64]));
        let w = {
            let lock = lock.clone();
            std::thread::spawn(move || {
                for i in 1..=N {
                    lock.write(&[i; 64]);
                }
            })
        };
        let mut last = 0;
        while last < N {
            let (v, _) = lock.read();
            assert!(v.iter().all(|&x| x == v[0]), "torn read");
            assert!(v[0] >= last);
            last = v[0];
            if w.is_finished() && last < N {
                let (v, n) = lock.read();
                assert_eq!((v[0], n), (N, N));
                break;
            }
        }
        w.join().unwrap();
    }
}
