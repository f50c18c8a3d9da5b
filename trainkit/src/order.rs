//! Seeded batch order: the batch of step `s` is a pure function of `(seed, s)`, so a resumed run
//! draws exactly the batches an uninterrupted one would.

use rand::seq::SliceRandom;
use rand::SeedableRng;

/// Epoch-wise shuffled batches over `0..len`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchOrder {
    /// Items in the dataset.
    pub len: usize,
    /// Items per batch.
    pub batch: usize,
    /// Shuffle seed.
    pub seed: u64,
}

impl BatchOrder {
    /// Steps in one pass over the data (the last batch is topped up from the epoch's start).
    pub fn steps_per_epoch(&self) -> u64 {
        self.len.div_ceil(self.batch.max(1)) as u64
    }

    /// The permutation of epoch `epoch`.
    pub fn permutation(&self, epoch: u64) -> Vec<usize> {
        let mut rng =
            rand_chacha::ChaCha8Rng::seed_from_u64(self.seed ^ epoch.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let mut perm: Vec<usize> = (0..self.len).collect();
        perm.shuffle(&mut rng);
        perm
    }

    /// The item indices of step `step` (always `batch` of them; an item appears at most once
    /// unless the dataset is smaller than a batch).
    pub fn batch(&self, step: u64) -> Vec<usize> {
        let spe = self.steps_per_epoch();
        let perm = self.permutation(step / spe);
        let start = (step % spe) as usize * self.batch;
        (0..self.batch).map(|i| perm[(start + i) % self.len]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_epoch_visits_every_item_and_epochs_differ() {
        let order = BatchOrder { len: 10, batch: 3, seed: 5 };
        assert_eq!(order.steps_per_epoch(), 4);
        let mut seen: Vec<usize> = (0..3).flat_map(|s| order.batch(s)).collect();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 9);
        assert!(order.batch(3).len() == 3);
        assert_ne!(order.permutation(0), order.permutation(1));
        assert_eq!(order.batch(6), BatchOrder { len: 10, batch: 3, seed: 5 }.batch(6));
    }
}
