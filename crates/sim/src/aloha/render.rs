//! Offscreen rendering of the ALOHA views: the original `top` camera (the ACT paper's observation) and
//! the two wrist cameras of the wheel's arms (`left_wrist`, `right_wrist`), in SPEC order
//! [head, left wrist, right wrist]. Shapes: every view is `height × width × 3` u8, row-major, top row
//! first. The wheel's scenes keep MuJoCo's default offscreen buffer, so views are at most 640 × 480.
//!
//! ```
//! use bridgevla_sim::aloha::render::CAMERAS;
//! assert_eq!(CAMERAS, ["top", "left_wrist", "right_wrist"]);
//! ```

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use super::sim::AlohaSim;
use crate::error::{Result, SimError};
use crate::render::Rgb;

/// Camera names of the three views, in SPEC order (head, left wrist, right wrist).
pub const CAMERAS: [&str; 3] = ["top", "left_wrist", "right_wrist"];

pub struct AlohaRenderer {
    inner: MjRenderer,
    cameras: [usize; 3],
    width: u32,
    height: u32,
}

impl std::fmt::Debug for AlohaRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlohaRenderer({}x{})", self.width, self.height)
    }
}

fn render_err(e: impl std::fmt::Display) -> SimError {
    SimError::Render {
        message: format!("{e}"),
    }
}

impl AlohaRenderer {
    pub fn new(sim: &AlohaSim, width: u32, height: u32) -> Result<Self> {
        if width > 640 || height > 480 {
            return Err(SimError::Invalid {
                op: "aloha_render",
                message: format!("{width}x{height} exceeds the scenes' 640x480 offscreen buffer"),
            });
        }
        let mut cameras = [0; 3];
        for (c, name) in cameras.iter_mut().zip(CAMERAS) {
            *c = sim
                .model()
                .name_to_id(MjtObjBase::mjOBJ_CAMERA, name)
                .ok_or_else(|| SimError::MissingName {
                    kind: "camera",
                    name: name.to_string(),
                })?;
        }
        let inner = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(cameras[0]))
            .build(sim.model())
            .map_err(render_err)?;
        Ok(Self {
            inner,
            cameras,
            width,
            height,
        })
    }

    /// (width, height) of every view.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// View `i` (0 = top, 1 = left wrist, 2 = right wrist) of the current state.
    pub fn render(&mut self, sim: &mut AlohaSim, i: usize) -> Result<Rgb> {
        self.inner.set_camera(MjvCamera::new_fixed(self.cameras[i]));
        self.inner.sync_data(sim.data_mut()).map_err(render_err)?;
        self.inner.render().map_err(render_err)?;
        let pixels = self
            .inner
            .rgb_flat()
            .ok_or_else(|| render_err("RGB rendering is disabled"))?
            .to_vec();
        Ok(Rgb {
            width: self.width,
            height: self.height,
            pixels,
        })
    }

    pub fn render_all(&mut self, sim: &mut AlohaSim) -> Result<[Rgb; 3]> {
        Ok([self.render(sim, 0)?, self.render(sim, 1)?, self.render(sim, 2)?])
    }
}
