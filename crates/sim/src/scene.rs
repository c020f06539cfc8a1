//! Procedural tabletop scenes: a [`Layout`] (what stands where, decided by a task from a seed) and its
//! MJCF text (generated here, no asset files). World = the robot base frame: x forward, y left, z up,
//! table top at `TABLE_Z`. Lengths in metres, angles in radians.
//!
//! Every scene holds, besides the task's fixtures and objects:
//! - a mocap body `head` whose frame *is* the MuJoCo head camera frame (looks down −z, y up);
//! - two effector bodies `eef_l`, `eef_r` (z = approach direction): for the robot the parallel grippers
//!   at the flanges of two 7-DoF arms on a torso (see `arm.rs`), each with a wrist camera (fingers along
//!   the body's y); for a human mocap-driven skin-coloured hands with curling fingers (no arms). Each has
//!   a site `grasp_l` / `grasp_r` at [`GRASP_OFFSET`] along z, where objects are held.
//!
//! Contacts: the robot's fingers collide with graspable geoms only (free objects and the door and drawer
//! handles, which take `conaffinity` 3), so a touch can trigger a grasp (see `physics.rs`); arm links,
//! palms and human hands are visual.
//!
//! ```
//! use bridgevla_sim::scene::{Layout, Embodiment, Fixture};
//! let mut layout = Layout::empty(Embodiment::Robot);
//! layout.fixtures.push(Fixture::Drawer { at: [0.95, -0.2], open: 0.0 });
//! let xml = layout.to_mjcf(112, 112);
//! assert!(xml.contains(r#"<joint name="drawer_slide""#));
//! assert!(xml.contains(r#"<camera name="wrist_l""#));
//! ```

use std::fmt::Write as _;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::geom::{iso, look_at, mjcf_pose};

pub const TABLE_Z: f64 = 0.75;
/// Where on the effector's z axis (approach direction) a held object's grasp point sits.
pub const GRASP_OFFSET: f64 = 0.045;
/// Gripper finger half-opening when open (metres along the body's y).
pub const FINGER_OPEN: f64 = 0.046;
pub const FINGER_CLOSED: f64 = 0.008;
/// Human finger curl when the hand is closed (radians).
pub const HAND_CURL: f64 = 1.3;
pub const HEAD_FOVY_DEG: f64 = 65.0;
pub const WRIST_FOVY_DEG: f64 = 75.0;

/// Who acts in the scene (SPEC §2 source kinds).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Embodiment {
    Robot,
    HumanLab,
    HumanWild,
}

impl Embodiment {
    pub fn is_human(self) -> bool {
        !matches!(self, Embodiment::Robot)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Embodiment::Robot => "robot",
            Embodiment::HumanLab => "human_lab",
            Embodiment::HumanWild => "human_wild",
        }
    }
}

impl std::str::FromStr for Embodiment {
    type Err = crate::error::SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "robot" => Ok(Embodiment::Robot),
            "human_lab" | "human-lab" => Ok(Embodiment::HumanLab),
            "human_wild" | "human-wild" => Ok(Embodiment::HumanWild),
            _ => Err(crate::error::SimError::UnknownEmbodiment { name: s.to_string() }),
        }
    }
}

