//! A preallocated latency histogram: 1 µs buckets up to 100 ms plus an
//! overflow bucket and the exact max. `record` never allocates.

/// Bucket width, ns.
pub const BUCKET_NS: u64 = 1_000;
/// Number of 1 µs buckets (0 … 100 ms).
pub const BUCKETS: usize = 100_000;

/// Histogram of ns values.
#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u32]>,
    overflow: u64,
    count: u64,
    sum: u128,
    max: u64,
    min: u64,
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("count", &self.count)
            .field("p50", &self.percentile(50.0))
            .field("p99", &self.percentile(99.0))
            .field("max", &self.max)
            .finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// Allocates the buckets (start-up only).
    pub fn new() -> Self {
        Histogram {
            counts: vec![0u32; BUCKETS].into_boxed_slice(),
            overflow: 0,
            count: 0,
            sum: 0,
            max: 0,
            min: u64::MAX,
        }
    }

    /// Records one value. No allocation.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        let b = (ns / BUCKET_NS) as usize;
        match self.counts.get_mut(b) {
            Some(c) => *c = c.saturating_add(1),
            None => self.overflow += 1,
        }
        self.count += 1;
        self.sum += ns as u128;
        self.max = self.max.max(ns);
        self.min = self.min.min(ns);
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Largest value, ns.
    pub fn max(&self) -> u64 {
        self.max
    }

    /// Smallest value, ns (0 when empty).
    pub fn min(&self) -> u64 {
        if self.count == 0 { 0 } else { self.min }
    }

    /// Mean, ns.
    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum as f64 / self.count as f64
        }
    }

    /// The p-th percentile (upper edge of its bucket, capped at the max), ns.
    pub fn percentile(&self, p: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((p / 100.0) * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c as u64;
            if seen >= rank {
                return ((i as u64 + 1) * BUCKET_NS).min(self.max);
            }
        }
        self.max
    }

    /// Non-empty buckets as (lower edge ns, count), plus the overflow as
    /// (u64::MAX, n) — for CSV export (cold path).
    pub fn buckets(&self) -> Vec<(u64, u64)> {
        let mut v: Vec<(u64, u64)> = self
            .counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| (i as u64 * BUCKET_NS, *c as u64))
            .collect();
        if self.overflow > 0 {
            v.push((u64::MAX, self.overflow));
        }
        v
    }

    /// Clears all counts.
    pub fn reset(&mut self) {
        self.counts.iter_mut().for_each(|c| *c = 0);
        self.overflow = 0;
        self.count = 0;
        self.sum = 0;
        self.max = 0;
        self.min = u64::MAX;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles() {
        let mut h = Histogram::new();
        for i in 1..=1000u64 {
            h.record(i * 1000);
        }
        assert_eq!(h.count(), 1000);
        assert_eq!(h.percentile(50.0), 501_000);
        assert_eq!(h.percentile(100.0), 1_000_000);
        h.record(1_000_000_000);
        assert_eq!(h.max(), 1_000_000_000);
        assert_eq!(h.buckets().last().unwrap().0, u64::MAX);
    }
}
