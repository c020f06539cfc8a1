//! The running scene: a compiled MuJoCo model and its data, stepped one control frame at a time.
//!
//! Control is by end-effector targets: each frame ([`FRAME_HZ`] Hz, [`SUBSTEPS`] physics steps) takes the
//! commanded world poses of both end effectors and the gripper command ({0 = open, 1 = closed}).
//!
//! - **Robot**: two 7-DoF arms (`arm.rs`). At the start of a frame the IK (`ik.rs`, damped least squares
//!   on `mj_jacSite`) turns each commanded pose into joint targets, warm-started from the current joints;
//!   over the frame's substeps the joints move linearly to them (a kinematic joint-space drive: joint
//!   positions are written, the arm is not pushed back by contacts). [`Sim::eef_poses`] is what the arm
//!   actually reached: MuJoCo's pose of the end-effector site, not the command.
//! - **Human**: the hands are mocap bodies that move to the command (linearly, slerp for rotation).
//!
//! Grasping is kinematic, but for the robot only on contact: after a close command the fingers close
//! until *both* touch the same graspable thing (a free object, or a door / drawer handle) according to
//! MuJoCo's contact list (fingers have a contact margin equal to their gap, so a touch is reported a few
//! millimetres before any force); then the fingers stop and the object is held with its relative pose
//! frozen (a free object follows the end effector; a door or drawer follows along its joint). A close
//! that touches nothing holds nothing. The human hand has no finger physics: its close catches the
//! graspable point within [`GRASP_RADIUS`] of the grasp site. Opening releases to the physics. Objects
//! marked `fixed_until_grasped` (toast in its slot, charger in its socket) are held by the world until
//! grasped, and a mug released with its handle at a peg is hung there (held by the world again).
//!
//! ```no_run
//! use bridgevla_sim::{physics::Sim, scene::{Layout, Embodiment}};
//! let layout = Layout::empty(Embodiment::Robot);
//! let mut sim = Sim::new(&layout).unwrap();
//! let targets = sim.eef_poses();
//! sim.frame(targets, [false, false]);
//! ```

use std::rc::Rc;

use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::arm::{JOINTS, NOMINAL, base_name};
use crate::error::{Result, SimError};
use crate::geom::{from_mujoco, lerp_pose, quat_wxyz};
use crate::ik::{Ik, IkSolution, site_pose};
use crate::scene::{
    FINGER_CLOSED, FINGER_OPEN, Fixture, GRASP_OFFSET, HAND_CURL, Layout, PEGS, Shape, drawer, microwave,
};

/// Control (and recording) rate: SPEC §2's default `action_hz`.
pub const FRAME_HZ: f64 = 15.0;
pub const SUBSTEPS: usize = 14;
pub const TIMESTEP: f64 = 1.0 / (FRAME_HZ * SUBSTEPS as f64);
/// How close (metres) the grasp site must be to an object's grasp point for a close to catch it.
pub const GRASP_RADIUS: f64 = 0.045;
/// IK residuals (metres, radians) above which a frame's warm-started solve is retried from the nominal
/// posture.
pub const RESTART_POS: f64 = 2e-3;
pub const RESTART_ROT: f64 = 2e-2;
/// A finger touches a geom when MuJoCo's contact distance between them is below this (metres). The
/// fingers close by about 3 mm per substep, so a touch is seen before they press into the object.
pub const TOUCH_DISTANCE: f64 = 0.003;
/// How close a mug's handle must be to a peg tip, at release, to hang.
pub const HANG_RADIUS: f64 = 0.035;

/// What an effector holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Held {
    /// Free object `index` with its pose in the effector frame.
    Object { index: usize, rel: Isometry3<f64> },
    /// An articulated fixture's joint, grasped at `handle` with joint value `q0` and grasp-site position `g0`.
    Joint {
        joint: usize,
        q0: f64,
        g0: Vector3<f64>,
        angle0: f64,
    },
}

