//! Seeded shuffling, batching and train/validation splits of index sets.
//!
//! Everything is a pure function of `(seed, epoch)`, so the batches of step `t` can be
//! recomputed after a restart without any saved iterator state.

use crate::rng::NnRng;

/// The indices `0..n` in the order of epoch `epoch` under `seed`.
pub fn epoch_order(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).collect();
    NnRng::derive(seed, epoch.wrapping_add(1)).shuffle(&mut v);
    v
}

/// Split `indices` into batches of `batch_size` (the last one shorter unless `drop_last`).
pub fn batches(indices: &[usize], batch_size: usize, drop_last: bool) -> Vec<Vec<usize>> {
    let bs = batch_size.max(1);
    indices
        .chunks(bs)
        .filter(|c| !drop_last || c.len() == bs)
        .map(|c| c.to_vec())
        .collect()
}

/// An endless seeded batch stream over `0..n`: epoch after epoch, each freshly shuffled, full
/// batches only (`batch_size ≤ n`). [`BatchSampler::batch`] gives the batch of any global step
/// directly, which is what makes resuming exact.
#[derive(Debug, Clone)]
pub struct BatchSampler {
    /// Number of items.
    pub n: usize,
    /// Items per batch.
    pub batch_size: usize,
    /// Shuffling seed.
    pub seed: u64,
}

impl BatchSampler {
    /// A sampler over `0..n`; `batch_size` is clamped to `1..=n`.
    pub fn new(n: usize, batch_size: usize, seed: u64) -> Self {
        Self {
            n,
            batch_size: batch_size.clamp(1, n.max(1)),
            seed,
        }
    }

    /// Full batches per epoch.
    pub fn batches_per_epoch(&self) -> usize {
        (self.n / self.batch_size).max(1)
    }

    /// The indices of global step `step` (0-based).
    pub fn batch(&self, step: u64) -> Vec<usize> {
        let per = self.batches_per_epoch() as u64;
        let (epoch, k) = (step / per, (step % per) as usize);
        let order = epoch_order(self.n, self.seed, epoch);
        order[k * self.batch_size..((k + 1) * self.batch_size).min(self.n)].to_vec()
    }
}

/// Split `0..n` into (train, validation) with `round(n · val_fraction)` validation items drawn
/// by `seed`; both lists sorted. At least one training item is kept when `n > 0`.
pub fn train_val_split(n: usize, val_fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let order = epoch_order(n, seed ^ 0x5EED_5B17, 0);
    let n_val =
        ((n as f64 * val_fraction.clamp(0.0, 1.0)).round() as usize).min(n.saturating_sub(1));
    let mut val = order[..n_val].to_vec();
    let mut train = order[n_val..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    (train, val)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epochs_are_seeded_permutations() {
        let a = epoch_order(50, 1, 0);
        assert_eq!(a, epoch_order(50, 1, 0));
        assert_ne!(a, epoch_order(50, 1, 1));
        assert_ne!(a, epoch_order(50, 2, 0));
        let mut s = a.clone();
        s.sort();
        assert_eq!(s, (0..50).collect::<Vec<_>>());
    }

    #[test]
    fn batching_covers_each_item_once_per_epoch() {
        let order = epoch_order(10, 3, 0);
        let b = batches(&order, 4, false);
        assert_eq!(b.iter().map(|x| x.len()).collect::<Vec<_>>(), vec![4, 4, 2]);
        assert_eq!(batches(&order, 4, true).len(), 2);
        let s = BatchSampler::new(10, 5, 3);
        let mut seen: Vec<usize> = (0..2).flat_map(|t| s.batch(t)).collect();
        seen.sort();
        assert_eq!(seen, (0..10).collect::<Vec<_>>());
        assert_eq!(s.batch(2).len(), 5);
        assert_ne!(s.batch(0), s.batch(2), "epoch 1 is reshuffled");
    }

    #[test]
    fn split_is_disjoint_and_seeded() {
        let (t, v) = train_val_split(100, 0.2, 9);
        assert_eq!((t.len(), v.len()), (80, 20));
        assert!(t.iter().all(|i| !v.contains(i)));
        assert_eq!(train_val_split(100, 0.2, 9), (t.clone(), v.clone()));
        assert_ne!(train_val_split(100, 0.2, 10).1, v);
        assert_eq!(train_val_split(1, 0.5, 0), (vec![0], vec![]));
    }
}
