//! Lateness figures in fixed memory: a histogram of 10 µs buckets up to 2 s
//! (anything later lands in the last bucket; the exact maximum is kept), so
//! a benchmark that runs for an hour holds the same few hundred KiB as one
//! that runs for a minute and its own memory never shows up in a soak's RSS.

/// Bucket width (ms).
const BUCKET_MS: f32 = 0.01;
/// Buckets: 10 µs each, up to 2,000 ms.
const BUCKETS: usize = 200_000;

/// Counts of lateness samples (ms) in 10 µs buckets.
pub struct LatenessHistogram {
    counts: Vec<u32>,
    total: u64,
    max_ms: f32,
}

impl Default for LatenessHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            total: 0,
            max_ms: 0.0,
        }
    }
}

impl LatenessHistogram {
    /// Adds one sample (ms; negative and NaN count as 0).
    pub fn add(&mut self, ms: f32) {
        let ms = if ms.is_nan() { 0.0 } else { ms.max(0.0) };
        let bucket = ((ms / BUCKET_MS) as usize).min(BUCKETS - 1);
        self.counts[bucket] = self.counts[bucket].saturating_add(1);
        self.total += 1;
        self.max_ms = self.max_ms.max(ms);
    }

    /// Adds every sample.
    pub fn extend(&mut self, samples: impl IntoIterator<Item = f32>) {
        samples.into_iter().for_each(|s| self.add(s));
    }

    /// Adds every sample of `other`.
    pub fn merge(&mut self, other: &Self) {
        for (mine, theirs) in self.counts.iter_mut().zip(&other.counts) {
            *mine = mine.saturating_add(*theirs);
        }
        self.total += other.total;
        self.max_ms = self.max_ms.max(other.max_ms);
    }

    /// Samples added.
    pub fn len(&self) -> usize {
        self.total as usize
    }

    /// Whether no sample was added.
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// The largest sample (ms; 0 when empty).
    pub fn max_ms(&self) -> f32 {
        self.max_ms
    }

    /// The q-quantile (ms), the upper edge of its bucket and never above
    /// the maximum; in the overflow bucket, the maximum (0 when empty).
    pub fn quantile(&self, q: f64) -> f32 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((self.total - 1) as f64 * q.clamp(0.0, 1.0)) as u64;
        let mut seen = 0u64;
        for (bucket, &count) in self.counts.iter().enumerate() {
            seen += u64::from(count);
            if seen > rank && bucket + 1 < BUCKETS {
                return ((bucket + 1) as f32 * BUCKET_MS).min(self.max_ms);
            }
        }
        self.max_ms
    }

    /// Samples strictly later than `ms` (to the bucket: within 10 µs).
    pub fn count_over(&self, ms: f32) -> usize {
        let first = ((ms / BUCKET_MS) as usize + 1).min(BUCKETS);
        self.counts[first..].iter().map(|&c| c as usize).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_sorted_samples_to_the_bucket() {
        let mut h = LatenessHistogram::default();
        let samples: Vec<f32> = (0..10_000).map(|i| (i as f32 * 0.37) % 150.0).collect();
        h.extend(samples.iter().copied());
        let mut sorted = samples.clone();
        sorted.sort_by(f32::total_cmp);
        for q in [0.5, 0.9, 0.99] {
            let exact = sorted[((sorted.len() - 1) as f64 * q) as usize];
            let got = h.quantile(q);
            assert!((got - exact).abs() <= BUCKET_MS + 1e-4, "q {q}: {got} vs {exact}");
        }
        assert_eq!(h.len(), 10_000);
        assert!((h.max_ms() - sorted[9_999]).abs() < 1e-6);
        assert_eq!(h.count_over(100.0), sorted.iter().filter(|&&s| s > 100.01).count());
    }

    #[test]
    fn beyond_the_range_the_maximum_is_exact_and_memory_fixed() {
        let mut h = LatenessHistogram::default();
        h.add(5_000.0);
        h.add(f32::NAN);
        h.add(-3.0);
        assert_eq!(h.len(), 3);
        assert_eq!(h.max_ms(), 5_000.0);
        assert_eq!(h.quantile(1.0), 5_000.0);
        assert_eq!(h.quantile(0.0), BUCKET_MS.min(5_000.0));
        assert_eq!(h.count_over(100.0), 1);
        assert_eq!(h.counts.len(), BUCKETS);
        assert_eq!(LatenessHistogram::default().quantile(0.99), 0.0);
    }
}
