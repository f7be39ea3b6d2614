//! The fixed evaluation protocol (paper section 5): per task, a 15-scenario test set (12 OOD,
//! 3 ID) and an extended set of 100 (80 OOD, 20 ID) for confidence intervals, from fixed seeds.
//! OOD scenarios cycle through the task's variants so every variant is represented. Training
//! data must draw its seeds from other streams (see [`training_seed`]).
//!
//! A third set, `validation` (80 OOD, 20 ID), has the extended set's size and seeds of its
//! own: it is where settings (learning rates, controller constants) are chosen, so that the
//! figures reported on `test` and `extended` are not tuned on the scenarios they count.

use crate::error::{Result, SimError};
use crate::rng::derive_seed;
use crate::task::{EpisodeSpec, Start, TaskId};
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// Base of every protocol seed; changing it changes the benchmark.
pub const PROTOCOL_SEED: u64 = 0x5E5E_7202_5000_0001;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioSet {
    /// The paper's 15 scenarios: 12 OOD + 3 ID.
    Test,
    /// 100 scenarios: 80 OOD + 20 ID.
    Extended,
    /// 100 scenarios (80 OOD + 20 ID) from seeds of their own, for choosing settings.
    Validation,
}

impl ScenarioSet {
    pub fn name(self) -> &'static str {
        match self {
            ScenarioSet::Test => "test",
            ScenarioSet::Extended => "extended",
            ScenarioSet::Validation => "validation",
        }
    }
    /// (number of OOD, number of ID) scenarios.
    pub fn counts(self) -> (usize, usize) {
        match self {
            ScenarioSet::Test => (12, 3),
            ScenarioSet::Extended | ScenarioSet::Validation => (80, 20),
        }
    }
}

impl FromStr for ScenarioSet {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "test" => Ok(ScenarioSet::Test),
            "extended" => Ok(ScenarioSet::Extended),
            "validation" => Ok(ScenarioSet::Validation),
            _ => Err(SimError::UnknownScenarioSet(s.to_string())),
        }
    }
}

/// The scenarios of `set` for `task`: OOD ones first, then ID ones.
pub fn scenarios(task: TaskId, set: ScenarioSet) -> Vec<EpisodeSpec> {
    let (n_ood, n_id) = set.counts();
    let variants = task.task().variants();
    let label = format!("{}/{}", set.name(), task.name());
    let mut out = Vec::with_capacity(n_ood + n_id);
    for i in 0..n_ood {
        let v = variants[i % variants.len()];
        out.push(EpisodeSpec {
            task,
            start: Start::Ood(v.to_string()),
            seed: derive_seed(PROTOCOL_SEED, &label, i as u64),
        });
    }
    for i in 0..n_id {
        out.push(EpisodeSpec {
            task,
            start: Start::Id,
            seed: derive_seed(PROTOCOL_SEED, &label, (n_ood + i) as u64),
        });
    }
    out
}

/// A seed for training data (`stream` names its use, e.g. "demo", "human"), disjoint in
/// practice from the protocol's seeds because the stream labels differ.
pub fn training_seed(base: u64, stream: &str, task: TaskId, index: u64) -> u64 {
    derive_seed(base, &format!("train/{stream}/{}", task.name()), index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_have_the_paper_counts_and_cover_variants() {
        for task in TaskId::ALL {
            let t = scenarios(task, ScenarioSet::Test);
            assert_eq!(t.len(), 15);
            assert_eq!(t.iter().filter(|s| s.start.is_ood()).count(), 12);
            let e = scenarios(task, ScenarioSet::Extended);
            assert!(e.len() >= 100);
            for v in task.task().variants() {
                assert!(
                    t.iter().any(|s| s.start.label() == *v),
                    "{task} test set lacks {v}"
                );
            }
            let mut seeds: Vec<u64> = e.iter().map(|s| s.seed).collect();
            seeds.sort();
            seeds.dedup();
            assert_eq!(seeds.len(), e.len(), "duplicate seeds in {task}");
        }
    }

    #[test]
    fn the_validation_set_shares_no_seed_with_the_reported_sets() {
        for task in TaskId::ALL {
            let v = scenarios(task, ScenarioSet::Validation);
            assert_eq!(v.iter().filter(|s| s.start.is_ood()).count(), 80);
            assert_eq!(v.len(), 100);
            let reported: Vec<u64> = [ScenarioSet::Test, ScenarioSet::Extended]
                .into_iter()
                .flat_map(|set| scenarios(task, set))
                .map(|s| s.seed)
                .collect();
            assert!(v.iter().all(|s| !reported.contains(&s.seed)), "{task}");
        }
        assert_eq!(
            "validation".parse::<ScenarioSet>().ok(),
            Some(ScenarioSet::Validation)
        );
    }

    #[test]
    fn protocol_is_fixed() {
        assert_eq!(
            scenarios(TaskId::Serve, ScenarioSet::Test),
            scenarios(TaskId::Serve, ScenarioSet::Test)
        );
    }
}
