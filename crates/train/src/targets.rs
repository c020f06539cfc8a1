//! Which components a draw is trained on (SPEC §2, §5): the dataset's supervised components ∩ the stage's
//! supervised set ∩, for robot samples under binding, one of three target sets drawn per draw:
//!
//! | draw | set | paper |
//! | --- | --- | --- |
//! | `predict` | `{eef6d, gripper}` | as at inference |
//! | `include` | `{wrist3d, eef6d, gripper}` | "randomly include a^3D-wrist" |
//! | `substitute` | `{wrist3d, gripper}` | "substitute a^3D-wrist for a^6D-eef" |
//!
//! ```
//! use bridgevla_actions::{ComponentSet, SourceKind};
//! use bridgevla_actions::rng::CounterRng;
//! use bridgevla_train::targets::Binding;
//! let b = Binding { predict: 0.0, include: 0.0, substitute: 1.0 };
//! let set = b.draw(SourceKind::Robot, ComponentSet::ALL, ComponentSet::ALL, &mut CounterRng::from_seed(0));
//! assert_eq!(set.to_string(), "{wrist3d, gripper}");
//! ```

use bridgevla_actions::{Component, ComponentSet, SourceKind};
use serde::{Deserialize, Serialize};

use crate::rng::CounterRng;

/// Probabilities of the three binding target sets for robot samples (normalized when drawn).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Binding {
    #[serde(default = "third")]
    pub predict: f64,
    #[serde(default = "third")]
    pub include: f64,
    #[serde(default = "third")]
    pub substitute: f64,
}

fn third() -> f64 {
    1.0 / 3.0
}

impl Default for Binding {
    /// 1/3 each (the paper gives no probabilities).
    fn default() -> Self {
        Binding {
            predict: third(),
            include: third(),
            substitute: third(),
        }
    }
}

impl Binding {
    /// The "w/o wrist3d" ablation (paper Table 5): robot samples always train the inference set only.
    pub fn without_wrist3d() -> Self {
        Binding {
            predict: 1.0,
            include: 0.0,
            substitute: 0.0,
        }
    }

    pub fn sets() -> [ComponentSet; 3] {
        use Component::*;
        [
            [Eef6d, Gripper].into_iter().collect(),
            ComponentSet::ALL,
            [Wrist3d, Gripper].into_iter().collect(),
        ]
    }

    pub fn validate(&self) -> Result<(), String> {
        let w = [self.predict, self.include, self.substitute];
        if w.iter().any(|p| !p.is_finite() || *p < 0.0) || w.iter().sum::<f64>() <= 0.0 {
            return Err(format!(
                "binding probabilities must be non-negative and not all zero, got {w:?}"
            ));
        }
        Ok(())
    }

    /// The target set of one draw. `dataset` is what the dataset supervises (after recipe overrides),
    /// `stage` the stage's supervised set; binding applies to robot data only (and only if `binding` is
    /// given: Stage I and "robot as human" recipes pass `None` through [`targets`]).
    pub fn draw(
        &self,
        kind: SourceKind,
        dataset: ComponentSet,
        stage: ComponentSet,
        rng: &mut CounterRng,
    ) -> ComponentSet {
        let base = dataset.intersect(stage);
        if kind != SourceKind::Robot {
            return base;
        }
        let set = Self::sets()[rng.categorical(&[self.predict, self.include, self.substitute])];
        base.intersect(set)
    }
}

/// The target set of one draw, with or without binding.
pub fn targets(
    binding: Option<&Binding>,
    kind: SourceKind,
    dataset: ComponentSet,
    stage: ComponentSet,
    rng: &mut CounterRng,
) -> ComponentSet {
    match binding {
        Some(b) => b.draw(kind, dataset, stage, rng),
        None => dataset.intersect(stage),
    }
}