/// Static or articulated furniture. `at` is the footprint centre on the table (x, y).
#[derive(Debug, Clone, PartialEq)]
pub enum Fixture {
    /// Opening faces the robot (−x); door hinged on its left (+y) edge, handle on the right; `door` is the
    /// opening angle (0 = closed).
    Microwave {
        at: [f64; 2],
        door: f64,
    },
    /// Cabinet with a drawer that slides towards the robot; `open` in metres.
    Drawer {
        at: [f64; 2],
        open: f64,
    },
    /// A post with a left (+y) and a right (−y) peg pointing at the robot.
    MugHolder {
        at: [f64; 2],
    },
    /// A box with a slot along y that holds the toast upright.
    Toaster {
        at: [f64; 2],
    },
    PowerStrip {
        at: [f64; 2],
    },
    Plate {
        at: [f64; 2],
    },
    /// An open-top container for pick-and-place (inner half sizes).
    Bin {
        name: String,
        at: [f64; 2],
        half: [f64; 2],
        height: f64,
        rgba: [f32; 4],
    },
    /// A hollow cup fixed to the table (the straw task's target).
    FixedCup {
        at: [f64; 2],
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Box {
        half: [f64; 3],
    },
    Cylinder {
        radius: f64,
        half_height: f64,
    },
    Sphere {
        radius: f64,
    },
    Capsule {
        radius: f64,
        half_length: f64,
    },
    /// A mug: a cylinder with a handle on its local +x side.
    Mug {
        radius: f64,
        half_height: f64,
    },
    /// A shallow open bowl (floor and a ring of wall segments).
    Bowl {
        radius: f64,
        half_height: f64,
    },
}

impl Shape {
    /// Height of the body origin above the surface it rests on, when upright.
    pub fn rest_height(&self) -> f64 {
        match *self {
            Shape::Box { half } => half[2],
            Shape::Cylinder { half_height, .. } | Shape::Mug { half_height, .. } => half_height,
            Shape::Bowl { half_height, .. } => half_height,
            Shape::Sphere { radius } => radius,
            Shape::Capsule { radius, .. } => radius,
        }
    }

    /// Radius of the footprint disc used to keep objects apart in a layout.
    pub fn footprint(&self) -> f64 {
        match *self {
            Shape::Box { half } => half[0].hypot(half[1]),
            Shape::Cylinder { radius, .. } | Shape::Sphere { radius } | Shape::Bowl { radius, .. } => radius,
            Shape::Mug { radius, .. } => radius + 0.03,
            Shape::Capsule { radius, half_length } => radius + half_length,
        }
    }
}

/// A free (movable) object.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Unique body name (`obj_<name>` in MJCF, spaces replaced).
    pub name: String,
    /// The words an instruction uses for it ("red block").
    pub noun: String,
    pub shape: Shape,
    pub rgba: [f32; 4],
    pub pose: Isometry3<f64>,
    /// Held in place by the world (toast in its slot, charger in the strip) until grasped.
    pub fixed_until_grasped: bool,
}

impl Object {
    pub fn body_name(&self) -> String {
        format!("obj_{}", self.name.replace(' ', "_"))
    }
}

/// Everything a scene holds; `to_mjcf` turns it into a MuJoCo model.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub embodiment: Embodiment,
    /// MuJoCo-convention head camera pose at the first frame.
    pub head: Isometry3<f64>,
    /// Effector start poses [left, right].
    pub rest: [Isometry3<f64>; 2],
    pub fixtures: Vec<Fixture>,
    pub objects: Vec<Object>,
}

/// A top-down effector orientation (z down) with fingers across the given yaw.
pub fn top_down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
        * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
}

impl Layout {
    /// No fixtures or objects; default head and effector rest poses.
    pub fn empty(embodiment: Embodiment) -> Self {
        Self {
            embodiment,
            head: default_head([0.0, 0.0, 0.0], 0.0),
            rest: rest_poses(),
            fixtures: Vec::new(),
            objects: Vec::new(),
        }
    }

    pub fn object(&self, name: &str) -> Option<(usize, &Object)> {
        self.objects.iter().enumerate().find(|(_, o)| o.name == name)
    }

