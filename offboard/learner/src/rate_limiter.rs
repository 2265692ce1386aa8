//! How fast the learner samples against how fast actors insert, as Reverb's
//! `SampleToInsertRatio` limits it: the learner may update while it is behind
//! `updates_per_insert × inserted`, and actors may insert while it is no more than `slack` updates
//! behind that. Below `min_size` transitions in replay only inserting is allowed.
//!
//! The training loop asks it before each step; whoever may not go blocks (on a channel) until
//! the other side has moved.

use crate::Error;

/// A sample-to-insert rate limiter, in learner updates per inserted transition.
#[derive(Debug, Clone, PartialEq)]
pub struct RateLimiter {
    updates_per_insert: f64,
    min_size: usize,
    slack: f64,
}

impl RateLimiter {
    /// `updates_per_insert` updates per transition, once replay holds `min_size`; inserts wait
    /// while the learner is more than `slack` updates behind.
    pub fn new(updates_per_insert: f64, min_size: usize, slack: f64) -> Result<Self, Error> {
        if !(updates_per_insert.is_finite() && updates_per_insert >= 0.0 && slack.is_finite() && slack >= 0.0) {
            return Err(Error::Config(format!(
                "the rate limiter needs a finite ratio ≥ 0 and slack ≥ 0 (got {updates_per_insert} and {slack})"
            )));
        }
        Ok(Self { updates_per_insert, min_size, slack })
    }

    /// Updates still owed for `inserted` transitions after `updates` (negative when ahead).
    fn owed(&self, inserted: u64, updates: u64) -> f64 {
        self.updates_per_insert * inserted as f64 - updates as f64
    }

    /// Whether the learner may update now, with `size` transitions in replay.
    pub fn can_update(&self, inserted: u64, updates: u64, size: usize) -> bool {
        size >= self.min_size.max(1) && self.owed(inserted, updates) > 0.0
    }

    /// Whether actors may insert more now: replay is still filling, or the learner is within
    /// `slack` updates of the ratio.
    pub fn can_insert(&self, inserted: u64, updates: u64, size: usize) -> bool {
        size < self.min_size || self.owed(inserted, updates) <= self.slack
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learner_keeps_to_the_ratio_within_the_slack() {
        let limiter = RateLimiter::new(0.5, 10, 3.0).unwrap();
        // Filling: inserts only.
        assert!(limiter.can_insert(5, 0, 5) && !limiter.can_update(5, 0, 5));
        // 20 inserted, 0 updates: 10 owed, more than the slack, so actors wait and the learner runs.
        assert!(limiter.can_update(20, 0, 20) && !limiter.can_insert(20, 0, 20));
        assert!(limiter.can_insert(20, 7, 20), "3 owed is within the slack");
        // Caught up: the learner waits for data.
        assert!(!limiter.can_update(20, 10, 20) && limiter.can_insert(20, 10, 20));
        // Simulated, inserts first whenever allowed: once the learner has worked off what filling
        // replay left owed, it never falls more than the slack (plus one insert) behind, nor
        // gets ahead.
        let (mut inserted, mut updates, mut caught_up) = (0u64, 0u64, false);
        for _ in 0..10_000 {
            if limiter.can_insert(inserted, updates, inserted as usize) {
                inserted += 1;
            } else if limiter.can_update(inserted, updates, inserted as usize) {
                updates += 1;
            }
            let owed = limiter.owed(inserted, updates);
            caught_up |= inserted >= 10 && owed <= 3.0;
            assert!(!caught_up || (0.0..=3.5).contains(&owed), "owed {owed}");
        }
        assert!(caught_up && inserted > 6000, "{updates} updates for {inserted} inserts");
        assert!((updates as f64 - 0.5 * inserted as f64).abs() <= 3.5, "{updates} updates for {inserted} inserts");
    }

    #[test]
    fn a_bad_ratio_is_refused() {
        assert!(RateLimiter::new(f64::NAN, 1, 1.0).is_err());
        assert!(RateLimiter::new(-1.0, 1, 1.0).is_err());
        assert!(RateLimiter::new(1.0, 1, f64::INFINITY).is_err());
    }
}