/// One articulated joint of a fixture (door hinge or drawer slide), with its world geometry.
#[derive(Debug, Clone)]
pub struct ArtJoint {
    pub name: &'static str,
    pub qpos: usize,
    pub dof: usize,
    pub hinge: bool,
    /// World axis along which the joint value increases (slide) or about which it turns (hinge).
    pub axis: Vector3<f64>,
    pub anchor: Vector3<f64>,
    pub range: (f64, f64),
    /// Handle point in world coordinates at joint value 0.
    pub handle0: Vector3<f64>,
}

impl ArtJoint {
    /// World position of the handle at joint value `q`.
    pub fn handle_at(&self, q: f64) -> Vector3<f64> {
        if self.hinge {
            let r = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(self.axis), q);
            self.anchor + r * (self.handle0 - self.anchor)
        } else {
            self.handle0 + self.axis * q
        }
    }

    fn angle_of(&self, p: &Vector3<f64>) -> f64 {
        let a = self.axis.normalize();
        let v = p - self.anchor;
        let v = v - a * a.dot(&v);
        let r0 = self.handle0 - self.anchor;
        let r0 = r0 - a * a.dot(&r0);
        let cross = r0.cross(&v);
        cross.dot(&a).atan2(r0.dot(&v))
    }
}

#[derive(Debug, Clone)]
struct ObjSlot {
    qpos: usize,
    dof: usize,
    /// World pose the world holds it at (fixed until grasped, or hung).
    world_hold: Option<Isometry3<f64>>,
}

/// What a finger touch can grasp: a free object or an articulated joint's handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Graspable {
    Object(usize),
    Joint(usize),
}

/// The robot's arms: the IK, the joint values they hold, and what the fingers can touch.
struct Arms {
    ik: Ik,
    q: [[f64; JOINTS]; 2],
    /// The two finger geoms of each side.
    finger_geoms: [[usize; 2]; 2],
    /// Mocap ids of the arm bases (moved away only to render without the arms).
    base_mocap: [usize; 2],
    base_pos: [[f64; 3]; 2],
    /// Geom id -> what touching it grasps.
    graspable: Vec<Option<Graspable>>,
    /// The IK solution of the latest frame per side.
    last: [Option<IkSolution>; 2],
}

/// The live simulation of one [`Layout`].
pub struct Sim {
    layout: Layout,
    data: MjData<Rc<MjModel>>,
    head_mocap: usize,
    /// Mocap ids of the human hands (the robot's end effectors hang off its arms instead).
    eef_mocap: Option<[usize; 2]>,
    arms: Option<Arms>,
    /// End-effector poses as reached (robot: MuJoCo's site poses; human: the mocap hands).
    eef: [Isometry3<f64>; 2],
    /// Effectors moved out of view for a render; `eef` keeps the logical poses meanwhile.
    hidden: bool,
    /// qpos addresses of the finger joints per side (gripper: 2 slides, hand: 5 hinges).
    fingers: [Vec<(usize, usize)>; 2],
    objects: Vec<ObjSlot>,
    pub(crate) joints: Vec<ArtJoint>,
    held: [Option<Held>; 2],
    grip: [bool; 2],
    /// Commanded end-effector poses of the latest frame.
    targets: [Isometry3<f64>; 2],
    head: Isometry3<f64>,
    /// Per-side closure in [0, 1] (animates fingers).
    closure: [f64; 2],
    frame: usize,
    /// Mug index -> peg side it hangs on.
    hung: Vec<Option<usize>>,
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str, what: &'static str) -> Result<usize> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::MissingName {
        kind: what,
        name: name.to_string(),
    })
}

impl Sim {
    /// Compiles the layout (at a 1×1 offscreen size: rendering builds its own model copy) and resets it.
    pub fn new(layout: &Layout) -> Result<Self> {
        Self::with_offscreen(layout, 1, 1)
    }

