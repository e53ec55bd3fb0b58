//! The control loop's timing record, in bounded memory however long the flight.
//!
//! The report gives the p50 and p99 of the law's step time over the whole flight. Keeping every
//! tick's figure for that grew by one `f64` a tick (and twice that while the vector doubled),
//! for as long as the flight lasted. [`LoopTimes`] keeps a fixed histogram instead: buckets 1 %
//! wide on a log scale from [`LOW_US`] to [`HIGH_US`], so a percentile is known to within half a
//! bucket (0.5 %) of the exact one; times outside the range count in its end buckets. The exact
//! minimum, maximum and newest time are kept too, and a percentile never leaves `[min, max]`.

/// The lowest time resolved (µs); shorter ones count in the first bucket.
pub(super) const LOW_US: f64 = 0.1;
/// The highest time resolved (µs, 100 s); longer ones count in the last bucket.
pub(super) const HIGH_US: f64 = 1e8;
/// Each bucket's upper edge over its lower one.
const RATIO: f64 = 1.01;

/// Number of buckets covering `[LOW_US, HIGH_US]`: `ln(HIGH/LOW) / ln(RATIO)`, rounded up.
fn buckets() -> usize {
    ((HIGH_US / LOW_US).ln() / RATIO.ln()).ceil() as usize
}

/// A histogram of step times (µs) with its exact extremes; see the module docs.
#[derive(Debug, Clone)]
pub(super) struct LoopTimes {
    counts: Box<[u64]>,
    n: u64,
    min: f64,
    max: f64,
    last: Option<f64>,
}

impl Default for LoopTimes {
    fn default() -> Self {
        LoopTimes {
            counts: vec![0; buckets()].into_boxed_slice(),
            n: 0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            last: None,
        }
    }
}

impl LoopTimes {
    /// Count one step time (µs); a non-finite one is ignored.
    pub fn push(&mut self, us: f64) {
        if !us.is_finite() {
            return;
        }
        let k = self.bucket(us);
        self.counts[k] += 1;
        self.n += 1;
        self.min = self.min.min(us);
        self.max = self.max.max(us);
        self.last = Some(us);
    }

    fn bucket(&self, us: f64) -> usize {
        let x = us.max(LOW_US) / LOW_US;
        let k = (x.ln() / RATIO.ln()).floor();
        (k.max(0.0) as usize).min(self.counts.len() - 1)
    }

    /// The newest step time (µs).
    pub fn last(&self) -> Option<f64> {
        self.last
    }

    /// How many step times were counted.
    #[cfg(test)]
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The `q`-quantile (0 ≤ q ≤ 1) of the step times: the time of rank `round((n-1) q)` in
    /// ascending order: the exact minimum or maximum at the ends, else the geometric middle of
    /// its bucket (within 0.5 % of it), clamped to them. NaN when nothing was counted.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.n == 0 {
            return f64::NAN;
        }
        let rank = ((self.n - 1) as f64 * q.clamp(0.0, 1.0)).round() as u64;
        if rank == 0 {
            return self.min;
        }
        if rank == self.n - 1 {
            return self.max;
        }
        let mut seen = 0u64;
        let k = self
            .counts
            .iter()
            .position(|&c| {
                seen += c;
                seen > rank
            })
            .unwrap_or(self.counts.len() - 1);
        let mid = LOW_US * RATIO.powf(k as f64 + 0.5);
        mid.clamp(self.min, self.max)
    }

    /// Heap memory held (bytes): fixed at creation.
    #[cfg(test)]
    pub fn heap_bytes(&self) -> usize {
        std::mem::size_of_val(&*self.counts)
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;

    fn exact(v: &mut [f64], q: f64) -> f64 {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    }

    #[test]
    fn its_memory_does_not_grow_with_ticks() {
        let mut t = LoopTimes::default();
        let before = t.heap_bytes();
        assert!(before < 32 * 1024, "{before} bytes");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..1_000_000 {
            t.push(rng.gen_range(50.0..5_000.0));
        }
        assert_eq!(t.count(), 1_000_000);
        assert_eq!(t.heap_bytes(), before);
    }

    #[test]
    fn percentiles_are_within_half_a_percent_of_the_exact_ones() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for n in [1usize, 2, 7, 100, 10_001] {
            let mut t = LoopTimes::default();
            let mut all = Vec::new();
            for _ in 0..n {
                // Log-uniform over 10 µs .. 1 s, plus rare stalls.
                let us = 10f64.powf(rng.gen_range(1.0..6.0));
                t.push(us);
                all.push(us);
            }
            for q in [0.0, 0.5, 0.9, 0.99, 1.0] {
                let (got, want) = (t.quantile(q), exact(&mut all, q));
                assert!(
                    (got / want - 1.0).abs() <= 0.005,
                    "n {n} q {q}: {got} vs {want}"
                );
            }
        }
        let mut one = LoopTimes::default();
        one.push(123.4);
        assert_eq!((one.quantile(0.5), one.last()), (123.4, Some(123.4)));
    }

    #[test]
    fn out_of_range_and_empty() {
        let mut t = LoopTimes::default();
        assert!(t.quantile(0.5).is_nan());
        t.push(f64::NAN);
        assert_eq!(t.count(), 0);
        t.push(0.0);
        t.push(1e12);
        assert_eq!(t.quantile(0.0), 0.0);
        assert_eq!(t.quantile(1.0), 1e12);
    }
}
