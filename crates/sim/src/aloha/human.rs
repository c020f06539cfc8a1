//! A human in the ALOHA scenes (`sim collect --embodiment human_lab --tasks aloha_*`): the same scene and
//! the same physics, seen with skin-coloured hands where the grippers are, no arms, and a swaying head
//! camera where the `top` camera is — the benchmark's human embodiment ([`crate::embodiment`]) on the
//! wheel's scenes.
//!
//! The arms still do the work, invisibly: their geoms are moved to [`HIDDEN_GROUP`], which MuJoCo's
//! default visual options do not draw, and they keep their contacts, so the objects move as under the
//! robot and the original contact-based reward stages still apply. What is drawn instead are mocap bodies
//! (no contacts, no mass): a hand per side at [`HumanStyle::hand_pose`] of the gripper's pose — the same
//! grasp point, a hand's rotation — with fingers curling as the gripper closes, and a head body carrying
//! the `human_head` camera (the `top` camera's field of view) that [`HumanStyle::head_pose`] sways.
//!
//! Frames: the wheel's end-effector frame has x along the approach and y along the fingers; the
//! benchmark's effector frame, which [`HumanStyle`] works in, has z along the approach and its grasp point
//! [`GRASP_OFFSET`] along z. [`benchmark_frame`] converts, keeping the grasp point at the ALOHA tool point.
//!
//! ```
//! use bridgevla_sim::aloha::human::benchmark_frame;
//! use nalgebra::{Isometry3, Point3, Vector3};
//! let tcp = Isometry3::translation(0.1, 0.5, 0.2);
//! let g = benchmark_frame(&tcp);
//! let grasp = g * Point3::new(0.0, 0.0, bridgevla_sim::scene::GRASP_OFFSET);
//! assert!((grasp.coords - tcp.translation.vector).norm() < 1e-12);
//! // The approach axis is the same one: ALOHA's x, the benchmark's z.
//! assert!((g.rotation * Vector3::z() - tcp.rotation * Vector3::x()).norm() < 1e-12);
//! ```

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_editing::MjsGeom;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::sim::{FINGER_CLOSED, FINGER_OPEN, FRAME_HZ, HIDDEN_GROUP};
use crate::embodiment::HumanStyle;
use crate::error::{Result, SimError};
use crate::geom::quat_wxyz;
use crate::scene::hand as shape;
use crate::scene::{GRASP_OFFSET, HAND_CURL};

/// The head camera of a human scene (the `top` camera stays, fixed, for reference).
pub const HEAD_CAMERA: &str = "human_head";
const HEAD_BODY: &str = "human_head";

fn hand_body(side: usize) -> String {
    format!("human_hand_{}", ["l", "r"][side])
}

fn finger_body(side: usize, i: usize) -> String {
    format!("human_finger_{}{i}", ["l", "r"][side])
}

/// The benchmark-convention effector pose (z = approach) whose grasp point is the ALOHA tool point `tcp`.
pub fn benchmark_frame(tcp: &Isometry3<f64>) -> Isometry3<f64> {
    // ALOHA x (approach) → z, y (fingers) stays y: a quarter turn about y.
    let r = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
    tcp * Isometry3::from_parts(Translation3::identity(), r) * Translation3::new(0.0, 0.0, -GRASP_OFFSET)
}

/// How far the hand is closed for a gripper `opening` (0 open … 1 closed).
pub fn closure(opening: f64) -> f64 {
    ((FINGER_OPEN - opening) / (FINGER_OPEN - FINGER_CLOSED)).clamp(0.0, 1.0)
}

/// World poses of the five finger bodies of `side`'s hand at `hand`, closed by `closure` ∈ [0, 1]:
/// fingers curl about the hand's −x towards the palm side (+y), the thumb swings about z.
pub fn finger_poses(side: usize, hand: &Isometry3<f64>, closure: f64) -> [Isometry3<f64>; 5] {
    let curl = closure * HAND_CURL;
    let finger = |x: f64| {
        hand * Translation3::new(x, 0.0, shape::FINGER_Z)
            * UnitQuaternion::from_axis_angle(&-Vector3::x_axis(), curl)
    };
    [
        finger(shape::FINGER_X[0]),
        finger(shape::FINGER_X[1]),
        finger(shape::FINGER_X[2]),
        finger(shape::FINGER_X[3]),
        hand * Translation3::new(shape::thumb_x(side), shape::THUMB[1], shape::THUMB[2])
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), curl),
    ]
}

fn edit_err(e: impl std::fmt::Display) -> SimError {
    SimError::Compile {
        message: format!("adding the human bodies to the ALOHA scene: {e}"),
    }
}

fn visual(geom: &mut MjsGeom, kind: MjtGeomBase, size: [f64; 3], rgba: [f32; 4]) {
    geom.set_type(kind);
    *geom.size_mut() = size;
    *geom.rgba_mut() = rgba;
    geom.set_contype(0);
    geom.set_conaffinity(0);
}