    pub fn with_offscreen(layout: &Layout, width: u32, height: u32) -> Result<Self> {
        let xml = layout.to_mjcf(width, height);
        let model = MjModel::from_xml_string(&xml).map_err(|e| SimError::Compile {
            message: format!("{e}"),
        })?;
        let model = Rc::new(model);
        let m: &MjModel = &model;
        let body = |n: &str| id(m, MjtObjBase::mjOBJ_BODY, n, "body");
        let joint = |n: &str| id(m, MjtObjBase::mjOBJ_JOINT, n, "joint");
        let mocap_of = |b: usize| m.body_mocapid()[b] as usize;
        let head_mocap = mocap_of(body("head")?);
        let human = layout.embodiment.is_human();
        let eef_mocap = if human {
            Some([mocap_of(body("eef_l")?), mocap_of(body("eef_r")?)])
        } else {
            None
        };
        let mut fingers: [Vec<(usize, usize)>; 2] = [Vec::new(), Vec::new()];
        for (s, side) in ["l", "r"].iter().enumerate() {
            let names: Vec<String> = if layout.embodiment.is_human() {
                (0..5).map(|i| format!("hf_{side}{i}")).collect()
            } else {
                vec![format!("finger_{side}1"), format!("finger_{side}2")]
            };
            for n in names {
                let j = joint(&n)?;
                fingers[s].push((m.jnt_qposadr()[j] as usize, m.jnt_dofadr()[j] as usize));
            }
        }
        let mut objects = Vec::new();
        for o in &layout.objects {
            let j = joint(&format!("{}_free", o.body_name()))?;
            objects.push(ObjSlot {
                qpos: m.jnt_qposadr()[j] as usize,
                dof: m.jnt_dofadr()[j] as usize,
                world_hold: o.fixed_until_grasped.then_some(o.pose),
            });
        }
        let mut joints = Vec::new();
        let mut initial = Vec::new();
        for f in &layout.fixtures {
            match f {
                Fixture::Microwave { at, door } => {
                    let j = joint("mw_hinge")?;
                    let anchor = Vector3::new(
                        at[0] - microwave::HALF_DEPTH - 0.002,
                        at[1] + microwave::HALF_WIDTH,
                        0.0,
                    );
                    let h = microwave::HANDLE;
                    joints.push(ArtJoint {
                        name: "mw_hinge",
                        qpos: m.jnt_qposadr()[j] as usize,
                        dof: m.jnt_dofadr()[j] as usize,
                        hinge: true,
                        axis: -Vector3::z(),
                        anchor: Vector3::new(anchor.x, anchor.y, crate::scene::TABLE_Z),
                        range: (0.0, microwave::DOOR_MAX),
                        handle0: Vector3::new(anchor.x + h[0], anchor.y + h[1], crate::scene::TABLE_Z + h[2]),
                    });
                    initial.push(*door);
                }
                Fixture::Drawer { at, open } => {
                    let j = joint("drawer_slide")?;
                    let h = drawer::HANDLE;
                    joints.push(ArtJoint {
                        name: "drawer_slide",
                        qpos: m.jnt_qposadr()[j] as usize,
                        dof: m.jnt_dofadr()[j] as usize,
                        hinge: false,
                        axis: -Vector3::x(),
                        anchor: Vector3::new(at[0], at[1], crate::scene::TABLE_Z),
                        range: (0.0, drawer::TRAVEL),
                        handle0: Vector3::new(at[0] + h[0], at[1] + h[1], crate::scene::TABLE_Z + h[2]),
                    });
                    initial.push(*open);
                }
                _ => {}
            }
        }
        let arms = if human {
            None
        } else {
            Some(Self::build_arms(&model, layout, &joints)?)
        };
        let mut data = MjData::new(model.clone());
        for (j, q) in joints.iter().zip(initial) {
            data.qpos_mut()[j.qpos] = q;
        }
        let n_obj = objects.len();
        let mut sim = Self {
            layout: layout.clone(),
            data,
            head_mocap,
            eef_mocap,
            arms,
            eef: layout.rest,
            hidden: false,
            fingers,
            objects,
            joints,
            held: [None, None],
            grip: [false, false],
            targets: layout.rest,
            head: layout.head,
            closure: [0.0, 0.0],
            frame: 0,
            hung: vec![None; n_obj],
        };
        sim.set_head(layout.head);
        if let Some(arms) = sim.arms.as_mut() {
            // The arms start at the rest poses, solved from the nominal posture with a generous budget.
            arms.ik.config.max_iterations = 400;
            for (s, nominal) in NOMINAL.iter().enumerate() {
                let sol = arms.ik.solve(s, nominal, &layout.rest[s]);
                arms.q[s] = sol.q;
                arms.last[s] = Some(sol);
            }
            arms.ik.config.max_iterations = crate::ik::IkConfig::default().max_iterations;
        } else {
            for s in 0..2 {
                sim.set_mocap(s, &layout.rest[s]);
            }
        }
        sim.apply_kinematics();
        sim.data.forward();
        // Let objects settle onto their supports before the first frame.
        for _ in 0..SUBSTEPS * 4 {
            sim.apply_kinematics();
            sim.data.step();
        }
        // `step` integrated past the written arm joints: write them again so the data is the state.
        sim.apply_kinematics();
        sim.data.forward();
        Ok(sim)
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The compiled model, shared (e.g. to build an [`Ik`] of one's own).
    pub fn model_rc(&self) -> Rc<MjModel> {
        self.data.model_clone()
    }

    /// The live MuJoCo data (read-only).
    pub fn data(&self) -> &MjData<Rc<MjModel>> {
        &self.data
    }

    /// Joint values of arm `side` (robot only).
    pub fn arm_q(&self, side: usize) -> Option<[f64; JOINTS]> {
        self.arms.as_ref().map(|a| a.q[side])
    }

    /// The IK solution of the latest frame for arm `side` (robot only): its residual says how far the
    /// reached pose is from the commanded one.
    pub fn ik_solution(&self, side: usize) -> Option<IkSolution> {
        self.arms.as_ref().and_then(|a| a.last[side])
    }

    /// Commanded end-effector poses of the latest frame (the rest poses before the first).
    pub fn commanded(&self) -> [Isometry3<f64>; 2] {
        self.targets
    }

    fn build_arms(model: &Rc<MjModel>, layout: &Layout, joints: &[ArtJoint]) -> Result<Arms> {
        let m: &MjModel = model;
        let ik = Ik::new(model.clone())?;
        let geom = |n: &str| id(m, MjtObjBase::mjOBJ_GEOM, n, "geom");
        let finger_geoms = [
            [geom("finger_l1")?, geom("finger_l2")?],
            [geom("finger_r1")?, geom("finger_r2")?],
        ];
        let mut base_mocap = [0; 2];
        let mut base_pos = [[0.0; 3]; 2];
        for (s, tag) in ["l", "r"].iter().enumerate() {
            let b = id(m, MjtObjBase::mjOBJ_BODY, &base_name(tag), "body")?;
            base_mocap[s] = m.body_mocapid()[b] as usize;
            base_pos[s] = m.body_pos()[b];
        }
        let mut graspable = vec![None; m.geom_bodyid().len()];
        for (i, o) in layout.objects.iter().enumerate() {
            let b = id(m, MjtObjBase::mjOBJ_BODY, &o.body_name(), "body")?;
            for (g, &gb) in m.geom_bodyid().iter().enumerate() {
                if gb as usize == b {
                    graspable[g] = Some(Graspable::Object(i));
                }
            }
        }
        for (ji, j) in joints.iter().enumerate() {
            let handle = match j.name {
                "mw_hinge" => "mw_handle",
                _ => "drawer_handle",
            };
            graspable[geom(handle)?] = Some(Graspable::Joint(ji));
        }
        Ok(Arms {
            ik,
            q: NOMINAL,
            finger_geoms,
            base_mocap,
            base_pos,
            graspable,
            last: [None, None],
        })
    }

    pub(crate) fn data_mut(&mut self) -> &mut MjData<Rc<MjModel>> {
        &mut self.data
    }

    pub fn frame_index(&self) -> usize {
        self.frame
    }

    /// End-effector poses [left, right] in the world frame, as reached: for the robot MuJoCo's pose of
    /// the end-effector sites `eef_site_l` / `eef_site_r` (which may differ from the command where the
    /// arm cannot reach it), for a human the hands.
    pub fn eef_poses(&self) -> [Isometry3<f64>; 2] {
        self.eef
    }

    pub fn grip(&self) -> [bool; 2] {
        self.grip
    }

    pub fn held(&self) -> [Option<Held>; 2] {
        self.held
    }

    /// MuJoCo-convention head camera pose.
    pub fn head(&self) -> Isometry3<f64> {
        self.head
    }

    pub fn grasp_point(&self, side: usize) -> Vector3<f64> {
        (self.eef[side] * Point3::new(0.0, 0.0, GRASP_OFFSET)).coords
    }

    /// World pose of free object `i`.
    pub fn object_pose(&self, i: usize) -> Isometry3<f64> {
        let q = self.data.qpos();
        let a = self.objects[i].qpos;
        from_mujoco(
            &[q[a], q[a + 1], q[a + 2]],
            &[q[a + 3], q[a + 4], q[a + 5], q[a + 6]],
        )
    }

    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.layout.object(name).map(|(i, _)| i)
    }

    /// Which effector holds object `i`, if any.
    pub fn holder_of(&self, i: usize) -> Option<usize> {
        (0..2).find(|&s| matches!(self.held[s], Some(Held::Object { index, .. }) if index == i))
    }

    /// Whether the world holds object `i` (still in its slot/socket, or hung on a peg).
    pub fn world_held(&self, i: usize) -> bool {
        self.objects[i].world_hold.is_some()
    }

    /// Peg side (0 = left, 1 = right) object `i` hangs on.
    pub fn hung_on(&self, i: usize) -> Option<usize> {
        self.hung[i]
    }

    /// Joint value of an articulated fixture joint (`mw_hinge`, `drawer_slide`).
    pub fn joint_value(&self, name: &str) -> Option<f64> {
        self.joints
            .iter()
            .find(|j| j.name == name)
            .map(|j| self.data.qpos()[j.qpos])
    }

    pub fn joint(&self, name: &str) -> Option<&ArtJoint> {
        self.joints.iter().find(|j| j.name == name)
    }

    /// Which effector holds joint `name`, if any.
    pub fn joint_holder(&self, name: &str) -> Option<usize> {
        let ji = self.joints.iter().position(|j| j.name == name)?;
        (0..2).find(|&s| matches!(self.held[s], Some(Held::Joint { joint, .. }) if joint == ji))
    }

    /// Moves the head camera (a human's head moves every frame; a robot's stays put at evaluation).
    pub fn set_head(&mut self, pose: Isometry3<f64>) {
        self.head = pose;
        let t = pose.translation.vector;
        self.data.mocap_pos_mut()[self.head_mocap] = [t.x, t.y, t.z];
        self.data.mocap_quat_mut()[self.head_mocap] = quat_wxyz(&pose.rotation);
    }

    /// Moves both effectors' geometry (the robot's whole arms with their grippers, or the human hands)
    /// far out of view (or back), without changing their logical poses or what they hold: renders
    /// without them show what the effectors cover. Call with `false` before stepping again.
    pub fn set_effectors_hidden(&mut self, hidden: bool) {
        self.hidden = hidden;
        let lift = if hidden { 10.0 } else { 0.0 };
        if let Some(arms) = &self.arms {
            // The whole arm hangs off its mocap base: lifting the base lifts arm, gripper and camera.
            for s in 0..2 {
                let mut p = arms.base_pos[s];
                p[2] += lift;
                self.data.mocap_pos_mut()[arms.base_mocap[s]] = p;
            }
        } else {
            for s in 0..2 {
                let p = Self::translate(&self.eef[s], Vector3::new(0.0, 0.0, lift));
                self.set_mocap(s, &p);
            }
        }
        if !hidden {
            self.data.kinematics();
        }
    }

    fn set_mocap(&mut self, side: usize, pose: &Isometry3<f64>) {
        let Some(ids) = self.eef_mocap else {
            return;
        };
        let t = pose.translation.vector;
        let m = ids[side];
        self.data.mocap_pos_mut()[m] = [t.x, t.y, t.z];
        self.data.mocap_quat_mut()[m] = quat_wxyz(&pose.rotation);
    }

    fn set_object_pose(&mut self, i: usize, pose: &Isometry3<f64>) {
        let (a, d) = (self.objects[i].qpos, self.objects[i].dof);
        let t = pose.translation.vector;
        let q = quat_wxyz(&pose.rotation);
        let qpos = self.data.qpos_mut();
        qpos[a..a + 3].copy_from_slice(&[t.x, t.y, t.z]);
        qpos[a + 3..a + 7].copy_from_slice(&q);
        self.data.qvel_mut()[d..d + 6].fill(0.0);
    }

    /// Runs one control frame: effectors move to `targets`, grippers take `grip` (true = closed).
    pub fn frame(&mut self, mut targets: [Isometry3<f64>; 2], grip: [bool; 2]) {
        let start = self.eef;
        for (t, now) in targets.iter_mut().zip(&start) {
            let finite = t.translation.vector.iter().all(|v| v.is_finite())
                && t.rotation.coords.iter().all(|v| v.is_finite());
            if !finite {
                // A non-finite command (a diverged policy) holds the effector where it is.
                *t = *now;
            }
        }
        let robot = self.arms.is_some();
        for (s, &closed) in grip.iter().enumerate() {
            if closed && !self.grip[s] && !robot {
                self.try_grasp(s);
            } else if !closed && self.grip[s] {
                self.release(s);
            }
        }
        self.grip = grip;
        // Robot: joint targets for the whole frame, warm-started from the joints the arm holds now.
        let mut q_from = [[0.0; JOINTS]; 2];
        let mut q_to = [[0.0; JOINTS]; 2];
        if let Some(arms) = self.arms.as_mut() {
            for s in 0..2 {
                let mut sol = arms.ik.solve(s, &arms.q[s], &targets[s]);
                if sol.pos_err > RESTART_POS || sol.rot_err > RESTART_ROT {
                    // The warm start is stuck (a joint limit, or a posture branch that cannot reach the
                    // target): a fresh solve from the nominal posture usually finds the target; the arm
                    // then swings there within this frame.
                    let fresh = arms.ik.solve(s, &NOMINAL[s], &targets[s]);
                    let cost = |x: &IkSolution| x.pos_err.powi(2) + x.rot_err.powi(2);
                    if cost(&fresh) < cost(&sol) {
                        sol = fresh;
                    }
                }
                q_from[s] = arms.q[s];
                q_to[s] = sol.q;
                arms.last[s] = Some(sol);
            }
        }
        for k in 0..SUBSTEPS {
            let u = (k + 1) as f64 / SUBSTEPS as f64;
            for s in 0..2 {
                if let Some(arms) = self.arms.as_mut() {
                    for j in 0..JOINTS {
                        arms.q[s][j] = q_from[s][j] + (q_to[s][j] - q_from[s][j]) * u;
                    }
                } else {
                    let p = lerp_pose(&start[s], &targets[s], u);
                    self.eef[s] = p;
                    self.set_mocap(s, &p);
                }
                let goal = if self.grip[s] { 1.0 } else { 0.0 };
                // A robot gripper that holds something stays where its fingers touched it.
                let stopped = robot && self.grip[s] && self.held[s].is_some();
                if !stopped {
                    self.closure[s] += (goal - self.closure[s]).clamp(-0.08, 0.08);
                }
            }
            self.apply_kinematics();
            self.data.step();
            if robot {
                for s in 0..2 {
                    if self.grip[s] && self.held[s].is_none() {
                        self.grasp_on_contact(s);
                    }
                }
            }
        }
        self.targets = targets;
        // Leave the data consistent with the state (`step` integrated past the written joints), so site
        // poses, renders and `eef_poses` agree exactly.
        self.apply_kinematics();
        self.frame += 1;
    }

    /// Recomputes forward kinematics (cheap), e.g. before rendering so geoms match the state exactly.
    pub fn forward(&mut self) {
        self.apply_kinematics();
        self.data.forward();
    }

    fn apply_kinematics(&mut self) {
        if let Some(arms) = &self.arms {
            for s in 0..2 {
                let idx = arms.ik.arm(s);
                for j in 0..JOINTS {
                    self.data.qpos_mut()[idx.qpos[j]] = arms.q[s][j];
                    self.data.qvel_mut()[idx.dof[j]] = 0.0;
                }
            }
        }
        for s in 0..2 {
            let c = self.closure[s];
            let human = self.layout.embodiment.is_human();
            for &(qa, da) in &self.fingers[s] {
                self.data.qpos_mut()[qa] = if human {
                    c * HAND_CURL
                } else {
                    FINGER_OPEN - c * (FINGER_OPEN - FINGER_CLOSED)
                };
                self.data.qvel_mut()[da] = 0.0;
            }
        }
        if let Some(arms) = &self.arms
            && !self.hidden
        {
            // The reached end-effector poses, from MuJoCo's kinematics of the joints just written.
            self.data.kinematics();
            for s in 0..2 {
                self.eef[s] = site_pose(&self.data, arms.ik.arm(s).site);
            }
        }
        for i in 0..self.objects.len() {
            if let Some(p) = self.objects[i].world_hold {
                self.set_object_pose(i, &p);
            }
        }
        for s in 0..2 {
            match self.held[s] {
                Some(Held::Object { index, rel }) => {
                    let p = self.eef[s] * rel;
                    self.set_object_pose(index, &p);
                }
                Some(Held::Joint {
                    joint,
                    q0,
                    g0,
                    angle0,
                }) => {
                    let g = self.grasp_point(s);
                    let j = &self.joints[joint];
                    let q = if j.hinge {
                        q0 + (j.angle_of(&g) - angle0)
                    } else {
                        q0 + j.axis.dot(&(g - g0))
                    };
                    let q = q.clamp(j.range.0, j.range.1);
                    let (qa, da) = (j.qpos, j.dof);
                    self.data.qpos_mut()[qa] = q;
                    self.data.qvel_mut()[da] = 0.0;
                }
                None => {}
            }
        }
    }

    /// Grasp point of free object `i` in world coordinates (its body origin, or the top of tall things).
    pub fn object_grasp_point(&self, i: usize) -> Vector3<f64> {
        (self.object_pose(i) * grasp_local(&self.layout.objects[i].shape)).coords
    }

    /// Robot: holds what both fingers of `side` touch, if anything (nearest grasp point first).
    fn grasp_on_contact(&mut self, side: usize) {
        let Some(arms) = &self.arms else {
            return;
        };
        let fingers = arms.finger_geoms[side];
        let mut touched: [Vec<Graspable>; 2] = [Vec::new(), Vec::new()];
        for c in self.data.contact() {
            // MuJoCo's box–box collider may report pairs somewhat beyond the margin: judge by distance.
            if c.dist > TOUCH_DISTANCE {
                continue;
            }
            let (g1, g2) = (c.geom1 as usize, c.geom2 as usize);
            for (f, list) in fingers.iter().zip(touched.iter_mut()) {
                let other = if g1 == *f {
                    g2
                } else if g2 == *f {
                    g1
                } else {
                    continue;
                };
                if let Some(Some(g)) = arms.graspable.get(other)
                    && !list.contains(g)
                {
                    list.push(*g);
                }
            }
        }
        let g = self.grasp_point(side);
        let other = self.held[1 - side];
        let mut best: Option<(f64, Held)> = None;
        for cand in touched[0].iter().filter(|c| touched[1].contains(c)) {
            let (d, h) = match *cand {
                Graspable::Object(i) => {
                    if matches!(other, Some(Held::Object { index, .. }) if index == i) {
                        continue;
                    }
                    let rel = self.eef[side].inverse() * self.object_pose(i);
                    (
                        (self.object_grasp_point(i) - g).norm(),
                        Held::Object { index: i, rel },
                    )
                }
                Graspable::Joint(ji) => {
                    if matches!(other, Some(Held::Joint { joint, .. }) if joint == ji) {
                        continue;
                    }
                    let j = &self.joints[ji];
                    let q = self.data.qpos()[j.qpos];
                    (
                        (j.handle_at(q) - g).norm(),
                        Held::Joint {
                            joint: ji,
                            q0: q,
                            g0: g,
                            angle0: j.angle_of(&g),
                        },
                    )
                }
            };
            if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                best = Some((d, h));
            }
        }
        if let Some((_, h)) = best {
            self.hold(side, h);
        }
    }

