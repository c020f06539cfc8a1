//! Offscreen RGB rendering of the head and wrist cameras through MuJoCo's OpenGL renderer on EGL (Mesa's
//! software rasterizer on a CPU machine), with shadows and multisampling off (see `scene.rs`).
//!
//! One [`Renderer`] lives across episodes: creating the EGL context is the expensive part (~0.25 s), and
//! switching to another episode's model only rebuilds MuJoCo's GPU-side assets.
//!
//! Shapes: every view is `height × width × 3` u8, row-major, top row first.

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::error::{Result, SimError};
use crate::physics::Sim;

/// The three camera streams of SPEC §4, in its order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    Head,
    LeftWrist,
    RightWrist,
}

impl View {
    pub const ALL: [View; 3] = [View::Head, View::LeftWrist, View::RightWrist];

    pub fn camera_name(self) -> &'static str {
        match self {
            View::Head => "head",
            View::LeftWrist => "wrist_l",
            View::RightWrist => "wrist_r",
        }
    }
}

/// An RGB image, `height × width × 3`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl Rgb {
    pub fn black(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![0; (width * height * 3) as usize],
        }
    }

    pub fn at(&self, u: u32, v: u32) -> [u8; 3] {
        let i = ((v * self.width + u) * 3) as usize;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }
}

pub struct Renderer {
    inner: MjRenderer,
    width: u32,
    height: u32,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Renderer({}x{})", self.width, self.height)
    }
}

impl Renderer {
    /// A renderer for scenes compiled with a `width`×`height` offscreen buffer (`Sim::with_offscreen`).
    pub fn new(sim: &Sim, width: u32, height: u32) -> Result<Self> {
        let inner = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(0))
            .build(sim.model())
            .map_err(|e| SimError::Render {
                message: format!("{e}"),
            })?;
        Ok(Self { inner, width, height })
    }

    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Renders one view of the current state. A view the scene lacks (wrist cameras of a human) is black.
    pub fn render(&mut self, sim: &mut Sim, view: View) -> Result<Rgb> {
        let Some(cam) = sim
            .model()
            .name_to_id(MjtObjBase::mjOBJ_CAMERA, view.camera_name())
        else {
            return Ok(Rgb::black(self.width, self.height));
        };
        self.inner.set_camera(MjvCamera::new_fixed(cam));
        self.inner
            .sync_data(sim.data_mut())
            .map_err(|e| SimError::Render {
                message: format!("{e}"),
            })?;
        self.inner.render().map_err(|e| SimError::Render {
            message: format!("{e}"),
        })?;
        let pixels = self
            .inner
            .rgb_flat()
            .ok_or_else(|| SimError::Render {
                message: "RGB rendering is disabled".into(),
            })?
            .to_vec();
        Ok(Rgb {
            width: self.width,
            height: self.height,
            pixels,
        })
    }

    /// All three views (head, left wrist, right wrist), after one forward pass so geoms match the state.
    pub fn render_all(&mut self, sim: &mut Sim) -> Result<[Rgb; 3]> {
        sim.forward();
        Ok([
            self.render(sim, View::Head)?,
            self.render(sim, View::LeftWrist)?,
            self.render(sim, View::RightWrist)?,
        ])
    }
}

/// Pinhole intrinsics of a MuJoCo camera with vertical field of view `fovy_deg`, in OpenCV pixel
/// coordinates (pixel centres at integers, so the principal point is `(W − 1)/2, (H − 1)/2`).
///
/// ```
/// let k = bridgevla_sim::render::intrinsics(90.0, 112, 112);
/// assert!((k[1] - 56.0).abs() < 1e-9 && (k[2] - 55.5).abs() < 1e-12);
/// ```
pub fn intrinsics(fovy_deg: f64, width: u32, height: u32) -> [f64; 4] {
    let fy = height as f64 / 2.0 / (fovy_deg.to_radians() / 2.0).tan();
    [fy, fy, (width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0]
}
