//! The paper's alignment figure: a checkpoint's predicted `wrist3d` (head-camera frame at t) and `eef6d`
//! (executed from the current end-effector poses, then seen from the same camera) projected onto the head
//! view at the first frame of evaluation episodes. If the two action spaces are bound, the two trajectories
//! coincide; the mean pixel distance between them measures it.
//!
//! [`AlignmentProbe`] wraps a [`CheckpointPolicy`] for an evaluation; [`align`] is the pipeline's
//! alignment phase for one run (two trials per evaluation task, cached in `alignment/<run>/alignment.json`
//! with the images beside it).

use std::path::{Path, PathBuf};

use bridgevla_actions::{execute_eef6d, wrist3d_positions};
use bridgevla_data::image::{RgbImage, encode_png, resize_bilinear};
use bridgevla_sim::eval::{EvalConfig, evaluate};
use bridgevla_sim::policy::{ActionChunk, EpisodeContext, Observation, Policy};
use bridgevla_sim::render::intrinsics;
use bridgevla_sim::scene::HEAD_FOVY_DEG;
use bridgevla_sim::{Result as SimResult, SimError};
use nalgebra::Vector3;
use serde_json::json;

use crate::error::{PipelineError, Result};
use crate::folder::{self, OutputFolder};
use crate::policy::CheckpointPolicy;
use crate::progress::Phase;
use crate::scale::Scale;

/// One run's alignment, as the report shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// Mean pixel distance between the projected wrist3d and eef6d (`None`: nothing was in view).
    pub mean_px: Option<f64>,
    /// The images, relative to the output folder (`alignment/<run>/alignment_00.png`, ...), sorted.
    pub images: Vec<String>,
}

/// The alignment phase for run `name` at `scale`, resuming from `alignment/<name>/alignment.json`.
pub fn align(out: &OutputFolder, scale: &Scale, name: &str) -> Result<Alignment> {
    let dir = out.alignment(name);
    let cached = dir.join("alignment.json");
    if !cached.exists() {
        let cfg = EvalConfig {
            tasks: scale.tasks.clone(),
            trials: 2,
            image_size: scale.image_size,
            seed: scale.seed + 7,
            ..EvalConfig::default()
        };
        let policy = CheckpointPolicy::load(&out.run(name), name)?;
        let mut probe = AlignmentProbe::new(policy, &dir);
        let phase = Phase::spinner(
            &format!("alignment {name}"),
            &format!("{{spinner}} projecting {name}'s wrist3d and eef6d ({{elapsed}})"),
        );
        evaluate(&cfg, &mut probe).map_err(|source| PipelineError::Alignment {
            run: name.into(),
            source,
        })?;
        phase.finish_and_clear();
        folder::write(&cached, json!({ "mean_px": probe.mean_distance() }).to_string())?;
    }
    let v: serde_json::Value =
        serde_json::from_str(&folder::read(&cached)?).map_err(PipelineError::json("reading", &cached))?;
    let images = folder::pngs(&dir)
        .unwrap_or_default()
        .into_iter()
        .map(|n| format!("alignment/{name}/{n}"))
        .collect();
    Ok(Alignment {
        mean_px: v["mean_px"].as_f64(),
        images,
    })
}

/// Wraps a checkpoint: at each trial's first frame it also draws `wrist3d` and writes the projection.
pub struct AlignmentProbe {
    pub policy: CheckpointPolicy,
    pub dir: PathBuf,
    /// Per probed frame: mean pixel distance between the two projected trajectories (steps in view).
    pub distances: Vec<f64>,
    episode: usize,
}

impl AlignmentProbe {
    pub fn new(policy: CheckpointPolicy, dir: &Path) -> Self {
        AlignmentProbe {
            policy,
            dir: dir.to_path_buf(),
            distances: Vec::new(),
            episode: 0,
        }
    }

    pub fn mean_distance(&self) -> Option<f64> {
        (!self.distances.is_empty()).then(|| self.distances.iter().sum::<f64>() / self.distances.len() as f64)
    }
}

fn project(k: [f64; 4], p: &Vector3<f64>) -> Option<(f64, f64)> {
    (p.z > 1e-3).then(|| (k[0] * p.x / p.z + k[2], k[1] * p.y / p.z + k[3]))
}

/// A filled square of `r` pixels around (u, v).
fn dot(img: &mut RgbImage, (u, v): (f64, f64), r: i64, color: [u8; 3]) {
    let (w, h) = (img.width as i64, img.height as i64);
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (u.round() as i64 + dx, v.round() as i64 + dy);
            if (0..w).contains(&x) && (0..h).contains(&y) {
                let i = ((y * w + x) * 3) as usize;
                img.data[i..i + 3].copy_from_slice(&color);
            }
        }
    }
}

impl Policy for AlignmentProbe {
    fn name(&self) -> String {
        self.policy.name()
    }

    fn reset(&mut self, ctx: &EpisodeContext<'_>) -> SimResult<()> {
        self.policy.reset(ctx)
    }

    fn act(&mut self, obs: &Observation<'_>) -> SimResult<ActionChunk> {
        if obs.frame > 0 {
            return self.policy.act(obs);
        }
        let chunk = self.policy.predict(obs, true)?;
        let err = |e: &dyn std::fmt::Display| SimError::Policy {
            message: e.to_string(),
        };
        let w3d = chunk.wrist3d.as_deref().unwrap_or_default();
        let wrist = wrist3d_positions(&obs.head, [&obs.eef[0], &obs.eef[1]], w3d).map_err(|e| err(&e))?;
        let eef = execute_eef6d([&obs.eef[0], &obs.eef[1]], &chunk.eef6d).map_err(|e| err(&e))?;
        let cam = obs.head.inverse();
        let head = &obs.images[0];
        let k = intrinsics(HEAD_FOVY_DEG, head.width, head.height);
        // Draw at 4× so the trajectories are visible on a 112-pixel view.
        let scale = 4usize;
        let base = RgbImage {
            width: head.width as usize,
            height: head.height as usize,
            data: head.pixels.clone(),
        };
        let mut img = resize_bilinear(&base, base.width * scale, base.height * scale);
        let s = scale as f64;
        let mut dist = Vec::new();
        for (wp, ep) in wrist.iter().zip(&eef) {
            for side in 0..2 {
                let e_cam = cam.transform_point(&ep[side].translation());
                let a = project(k, &wp[side]);
                let b = project(k, &e_cam);
                if let Some((u, v)) = b {
                    dot(&mut img, (u * s, v * s), 2, [40, 120, 255]);
                }
                if let Some((u, v)) = a {
                    dot(&mut img, (u * s, v * s), 1, [255, 60, 40]);
                }
                if let (Some(a), Some(b)) = (a, b) {
                    dist.push(((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt());
                }
            }
        }
        if !dist.is_empty() {
            self.distances.push(dist.iter().sum::<f64>() / dist.len() as f64);
        }
        std::fs::create_dir_all(&self.dir).map_err(|e| err(&e))?;
        let png = encode_png(&img).map_err(|e| err(&e))?;
        let path = self.dir.join(format!("alignment_{:02}.png", self.episode));
        std::fs::write(&path, png).map_err(|e| err(&e))?;
        self.episode += 1;
        Ok(ActionChunk {
            eef6d: chunk.eef6d,
            gripper: chunk.gripper,
        })
    }
}
