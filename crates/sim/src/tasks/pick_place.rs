//! "put {object} into {container}": the robot pick-and-place family of Stage II (paper §3.3), over the
//! object and container catalogs. The expert grasps top-down with the arm on the object's side, lifts,
//! carries above the container, lowers and releases.
//!
//! Progress: 0.25 grasped, 0.5 lifted 3 cm, 0.75 over the container's opening, 1 resting inside, released.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::catalog::{CONTAINERS, OBJECTS, Placer, bin, object_on_table};
use super::plan::{Plan, PlanBuilder};
use super::{Setup, stages};
use crate::physics::{Sim, grasp_local};
use crate::rng::SimRng;
use crate::scene::{GRASP_OFFSET, Shape, TABLE_Z, top_down};

/// The effector pose whose grasp site sits at `point` with orientation `rot`.
pub fn grasp_pose(point: Vector3<f64>, rot: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(point - rot * Vector3::new(0.0, 0.0, GRASP_OFFSET)),
        rot,
    )
}

/// Top-down grasp yaw for an object with yaw `yaw`: fingers across its narrow side, folded into
/// (−π/2, π/2] so the wrist never turns more than a quarter turn.
pub fn grasp_yaw(shape: &Shape, yaw: f64) -> f64 {
    let y = match shape {
        Shape::Capsule { .. } => yaw + std::f64::consts::FRAC_PI_2,
        Shape::Box { half } if half[0] > half[1] => yaw + std::f64::consts::FRAC_PI_2,
        _ => yaw,
    };
    let mut y = y.rem_euclid(std::f64::consts::PI);
    if y > std::f64::consts::FRAC_PI_2 {
        y -= std::f64::consts::PI;
    }
    y
}

pub fn setup(s: &mut Setup, rng: &mut SimRng, placer: &mut Placer) {
    let (noun, shape, rgba) = OBJECTS[rng.below(OBJECTS.len())];
    let ci = rng.below(CONTAINERS.len());
    let (cnoun, half, height, _) = CONTAINERS[ci];
    // Object and container on opposite halves half of the time, so both arms learn to reach across.
    let obj_left = rng.coin(0.5);
    let cont_left = if rng.coin(0.5) { !obj_left } else { obj_left };
    // Within both arms' reach: an arm carries across to the far side's containers too.
    let side_y = |left: bool| if left { (0.05, 0.4) } else { (-0.4, -0.05) };
    let r = half[0].hypot(half[1]);
    let c = placer.place(rng, (0.6, 0.78), side_y(cont_left), r);
    s.layout.fixtures.push(bin(ci, c));
    let at = placer.place(rng, (0.45, 0.72), side_y(obj_left), shape.footprint());
    s.layout.objects.push(object_on_table(
        "target",
        noun,
        shape,
        rgba,
        at,
        rng.uniform(-1.5, 1.5),
    ));
    s.object = 0;
    s.side = if at[1] >= 0.0 { 0 } else { 1 };
    s.goal = [c[0], c[1], TABLE_Z];
    s.extent = [half[0], half[1], height];
    s.instruction = format!("put {noun} into {cnoun}");
}

pub fn plan(s: &Setup, sim: &Sim) -> Plan {
    let side = s.side;
    let mut b = PlanBuilder::new(sim.eef_poses());
    let obj = &s.layout.objects[s.object];
    let pose = sim.object_pose(s.object);
    let yaw = pose.rotation.euler_angles().2;
    let rot = top_down(grasp_yaw(&obj.shape, yaw));
    let g = sim.object_grasp_point(s.object);
    let grasp = grasp_pose(g, rot);
    b.go(side, grasp_pose(g + Vector3::new(0.0, 0.0, 0.12), rot));
    b.go(side, grasp);
    b.grip(side, true);
    // Carry so the object's bottom clears the container walls by 4 cm.
    let below = (pose * grasp_local(&obj.shape)).z - pose.translation.z + obj.shape.rest_height();
    let carry_z = TABLE_Z + s.extent[2] + 0.06 + below;
    b.go(side, grasp_pose(Vector3::new(g.x, g.y, carry_z), rot));
    let over = Vector3::new(s.goal[0], s.goal[1], carry_z);
    b.go(side, grasp_pose(over, rot));
    b.go(
        side,
        grasp_pose(Vector3::new(s.goal[0], s.goal[1], TABLE_Z + 0.02 + below), rot),
    );
    b.grip(side, false);
    b.shift(side, Vector3::new(0.0, 0.0, 0.12));
    b.go(side, sim.layout().rest[side]);
    b.finish()
}

pub fn score(s: &Setup, sim: &Sim) -> f64 {
    let p = sim.object_pose(s.object).translation.vector;
    let z0 = s.layout.objects[s.object].pose.translation.z;
    let held = sim.holder_of(s.object).is_some();
    let inside_xy = (p.x - s.goal[0]).abs() < s.extent[0] && (p.y - s.goal[1]).abs() < s.extent[1];
    let lifted = held && p.z > z0 + 0.03;
    // Resting on the container floor (8 mm), not caught on a wall.
    let rest = s.layout.objects[s.object].shape.rest_height();
    let resting = !held && inside_xy && p.z < TABLE_Z + 0.008 + rest + 0.03;
    stages(&[held || inside_xy, lifted || inside_xy, inside_xy, resting])
}