/// Turns a robot scene's spec into the human one: arms hidden, hands and the head camera added.
pub(crate) fn humanize(spec: &mut MjSpec) -> Result<()> {
    let fovy = spec
        .camera(super::render::CAMERAS[0])
        .ok_or_else(|| SimError::MissingName {
            kind: "camera",
            name: super::render::CAMERAS[0].to_string(),
        })?
        .fovy();
    for geom in spec.geom_iter_mut() {
        if geom.name().starts_with("vx300s_") {
            geom.set_group(HIDDEN_GROUP);
        }
    }
    let world = spec.world_body_mut();
    let head = world.add_body();
    head.set_name(HEAD_BODY).map_err(edit_err)?;
    head.set_mocap(true);
    let cam = head.add_camera();
    cam.set_name(HEAD_CAMERA).map_err(edit_err)?;
    cam.set_fovy(fovy);
    for side in 0..2 {
        let hand = world.add_body();
        hand.set_name(&hand_body(side)).map_err(edit_err)?;
        hand.set_mocap(true);
        // The benchmark's hand shape, its fingers separate mocap bodies (joints would change the wheel's
        // keyframe's qpos size).
        visual(
            hand.add_geom(),
            MjtGeomBase::mjGEOM_ELLIPSOID,
            shape::PALM,
            shape::SKIN,
        );
        let arm = hand.add_geom();
        visual(
            arm,
            MjtGeomBase::mjGEOM_CAPSULE,
            [shape::SLEEVE_RADIUS, 0.0, 0.0],
            shape::SLEEVE,
        );
        *arm.fromto_mut() = shape::SLEEVE_FROMTO;
        for i in 0..5 {
            let f = world.add_body();
            f.set_name(&finger_body(side, i)).map_err(edit_err)?;
            f.set_mocap(true);
            let g = f.add_geom();
            let (radius, tip) = if i < 4 {
                (shape::FINGER_RADIUS, [0.0, 0.0, shape::FINGER_LENGTH])
            } else {
                let t = shape::THUMB_TIP;
                (shape::THUMB_RADIUS, [shape::thumb_x(side) * t[0], t[1], t[2]])
            };
            visual(g, MjtGeomBase::mjGEOM_CAPSULE, [radius, 0.0, 0.0], shape::SKIN);
            *g.fromto_mut() = [0.0, 0.0, 0.0, tip[0], tip[1], tip[2]];
        }
    }
    Ok(())
}

/// The mocap slots of a human scene's head, hands and fingers.
#[derive(Debug, Clone)]
pub(crate) struct HumanBodies {
    head: usize,
    hands: [usize; 2],
    fingers: [[usize; 5]; 2],
    pub(crate) head_camera: usize,
}

impl HumanBodies {
    pub(crate) fn resolve(m: &MjModel) -> Result<Self> {
        let mocap = |name: &str| -> Result<usize> {
            let body = m
                .name_to_id(MjtObjBase::mjOBJ_BODY, name)
                .ok_or_else(|| SimError::MissingName {
                    kind: "body",
                    name: name.to_string(),
                })?;
            usize::try_from(m.body_mocapid()[body]).map_err(|_| SimError::MissingName {
                kind: "mocap body",
                name: name.to_string(),
            })
        };
        let mut fingers = [[0; 5]; 2];
        for (side, f) in fingers.iter_mut().enumerate() {
            for (i, slot) in f.iter_mut().enumerate() {
                *slot = mocap(&finger_body(side, i))?;
            }
        }
        Ok(Self {
            head: mocap(HEAD_BODY)?,
            hands: [mocap(&hand_body(0))?, mocap(&hand_body(1))?],
            fingers,
            head_camera: m
                .name_to_id(MjtObjBase::mjOBJ_CAMERA, HEAD_CAMERA)
                .ok_or_else(|| SimError::MissingName {
                    kind: "camera",
                    name: HEAD_CAMERA.to_string(),
                })?,
        })
    }

    /// Writes the head (MuJoCo camera convention: looks down −z, y up) and the hands closed by `closure`.
    pub(crate) fn write(
        &self,
        data: &mut MjData<std::rc::Rc<MjModel>>,
        head: &Isometry3<f64>,
        hands: &[Isometry3<f64>; 2],
        closure: [f64; 2],
    ) {
        let mut put = |slot: usize, p: &Isometry3<f64>| {
            let t = p.translation.vector;
            data.mocap_pos_mut()[slot] = [t.x, t.y, t.z];
            data.mocap_quat_mut()[slot] = quat_wxyz(&p.rotation);
        };
        put(self.head, head);
        for side in 0..2 {
            put(self.hands[side], &hands[side]);
            for (slot, p) in self.fingers[side]
                .iter()
                .zip(finger_poses(side, &hands[side], closure[side]))
            {
                put(*slot, &p);
            }
        }
    }
}

/// The hand a human holds where the gripper's tool point is at `tcp`, at frame `t` (50 Hz).
pub fn hand_pose(style: &HumanStyle, side: usize, tcp: &Isometry3<f64>, t: usize) -> Isometry3<f64> {
    style.hand_pose_at(side, &benchmark_frame(tcp), t as f64 / FRAME_HZ)
}

/// The human's head camera at frame `t` (50 Hz), swaying about `base` (MuJoCo camera convention).
pub fn head_pose(style: &HumanStyle, base: &Isometry3<f64>, t: usize) -> Isometry3<f64> {
    style.head_pose_at(base, t as f64 / FRAME_HZ)
}
