//! Temporal ensembling of overlapping action chunks (ACT, Zhao et al. 2023): every chunk predicts absolute
//! end-effector targets for future control steps, and the target executed at a step is the weighted
//! average of all predictions for it (weights `exp(−m·i)`, i = 0 for the oldest prediction). Poses are
//! averaged as poses — translations linearly, rotations by incremental slerp — never as Euler angles.
//! Grippers are averaged, then thresholded. `bridgevla serve`'s clients and `bridgevla eval --ensemble`
//! execute chunks through it.
//!
//! ```
//! use bridgevla_actions::{Pose, TemporalEnsemble};
//! let mut ens = TemporalEnsemble::new(0.0);
//! let at = |x: f64| [Pose::from_xyz_euler([x, 0.0, 0.0], [0.0; 3]), Pose::identity()];
//! ens.add_chunk(0, &[at(1.0), at(2.0)], &[[0.0, 0.0], [1.0, 1.0]]);
//! ens.add_chunk(1, &[at(4.0)], &[[1.0, 0.0]]);
//! let (poses, grip) = ens.take(1).unwrap();
//! assert!((poses[0].translation().x - 3.0).abs() < 1e-12); // (2 + 4) / 2 with equal weights
//! assert_eq!(grip, [1.0, 0.0]); // left (1 + 1)/2 closes; right (1 + 0)/2 = 0.5 is a tie and stays open
//! ```

use std::collections::BTreeMap;

use crate::Pose;

/// One prediction for one control step.
#[derive(Debug, Clone)]
struct Prediction {
    poses: [Pose; 2],
    gripper: [f64; 2],
}

/// Temporal ensembling of overlapping chunks.
#[derive(Debug, Clone)]
pub struct TemporalEnsemble {
    decay: f64,
    pending: BTreeMap<usize, Vec<Prediction>>,
}

impl TemporalEnsemble {
    /// `decay` is m in `exp(−m·i)`; 0 weighs every prediction equally, larger values favour older ones.
    pub fn new(decay: f64) -> Self {
        TemporalEnsemble {
            decay,
            pending: BTreeMap::new(),
        }
    }

    /// Adds a chunk whose first row is the target for control step `start`.
    pub fn add_chunk(&mut self, start: usize, targets: &[[Pose; 2]], gripper: &[[f64; 2]]) {
        for (j, (poses, g)) in targets.iter().zip(gripper).enumerate() {
            self.pending.entry(start + j).or_default().push(Prediction {
                poses: *poses,
                gripper: *g,
            });
        }
    }

    /// The ensembled target for `step`, forgetting it and every earlier step. Gripper: closed (1) when the
    /// weighted mean is above 0.5, so that a tie keeps the gripper open.
    pub fn take(&mut self, step: usize) -> Option<([Pose; 2], [f64; 2])> {
        let preds = self.pending.remove(&step)?;
        self.pending.retain(|&s, _| s > step);
        let mut total = 0.0;
        let mut poses = preds[0].poses;
        let mut grip = [0.0; 2];
        for (i, p) in preds.iter().enumerate() {
            let w = (-self.decay * i as f64).exp();
            total += w;
            // The running mean moves towards each new pose by its share of the weight so far.
            let frac = w / total;
            for ((mean, new), (g, new_g)) in
                poses.iter_mut().zip(&p.poses).zip(grip.iter_mut().zip(p.gripper))
            {
                *mean = Pose::from_isometry(mean.isometry().lerp_slerp(new.isometry(), frac));
                *g += w * new_g;
            }
        }
        let gripper = grip.map(|g| if g / total > 0.5 { 1.0 } else { 0.0 });
        Some((poses, gripper))
    }
}
