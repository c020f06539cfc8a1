//! Offscreen rendering of the ALOHA views: the original `top` camera (the ACT paper's observation; in a
//! human scene its swaying stand-in, [`AlohaSim::head_camera`]) and
//! the two wrist cameras of the wheel's arms (`left_wrist`, `right_wrist`), in SPEC order
//! [head, left wrist, right wrist]. Shapes: every view is `height × width × 3` u8, row-major, top row
//! first. Rendered without the wheel's shadow map and multisampling, which took about 90 % of each view on
//! a CPU rasteriser (`render_model`).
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

/// A copy of `model` for the GL context only (it reads `vis.quality` and the offscreen size once, at
/// creation; the physics keeps the original): no shadow map and no multisampling, an offscreen buffer
/// of the view's size. On a CPU rasteriser the wheel's 4096² shadow pass and 4× multisampled 640 × 480
/// buffer took about 90 % of each view (≈ 110 ms → 11 ms on an AMD EPYC); cameras, lights and
/// materials stay the wheel's. Collection and evaluation render through here alike.
fn render_model(model: &MjModel, width: u32, height: u32) -> MjModel {
    let mut copy = model.clone();
    // SAFETY: only rendering settings are written; no size or table of the model changes.
    let m = unsafe { copy.ffi_mut() };
    m.vis.quality.shadowsize = 0;
    m.vis.quality.offsamples = 0;
    m.vis.global.offwidth = width as i32;
    m.vis.global.offheight = height as i32;
    copy
}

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
        let model = render_model(sim.model(), width, height);
        let mut cameras = [sim.head_camera()?; 3];
        for (c, name) in cameras.iter_mut().zip(CAMERAS).skip(1) {
            *c = model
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
            .build(&model)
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