    /// The MJCF text; `width`×`height` sizes the offscreen buffer.
    pub fn to_mjcf(&self, width: u32, height: u32) -> String {
        let mut x = String::with_capacity(16 * 1024);
        let _ = write!(
            x,
            r#"<mujoco model="bridgevla_tabletop">
<compiler angle="radian" autolimits="true"/>
<option timestep="{ts}" integrator="implicitfast" cone="elliptic"/>
<visual>
  <global offwidth="{width}" offheight="{height}"/>
  <quality shadowsize="0" offsamples="0"/>
  <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
  <map znear="0.01"/>
</visual>
<default>
  <geom friction="1.2 0.02 0.002" solref="0.004 1" condim="4"/>
  <site rgba="0 0 0 0"/>
  <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>
  <default class="graspable"><geom conaffinity="{ga}"/></default>
</default>
<worldbody>
  <light pos="0.4 0 2.4" dir="0.2 0 -1" directional="true" diffuse="0.5 0.5 0.5" castshadow="false"/>
  <geom name="floor" type="plane" size="3 3 0.1" rgba="0.55 0.55 0.58 1"/>
  <geom name="table" type="box" pos="0.75 0 {tz}" size="0.45 0.8 0.025" rgba="0.6 0.63 0.66 1"/>
  <geom class="visual" type="box" pos="0.75 0 {tl}" size="0.04 0.04 {tlh}" rgba="0.4 0.3 0.2 1"/>
"#,
            ts = crate::physics::TIMESTEP,
            ga = crate::arm::GRASPABLE_CONAFFINITY,
            tz = TABLE_Z - 0.025,
            tl = (TABLE_Z - 0.05) / 2.0,
            tlh = (TABLE_Z - 0.05) / 2.0,
        );
        let mut excludes = Vec::new();
        for f in &self.fixtures {
            fixture_mjcf(&mut x, f, &mut excludes);
        }
        for o in &self.objects {
            object_mjcf(&mut x, o);
            if o.fixed_until_grasped {
                // The slot / socket holds it kinematically; contact with its holder would only fight that.
                for holder in ["toaster", "powerstrip"] {
                    if self.fixtures.iter().any(|f| fixture_body(f) == holder) {
                        excludes.push((holder.to_string(), o.body_name()));
                    }
                }
            }
        }
        let _ = writeln!(
            x,
            r#"  <body name="head" mocap="true" {}>
    <camera name="head" pos="0 0 0" fovy="{HEAD_FOVY_DEG}"/>
  </body>"#,
            mjcf_pose(&self.head)
        );
        if self.embodiment.is_human() {
            for (side, rest) in ["l", "r"].iter().zip(&self.rest) {
                hand_mjcf(&mut x, side, rest);
            }
        } else {
            crate::arm::torso_mjcf(&mut x);
            for side in 0..2 {
                crate::arm::arm_mjcf(&mut x, side);
            }
        }
        x.push_str("</worldbody>\n<contact>\n");
        for (a, b) in excludes {
            let _ = writeln!(x, r#"  <exclude body1="{a}" body2="{b}"/>"#);
        }
        x.push_str("</contact>\n</mujoco>\n");
        x
    }
}

/// The head camera: 0.5 m above the table, above its front edge, looking down at the work area.
/// `offset` shifts the eye (collection varies it per episode, evaluation keeps it at zero).
pub fn default_head(offset: [f64; 3], look_jitter_y: f64) -> Isometry3<f64> {
    let eye = Vector3::new(0.18 + offset[0], offset[1], TABLE_Z + 0.5 + offset[2]);
    look_at(eye, Vector3::new(0.74, look_jitter_y, TABLE_Z))
}

/// Height of the effectors' rest poses above the table: high enough that the open fingers clear the
/// handle of a wide-open microwave door, which swings to just below them.
pub const REST_HEIGHT: f64 = 0.3;

pub fn rest_poses() -> [Isometry3<f64>; 2] {
    let l = Isometry3::from_parts([0.42, 0.28, TABLE_Z + REST_HEIGHT].into(), top_down(0.0));
    let r = Isometry3::from_parts([0.42, -0.28, TABLE_Z + REST_HEIGHT].into(), top_down(0.0));
    [l, r]
}

fn rgba(c: [f32; 4]) -> String {
    format!("{} {} {} {}", c[0], c[1], c[2], c[3])
}

pub fn fixture_body(f: &Fixture) -> String {
    match f {
        Fixture::Microwave { .. } => "microwave".into(),
        Fixture::Drawer { .. } => "cabinet".into(),
        Fixture::MugHolder { .. } => "mugholder".into(),
        Fixture::Toaster { .. } => "toaster".into(),
        Fixture::PowerStrip { .. } => "powerstrip".into(),
        Fixture::Plate { .. } => "plate".into(),
        Fixture::Bin { name, .. } => format!("bin_{}", name.replace(' ', "_")),
        Fixture::FixedCup { .. } => "fixedcup".into(),
    }
}

/// Microwave dimensions (body frame at the footprint centre, x away from the robot).
pub mod microwave {
    pub const HALF_DEPTH: f64 = 0.18;
    pub const HALF_WIDTH: f64 = 0.2;
    pub const HEIGHT: f64 = 0.30;
    pub const WALL: f64 = 0.015;
    /// Handle position in the door frame (hinge at the door frame origin, door spans −y).
    pub const HANDLE: [f64; 3] = [-0.05, -0.36, 0.15];
    pub const DOOR_MAX: f64 = 1.9;
}

/// Drawer cabinet dimensions.
pub mod drawer {
    pub const HALF_DEPTH: f64 = 0.18;
    pub const HALF_WIDTH: f64 = 0.18;
    pub const HEIGHT: f64 = 0.2;
    pub const TRAVEL: f64 = 0.22;
    /// Handle position in the drawer frame (frame at the cabinet footprint centre when closed).
    pub const HANDLE: [f64; 3] = [-0.225, 0.0, 0.11];
}

/// Mug holder peg tips in the holder frame: [left (+y), right (−y)].
pub const PEGS: [[f64; 3]; 2] = [[-0.06, 0.07, 0.24], [-0.06, -0.07, 0.24]];

fn boxg(x: &mut String, pos: [f64; 3], half: [f64; 3], c: &str) {
    let _ = writeln!(
        x,
        r#"    <geom type="box" pos="{:.4} {:.4} {:.4}" size="{:.4} {:.4} {:.4}" rgba="{c}"/>"#,
        pos[0], pos[1], pos[2], half[0], half[1], half[2]
    );
}

fn ring(
    x: &mut String,
    center: [f64; 3],
    radius: f64,
    half_height: f64,
    thick: f64,
    segments: usize,
    c: &str,
) {
    for i in 0..segments {
        let a = 2.0 * std::f64::consts::PI * i as f64 / segments as f64;
        let seg = radius * (std::f64::consts::PI / segments as f64).tan() + thick * 0.5;
        let (px, py) = (center[0] + radius * a.cos(), center[1] + radius * a.sin());
        let _ = writeln!(
            x,
            r#"    <geom type="box" pos="{px:.4} {py:.4} {:.4}" euler="0 0 {a:.4}" size="{:.4} {seg:.4} {half_height:.4}" rgba="{c}"/>"#,
            center[2],
            thick * 0.5
        );
    }
}

fn fixture_mjcf(x: &mut String, f: &Fixture, excludes: &mut Vec<(String, String)>) {
    let z = TABLE_Z;
    match f {
        Fixture::Microwave { at, .. } => {
            use microwave::*;
            let c = "0.85 0.85 0.88 1";
            let _ = writeln!(x, r#"  <body name="microwave" pos="{} {} {z}">"#, at[0], at[1]);
            boxg(x, [0.0, 0.0, WALL / 2.0], [HALF_DEPTH, HALF_WIDTH, WALL / 2.0], c);
            boxg(
                x,
                [0.0, 0.0, HEIGHT - WALL / 2.0],
                [HALF_DEPTH, HALF_WIDTH, WALL / 2.0],
                c,
            );
            boxg(
                x,
                [HALF_DEPTH - WALL / 2.0, 0.0, HEIGHT / 2.0],
                [WALL / 2.0, HALF_WIDTH, HEIGHT / 2.0],
                c,
            );
            boxg(
                x,
                [0.0, HALF_WIDTH - WALL / 2.0, HEIGHT / 2.0],
                [HALF_DEPTH, WALL / 2.0, HEIGHT / 2.0],
                c,
            );
            boxg(
                x,
                [0.0, -HALF_WIDTH + WALL / 2.0, HEIGHT / 2.0],
                [HALF_DEPTH, WALL / 2.0, HEIGHT / 2.0],
                c,
            );
            // The inside floor is darker so the bowl stands out in the head view.
            boxg(
                x,
                [0.0, 0.0, WALL + 0.001],
                [HALF_DEPTH - WALL, HALF_WIDTH - WALL, 0.001],
                "0.3 0.3 0.32 1",
            );
            let _ = writeln!(
                x,
                r#"    <body name="mw_door" pos="{} {} 0">
      <joint name="mw_hinge" type="hinge" axis="0 0 -1" range="0 {DOOR_MAX}" damping="4" armature="0.05" ref="0"/>
      <geom type="box" pos="-0.012 -{hw} {hz}" size="0.012 {hw} {hh}" rgba="0.18 0.2 0.24 1"/>
      <geom type="box" pos="-0.03 {hy} {hz}" size="0.018 0.008 0.008" rgba="0.7 0.7 0.72 1" class="visual"/>
      <geom name="mw_handle" class="graspable" type="box" pos="{hx} {hy} {hz}" size="0.008 0.012 0.07" rgba="0.75 0.75 0.78 1"/>
      <site name="mw_handle" pos="{hx} {hy} {hz}" size="0.01"/>
    </body>
  </body>"#,
                -HALF_DEPTH - 0.002,
                HALF_WIDTH,
                hw = HALF_WIDTH - 0.005,
                hz = HEIGHT / 2.0,
                hh = HEIGHT / 2.0 - 0.008,
                hx = HANDLE[0],
                hy = HANDLE[1],
            );
            excludes.push(("microwave".into(), "mw_door".into()));
        }
        Fixture::Drawer { at, open: _ } => {
            use drawer::*;
            let c = "0.55 0.4 0.28 1";
            let t = 0.012;
            let _ = writeln!(x, r#"  <body name="cabinet" pos="{} {} {z}">"#, at[0], at[1]);
            boxg(x, [0.0, 0.0, t / 2.0], [HALF_DEPTH, HALF_WIDTH, t / 2.0], c);
            boxg(
                x,
                [0.0, 0.0, HEIGHT - t / 2.0],
                [HALF_DEPTH, HALF_WIDTH, t / 2.0],
                c,
            );
            boxg(
                x,
                [HALF_DEPTH - t / 2.0, 0.0, HEIGHT / 2.0],
                [t / 2.0, HALF_WIDTH, HEIGHT / 2.0],
                c,
            );
            boxg(
                x,
                [0.0, HALF_WIDTH - t / 2.0, HEIGHT / 2.0],
                [HALF_DEPTH, t / 2.0, HEIGHT / 2.0],
                c,
            );
            boxg(
                x,
                [0.0, -HALF_WIDTH + t / 2.0, HEIGHT / 2.0],
                [HALF_DEPTH, t / 2.0, HEIGHT / 2.0],
                c,
            );
            let _ = writeln!(
                x,
                r#"    <body name="drawer" pos="0 0 0">
      <joint name="drawer_slide" type="slide" axis="-1 0 0" range="0 {TRAVEL}" damping="20" armature="0.1"/>"#
            );
            let dc = "0.78 0.62 0.42 1";
            let (dx, dy) = (HALF_DEPTH - 0.03, HALF_WIDTH - 0.02);
            boxg(x, [0.0, 0.0, 0.025], [dx, dy, 0.005], dc);
            boxg(x, [dx - 0.005, 0.0, 0.075], [0.005, dy, 0.05], dc);
            boxg(x, [0.0, dy - 0.005, 0.075], [dx, 0.005, 0.05], dc);
            boxg(x, [0.0, -dy + 0.005, 0.075], [dx, 0.005, 0.05], dc);
            boxg(
                x,
                [-HALF_DEPTH - 0.002, 0.0, HEIGHT / 2.0],
                [0.01, HALF_WIDTH - 0.01, HEIGHT / 2.0 - 0.015],
                dc,
            );
            let _ = writeln!(
                x,
                r#"      <geom name="drawer_handle" class="graspable" type="box" pos="{} 0 {}" size="0.008 0.06 0.008" rgba="0.75 0.75 0.78 1"/>
      <site name="drawer_handle" pos="{} {} {}" size="0.01"/>
    </body>
  </body>"#,
                HANDLE[0], HANDLE[2], HANDLE[0], HANDLE[1], HANDLE[2]
            );
            excludes.push(("cabinet".into(), "drawer".into()));
        }
        Fixture::MugHolder { at } => {
            let c = "0.3 0.3 0.35 1";
            let _ = writeln!(x, r#"  <body name="mugholder" pos="{} {} {z}">"#, at[0], at[1]);
            let _ = writeln!(
                x,
                r#"    <geom type="cylinder" pos="0 0 0.006" size="0.06 0.006" rgba="{c}"/>"#
            );
            let _ = writeln!(
                x,
                r#"    <geom type="cylinder" pos="0 0 0.15" size="0.01 0.15" rgba="{c}"/>"#
            );
            for (i, p) in PEGS.iter().enumerate() {
                let side = if i == 0 { "l" } else { "r" };
                let _ = writeln!(
                    x,
                    r#"    <geom type="capsule" fromto="0 0 {z0} 0 {y} {z0}" size="0.006" rgba="{c}"/>
    <geom type="capsule" fromto="0 {y} {z0} {px} {y} {pz}" size="0.006" rgba="{c}"/>
    <site name="peg_{side}" pos="{px} {y} {pz}" size="0.008"/>"#,
                    z0 = p[2] - 0.02,
                    y = p[1],
                    px = p[0],
                    pz = p[2],
                );
            }
            x.push_str("  </body>\n");
        }
        Fixture::Toaster { at } => {
            let c = "0.75 0.2 0.15 1";
            let _ = writeln!(x, r#"  <body name="toaster" pos="{} {} {z}">"#, at[0], at[1]);
            // Two halves with a 2 cm slot between them along y (the toast stands in the slot).
            boxg(x, [-0.045, 0.0, 0.08], [0.035, 0.09, 0.08], c);
            boxg(x, [0.045, 0.0, 0.08], [0.035, 0.09, 0.08], c);
            boxg(x, [0.0, 0.075, 0.08], [0.01, 0.015, 0.08], c);
            boxg(x, [0.0, -0.075, 0.08], [0.01, 0.015, 0.08], c);
            boxg(x, [0.0, 0.0, 0.03], [0.01, 0.06, 0.03], "0.2 0.2 0.2 1");
            x.push_str("  </body>\n");
        }
        Fixture::PowerStrip { at } => {
            let _ = writeln!(x, r#"  <body name="powerstrip" pos="{} {} {z}">"#, at[0], at[1]);
            boxg(x, [0.0, 0.0, 0.018], [0.045, 0.16, 0.018], "0.95 0.95 0.95 1");
            for i in 0..4 {
                let y = -0.12 + 0.08 * i as f64;
                let _ = writeln!(
                    x,
                    r#"    <geom class="visual" type="box" pos="0 {y:.3} 0.0365" size="0.015 0.015 0.0005" rgba="0.2 0.2 0.2 1"/>"#
                );
            }
            x.push_str("  </body>\n");
        }
        Fixture::Plate { at } => {
            let _ = writeln!(
                x,
                r#"  <body name="plate" pos="{} {} {z}">
    <geom type="cylinder" pos="0 0 0.006" size="0.1 0.006" rgba="0.96 0.96 0.93 1"/>
  </body>"#,
                at[0], at[1]
            );
        }
        Fixture::Bin {
            at,
            half,
            height,
            rgba: c,
            ..
        } => {
            let c = rgba(*c);
            let t = 0.008;
            let _ = writeln!(
                x,
                r#"  <body name="{}" pos="{} {} {z}">"#,
                fixture_body(f),
                at[0],
                at[1]
            );
            boxg(x, [0.0, 0.0, t / 2.0], [half[0] + t, half[1] + t, t / 2.0], &c);
            boxg(
                x,
                [half[0] + t / 2.0, 0.0, height / 2.0],
                [t / 2.0, half[1] + t, height / 2.0],
                &c,
            );
            boxg(
                x,
                [-half[0] - t / 2.0, 0.0, height / 2.0],
                [t / 2.0, half[1] + t, height / 2.0],
                &c,
            );
            boxg(
                x,
                [0.0, half[1] + t / 2.0, height / 2.0],
                [half[0], t / 2.0, height / 2.0],
                &c,
            );
            boxg(
                x,
                [0.0, -half[1] - t / 2.0, height / 2.0],
                [half[0], t / 2.0, height / 2.0],
                &c,
            );
            x.push_str("  </body>\n");
        }
        Fixture::FixedCup { at } => {
            let _ = writeln!(x, r#"  <body name="fixedcup" pos="{} {} {z}">"#, at[0], at[1]);
            let c = "0.2 0.55 0.85 1";
            let _ = writeln!(
                x,
                r#"    <geom type="cylinder" pos="0 0 0.005" size="0.045 0.005" rgba="{c}"/>"#
            );
            ring(x, [0.0, 0.0, 0.055], 0.042, 0.05, 0.006, 12, c);
            x.push_str("  </body>\n");
        }
    }
}

fn object_mjcf(x: &mut String, o: &Object) {
    let c = rgba(o.rgba);
    let name = o.body_name();
    let _ = writeln!(
        x,
        r#"  <body name="{name}" childclass="graspable" {}>"#,
        mjcf_pose(&o.pose)
    );
    let _ = writeln!(x, r#"    <freejoint name="{name}_free"/>"#);
    match o.shape {
        Shape::Box { half } => {
            let _ = writeln!(
                x,
                r#"    <geom type="box" size="{} {} {}" rgba="{c}" mass="0.08"/>"#,
                half[0], half[1], half[2]
            );
        }
        Shape::Cylinder { radius, half_height } => {
            let _ = writeln!(
                x,
                r#"    <geom type="cylinder" size="{radius} {half_height}" rgba="{c}" mass="0.08"/>"#
            );
        }
        Shape::Sphere { radius } => {
            let _ = writeln!(
                x,
                r#"    <geom type="sphere" size="{radius}" rgba="{c}" mass="0.06"/>"#
            );
        }
        Shape::Capsule { radius, half_length } => {
            // Lies along the body's y axis.
            let _ = writeln!(
                x,
                r#"    <geom type="capsule" fromto="0 {} 0 0 {} 0" size="{radius}" rgba="{c}" mass="0.03"/>"#,
                -half_length, half_length
            );
        }
        Shape::Mug { radius, half_height } => {
            let _ = writeln!(
                x,
                r#"    <geom type="cylinder" size="{radius} {half_height}" rgba="{c}" mass="0.12"/>
    <geom type="box" pos="{hx} 0 0.012" size="0.008 0.006 0.028" rgba="{c}" mass="0.01"/>
    <geom type="box" pos="{hm} 0 0.038" size="0.014 0.006 0.005" rgba="{c}" mass="0.005"/>
    <geom type="box" pos="{hm} 0 -0.014" size="0.014 0.006 0.005" rgba="{c}" mass="0.005"/>"#,
                hx = radius + 0.024,
                hm = radius + 0.012,
            );
        }
        Shape::Bowl { radius, half_height } => {
            let _ = writeln!(
                x,
                r#"    <geom type="cylinder" pos="0 0 {}" size="{} 0.005" rgba="{c}" mass="0.1"/>"#,
                -half_height + 0.005,
                radius * 0.7
            );
            let mut r = String::new();
            ring(
                &mut r,
                [0.0, 0.0, 0.0],
                radius - 0.004,
                half_height,
                0.008,
                10,
                &c,
            );
            // Ring segments take the bowl's mass too (they are the bowl's walls).
            x.push_str(&r.replace("/>", r#" mass="0.01"/>"#));
        }
    }
    x.push_str("  </body>\n");
}

/// A human hand's shape, in the hand frame (palm normal along +y, fingers along +z, the sleeve behind), shared
/// by the benchmark's scenes and ALOHA's human scenes ([`crate::aloha::human`]).
pub(crate) mod hand {
    pub const SKIN: [f32; 4] = [0.87, 0.66, 0.52, 1.0];
    pub const SLEEVE: [f32; 4] = [0.25, 0.35, 0.6, 1.0];
    /// Palm ellipsoid semi-axes.
    pub const PALM: [f64; 3] = [0.042, 0.016, 0.05];
    pub const SLEEVE_RADIUS: f64 = 0.032;
    /// The sleeve capsule's ends.
    pub const SLEEVE_FROMTO: [f64; 6] = [0.0, 0.0, -0.05, 0.0, 0.0, -0.3];
    /// Finger bases across the palm (x), at height `FINGER_Z`; each a capsule `FINGER_LENGTH` along z.
    pub const FINGER_X: [f64; 4] = [-0.027, -0.009, 0.009, 0.027];
    pub const FINGER_Z: f64 = 0.045;
    pub const FINGER_LENGTH: f64 = 0.05;
    pub const FINGER_RADIUS: f64 = 0.008;
    /// The thumb's base for the right hand (the left one's x is mirrored), its tip relative to it as a
    /// fraction of the base's x for x, and its radius.
    pub const THUMB: [f64; 3] = [0.045, 0.01, 0.0];
    pub const THUMB_TIP: [f64; 3] = [0.3, 0.02, 0.04];
    pub const THUMB_RADIUS: f64 = 0.009;

    /// The thumb's base x of hand `side` (0 = left).
    pub fn thumb_x(side: usize) -> f64 {
        if side == 0 { -THUMB[0] } else { THUMB[0] }
    }
}

fn hand_mjcf(x: &mut String, side: &str, rest: &Isometry3<f64>) {
    use hand::*;
    let skin = rgba(SKIN);
    // Palm normal along the body's +y; fingers point along +z and curl towards +y when closing.
    let [f0, f1, f2, f3, f4, f5] = SLEEVE_FROMTO;
    let _ = writeln!(
        x,
        r#"  <body name="eef_{side}" mocap="true" {pose}>
    <geom class="visual" type="ellipsoid" size="{} {} {}" rgba="{skin}"/>
    <geom class="visual" type="capsule" fromto="{f0} {f1} {f2} {f3} {f4} {f5}" size="{SLEEVE_RADIUS}" rgba="{sleeve}"/>
    <site name="grasp_{side}" pos="0 0 {GRASP_OFFSET}" size="0.006" rgba="0 0 0 0"/>"#,
        PALM[0],
        PALM[1],
        PALM[2],
        pose = mjcf_pose(rest),
        sleeve = rgba(SLEEVE),
    );
    for (i, fx) in FINGER_X.iter().enumerate() {
        let _ = writeln!(
            x,
            r#"    <body name="hf_{side}{i}" pos="{fx} 0 {FINGER_Z}">
      <joint name="hf_{side}{i}" type="hinge" axis="-1 0 0" range="0 1.6"/>
      <geom class="visual" type="capsule" fromto="0 0 0 0 0 {FINGER_LENGTH}" size="{FINGER_RADIUS}" rgba="{skin}" mass="0.01"/>
    </body>"#
        );
    }
    let thumb_x = thumb_x(if side == "l" { 0 } else { 1 });
    let _ = writeln!(
        x,
        r#"    <body name="hf_{side}4" pos="{thumb_x} {} {}">
      <joint name="hf_{side}4" type="hinge" axis="0 0 1" range="0 1.6"/>
      <geom class="visual" type="capsule" fromto="0 0 0 {tx} {} {}" size="{THUMB_RADIUS}" rgba="{skin}" mass="0.01"/>
    </body>
  </body>"#,
        THUMB[1],
        THUMB[2],
        THUMB_TIP[1],
        THUMB_TIP[2],
        tx = thumb_x * THUMB_TIP[0]
    );
}

/// An isometry helper re-exported for task code: `iso` with only yaw.
pub fn at_yaw(t: [f64; 3], yaw: f64) -> Isometry3<f64> {
    iso(t, 0.0, 0.0, yaw)
}
