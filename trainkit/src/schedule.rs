//! [`Schedule`]: how the learning rate moves over a run.

use serde::{Deserialize, Serialize};

/// The learning rate of each step, as a share of the run's base rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The base rate every step.
    #[default]
    Constant,
    /// A linear warm-up from 0 over `warmup` steps, then half a cosine from the base rate down
    /// to `floor` × base at step `steps` (and `floor` × base after it).
    WarmupCosine {
        /// Steps of the warm-up.
        warmup: u64,
        /// The run's length the cosine spans.
        steps: u64,
        /// The last step's share of the base rate.
        floor: f64,
    },
}

impl Schedule {
    /// The rate at 0-based `step` for base rate `base`.
    pub fn rate(&self, base: f64, step: u64) -> f64 {
        match *self {
            Schedule::Constant => base,
            Schedule::WarmupCosine { warmup, steps, floor } => {
                if step < warmup {
                    return base * (step + 1) as f64 / warmup as f64;
                }
                let span = steps.saturating_sub(warmup).max(1);
                let along = ((step - warmup) as f64 / span as f64).min(1.0);
                base * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * along).cos()))
            }
        }
    }

    /// Errors unless the schedule is one a run can follow: a floor in [0, 1], a warm-up shorter
    /// than the run.
    pub fn check(&self) -> Result<(), crate::TrainError> {
        match *self {
            Schedule::Constant => Ok(()),
            Schedule::WarmupCosine { warmup, steps, floor } => {
                if !(0.0..=1.0).contains(&floor) || warmup >= steps {
                    return Err(crate::TrainError::Config(format!(
                        "a warm-up cosine schedule needs 0 ≤ floor ≤ 1 and a warm-up shorter than the run \
                         (warmup {warmup}, steps {steps}, floor {floor})"
                    )));
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_cosine_rises_then_falls_to_its_floor() {
        let s = Schedule::WarmupCosine { warmup: 10, steps: 110, floor: 0.1 };
        assert!((s.rate(1.0, 0) - 0.1).abs() < 1e-12);
        assert!((s.rate(1.0, 9) - 1.0).abs() < 1e-12);
        assert!((s.rate(1.0, 10) - 1.0).abs() < 1e-12);
        assert!((s.rate(1.0, 60) - 0.55).abs() < 1e-12, "halfway: the mean of 1 and the floor");
        assert!((s.rate(1.0, 110) - 0.1).abs() < 1e-12);
        assert!((s.rate(1.0, 500) - 0.1).abs() < 1e-12);
        let rates: Vec<f64> = (10..110).map(|k| s.rate(2.0, k)).collect();
        assert!(rates.windows(2).all(|w| w[1] <= w[0]), "falls monotonically after the warm-up");
        assert_eq!(Schedule::Constant.rate(3e-4, 12345), 3e-4);
        assert!(Schedule::WarmupCosine { warmup: 10, steps: 10, floor: 0.1 }.check().is_err());
        assert!(Schedule::WarmupCosine { warmup: 1, steps: 10, floor: 1.5 }.check().is_err());
        assert!(s.check().is_ok());
    }
}