    fn hold(&mut self, side: usize, h: Held) {
        if let Held::Object { index, .. } = h {
            self.objects[index].world_hold = None;
            self.hung[index] = None;
        }
        self.held[side] = Some(h);
    }

    /// Human: catches the graspable point nearest the grasp site within [`GRASP_RADIUS`].
    fn try_grasp(&mut self, side: usize) {
        let g = self.grasp_point(side);
        let other = self.held[1 - side];
        let mut best: Option<(f64, Held)> = None;
        for i in 0..self.objects.len() {
            if matches!(other, Some(Held::Object { index, .. }) if index == i) {
                continue;
            }
            let d = (self.object_grasp_point(i) - g).norm();
            if d < GRASP_RADIUS && best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                let rel = self.eef[side].inverse() * self.object_pose(i);
                best = Some((d, Held::Object { index: i, rel }));
            }
        }
        for (ji, j) in self.joints.iter().enumerate() {
            if matches!(other, Some(Held::Joint { joint, .. }) if joint == ji) {
                continue;
            }
            let q = self.data.qpos()[j.qpos];
            let d = (j.handle_at(q) - g).norm();
            if d < GRASP_RADIUS && best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                best = Some((
                    d,
                    Held::Joint {
                        joint: ji,
                        q0: q,
                        g0: g,
                        angle0: j.angle_of(&g),
                    },
                ));
            }
        }
        if let Some((_, h)) = best {
            self.hold(side, h);
        }
    }

    fn release(&mut self, side: usize) {
        if let Some(Held::Object { index, .. }) = self.held[side]
            && let Shape::Mug { radius, .. } = self.layout.objects[index].shape
        {
            // A mug released with its handle on a peg hangs there.
            let handle = self.object_pose(index) * Point3::new(radius + 0.02, 0.0, 0.012);
            for f in &self.layout.fixtures {
                if let Fixture::MugHolder { at } = f {
                    for (k, peg) in PEGS.iter().enumerate() {
                        let tip =
                            Vector3::new(at[0] + peg[0], at[1] + peg[1], crate::scene::TABLE_Z + peg[2]);
                        if (handle.coords - tip).norm() < HANG_RADIUS {
                            self.objects[index].world_hold = Some(self.object_pose(index));
                            self.hung[index] = Some(k);
                        }
                    }
                }
            }
        }
        self.held[side] = None;
    }

    /// A world-frame translation helper for tasks.
    pub fn translate(p: &Isometry3<f64>, d: Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(p.translation.vector + d), p.rotation)
    }
}

/// Where on an object (its local frame) an effector holds it: tall objects at their top, others at the
/// centre.
pub fn grasp_local(shape: &Shape) -> Point3<f64> {
    match *shape {
        Shape::Mug { half_height, .. } => Point3::new(0.0, 0.0, half_height - 0.015),
        Shape::Cylinder { half_height, .. } if half_height > 0.04 => {
            Point3::new(0.0, 0.0, half_height - 0.02)
        }
        Shape::Box { half } if half[2] > 0.04 => Point3::new(0.0, 0.0, half[2] - 0.02),
        Shape::Bowl { radius, .. } => Point3::new(radius - 0.008, 0.0, 0.0),
        _ => Point3::origin(),
    }
}
