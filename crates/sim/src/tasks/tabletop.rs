//! Tabletop tasks: hang the left / right mug on the holder, stack the left / right cup onto the other,
//! insert the straw into the cup, take the toast from the toaster onto the plate, unplug the charger.
//!
//! Objects that change orientation on the way (the straw turns upright, the toast lies down, the mug
//! turns its handle to the peg) are carried by turning the effector: the goal pose of the object, times
//! the inverse of the grasp's object-in-effector pose, gives the effector's goal.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::catalog::{Placer, object_on_table};
use super::pick_place::{grasp_pose, grasp_yaw};
use super::plan::{Plan, PlanBuilder};
use super::{Setup, TaskKind, stages};
use crate::physics::Sim;
use crate::rng::SimRng;
use crate::scene::{Fixture, PEGS, Shape, TABLE_Z, top_down};

const MUG: Shape = Shape::Mug {
    radius: 0.034,
    half_height: 0.045,
};
const CUP: Shape = Shape::Cylinder {
    radius: 0.032,
    half_height: 0.045,
};
const STRAW: Shape = Shape::Capsule {
    radius: 0.005,
    half_length: 0.085,
};
const TOAST: Shape = Shape::Box {
    half: [0.005, 0.045, 0.045],
};
const CHARGER: Shape = Shape::Box {
    half: [0.018, 0.026, 0.026],
};

fn fixture_at(s: &Setup, pred: fn(&Fixture) -> bool) -> [f64; 2] {
    s.layout
        .fixtures
        .iter()
        .find(|f| pred(f))
        .map(|f| match f {
            Fixture::MugHolder { at }
            | Fixture::Toaster { at }
            | Fixture::PowerStrip { at }
            | Fixture::Plate { at }
            | Fixture::FixedCup { at }
            | Fixture::Microwave { at, .. }
            | Fixture::Drawer { at, .. }
            | Fixture::Bin { at, .. } => *at,
        })
        .unwrap_or([0.0, 0.0])
}

pub fn setup(s: &mut Setup, rng: &mut SimRng, placer: &mut Placer) {
    use TaskKind::*;
    match s.task {
        HangLeftMug | HangRightMug => {
            let h = [rng.uniform(0.78, 0.85), rng.uniform(-0.06, 0.06)];
            s.layout.fixtures.push(Fixture::MugHolder { at: h });
            placer.occupy(h, 0.12);
            let l = [rng.uniform(0.5, 0.62), h[1] + rng.uniform(0.2, 0.3)];
            let r = [rng.uniform(0.5, 0.62), h[1] - rng.uniform(0.2, 0.3)];
            placer.occupy(l, 0.07);
            placer.occupy(r, 0.07);
            s.layout.objects.push(object_on_table(
                "left mug",
                "the left mug",
                MUG,
                [0.95, 0.95, 0.9, 1.0],
                l,
                rng.uniform(-2.5, 2.5),
            ));
            s.layout.objects.push(object_on_table(
                "right mug",
                "the right mug",
                MUG,
                [0.3, 0.65, 0.75, 1.0],
                r,
                rng.uniform(-2.5, 2.5),
            ));
            let k = if s.task == HangLeftMug { 0 } else { 1 };
            s.object = k;
            s.other = 1 - k;
            s.side = k;
            let peg = PEGS[k];
            s.goal = [h[0] + peg[0], h[1] + peg[1], TABLE_Z + peg[2]];
        }
        StackLeftCup | StackRightCup => {
            let l = placer.place(rng, (0.5, 0.68), (0.08, 0.25), 0.05);
            let r = placer.place(rng, (0.5, 0.68), (-0.25, -0.08), 0.05);
            s.layout.objects.push(object_on_table(
                "left cup",
                "the left cup",
                CUP,
                [0.95, 0.45, 0.35, 1.0],
                l,
                0.0,
            ));
            s.layout.objects.push(object_on_table(
                "right cup",
                "the right cup",
                CUP,
                [0.45, 0.8, 0.45, 1.0],
                r,
                0.0,
            ));
            let k = if s.task == StackLeftCup { 0 } else { 1 };
            s.object = k;
            s.other = 1 - k;
            s.side = k;
        }
        InsertStraw => {
            let c = placer.place(rng, (0.58, 0.7), (-0.2, 0.2), 0.06);
            s.layout.fixtures.push(Fixture::FixedCup { at: c });
            let left = rng.coin(0.5);
            let y = if left {
                (c[1] + 0.12, c[1] + 0.3)
            } else {
                (c[1] - 0.3, c[1] - 0.12)
            };
            let at = placer.place(rng, (0.45, 0.6), y, 0.1);
            let mut o = object_on_table(
                "straw",
                "the straw",
                STRAW,
                [0.95, 0.95, 0.95, 1.0],
                at,
                rng.uniform(-0.5, 0.5),
            );
            o.rgba = [0.95, 0.3, 0.3, 1.0];
            s.layout.objects.push(o);
            s.object = 0;
            s.side = if left { 0 } else { 1 };
            s.goal = [c[0], c[1], TABLE_Z];
        }
        ToastToPlate => {
            let t = [rng.uniform(0.68, 0.78), rng.uniform(-0.3, 0.3)];
            s.layout.fixtures.push(Fixture::Toaster { at: t });
            placer.occupy(t, 0.13);
            let toward = if t[1] > 0.0 { -1.0 } else { 1.0 };
            let p = [rng.uniform(0.5, 0.6), t[1] + toward * rng.uniform(0.2, 0.28)];
            s.layout.fixtures.push(Fixture::Plate { at: p });
            placer.occupy(p, 0.11);
            let mut o = object_on_table("toast", "the toast", TOAST, [0.85, 0.65, 0.35, 1.0], t, 0.0);
            o.pose.translation.z = TABLE_Z + 0.16 - 0.045 + 0.03;
            o.fixed_until_grasped = true;
            s.layout.objects.push(o);
            s.object = 0;
            s.side = if t[1] >= 0.0 { 0 } else { 1 };
            s.goal = [p[0], p[1], TABLE_Z + 0.012];
        }
        UnplugCharger => {
            let st = [rng.uniform(0.72, 0.8), rng.uniform(-0.3, 0.3)];
            s.layout.fixtures.push(Fixture::PowerStrip { at: st });
            placer.occupy(st, 0.17);
            let slot = rng.below(4);
            let at = [st[0], st[1] - 0.12 + 0.08 * slot as f64];
            let mut o = object_on_table(
                "charger",
                "the charger",
                CHARGER,
                [0.15, 0.15, 0.17, 1.0],
                at,
                0.0,
            );
            o.pose.translation.z = TABLE_Z + 0.036 + 0.026 - 0.012;
            o.fixed_until_grasped = true;
            s.layout.objects.push(o);
            s.object = 0;
            s.side = if at[1] >= 0.0 { 0 } else { 1 };
            let spot = placer.place(rng, (0.45, 0.55), (at[1] - 0.1, at[1] + 0.1), 0.05);
            s.goal = [spot[0], spot[1], TABLE_Z];
        }
        _ => {}
    }
}

/// The effector pose that puts the held object at `object_goal`, given the object-in-effector pose `rel`.
fn carry(object_goal: Isometry3<f64>, rel: &Isometry3<f64>) -> Isometry3<f64> {
    object_goal * rel.inverse()
}

pub fn plan(s: &Setup, sim: &Sim) -> Plan {
    use TaskKind::*;
    let side = s.side;
    let mut b = PlanBuilder::new(sim.eef_poses());
    let rest = sim.layout().rest[side];
    let obj = &s.layout.objects[s.object];
    let pose = sim.object_pose(s.object);
    let yaw = pose.rotation.euler_angles().2;
    let g = sim.object_grasp_point(s.object);
    let rot = match s.task {
        ToastToPlate | UnplugCharger => top_down(FRAC_PI_2),
        _ => top_down(grasp_yaw(&obj.shape, yaw)),
    };
    let grasp = grasp_pose(g, rot);
    let rel = grasp.inverse() * pose;
    b.go(side, grasp_pose(g + Vector3::new(0.0, 0.0, 0.1), rot));
    b.go(side, grasp);
    b.grip(side, true);
    let at = |t: Vector3<f64>, r: UnitQuaternion<f64>| Isometry3::from_parts(Translation3::from(t), r);
    match s.task {
        HangLeftMug | HangRightMug => {
            let Shape::Mug { radius, .. } = MUG else {
                return b.finish();
            };
            let tip = Vector3::from(s.goal);
            // Handle (+x of the mug) towards the post, i.e. world +x; mug centre in front of the peg.
            let hang_rot = UnitQuaternion::identity();
            let handle = Vector3::new(radius + 0.02, 0.0, 0.012);
            let centre = tip - handle;
            b.shift(side, Vector3::new(0.0, 0.0, 0.12));
            let pre = at(centre + Vector3::new(-0.08, 0.0, 0.04), hang_rot);
            b.go(side, carry(pre, &rel));
            b.go(
                side,
                carry(at(centre + Vector3::new(-0.02, 0.0, 0.01), hang_rot), &rel),
            );
            b.go(side, carry(at(centre, hang_rot), &rel));
            b.grip(side, false);
            b.shift(side, Vector3::new(-0.08, 0.0, 0.0));
        }
        StackLeftCup | StackRightCup => {
            let other = sim.object_pose(s.other).translation.vector;
            let Shape::Cylinder { half_height, .. } = CUP else {
                return b.finish();
            };
            b.shift(side, Vector3::new(0.0, 0.0, 0.15));
            let up = pose.rotation;
            let top = other + Vector3::new(0.0, 0.0, 2.0 * half_height + 0.008);
            b.go(side, carry(at(top + Vector3::new(0.0, 0.0, 0.08), up), &rel));
            b.go(side, carry(at(top, up), &rel));
            b.grip(side, false);
            b.shift(side, Vector3::new(0.0, 0.0, 0.1));
        }
        InsertStraw => {
            let Shape::Capsule { radius, half_length } = STRAW else {
                return b.finish();
            };
            b.shift(side, Vector3::new(0.0, 0.0, 0.15));
            // Straw axis (local y) upright: a quarter turn about the straw's own x axis.
            let upright = pose.rotation * UnitQuaternion::from_euler_angles(FRAC_PI_2, 0.0, 0.0);
            let cup = Vector3::from(s.goal);
            let lift = TABLE_Z + 0.3;
            let g_now = b.pose(side).translation.vector;
            let here = carry(at(Vector3::new(g_now.x, g_now.y, lift), upright), &rel);
            b.go(side, here);
            let inserted = cup + Vector3::new(0.0, 0.0, 0.012 + 0.012 + half_length + radius);
            b.go(side, carry(at(Vector3::new(cup.x, cup.y, lift), upright), &rel));
            b.go(side, carry(at(inserted, upright), &rel));
            b.grip(side, false);
            b.shift(side, Vector3::new(0.0, 0.0, 0.06));
        }
        ToastToPlate => {
            b.shift(side, Vector3::new(0.0, 0.0, 0.12));
            // Lay the toast flat (its thin x axis vertical) while carrying it over the plate.
            let flat = UnitQuaternion::from_euler_angles(0.0, FRAC_PI_2, 0.0) * pose.rotation;
            let plate = Vector3::from(s.goal);
            b.go(side, carry(at(plate + Vector3::new(0.0, 0.0, 0.12), flat), &rel));
            b.go(
                side,
                carry(at(plate + Vector3::new(0.0, 0.0, 0.005 + 0.012), flat), &rel),
            );
            b.grip(side, false);
            // The fingers now lie above and below the flat toast: slide out along the approach axis
            // before lifting, or the lower finger would lift the toast again.
            let approach = b.pose(side).rotation * Vector3::z();
            b.shift(side, -approach * 0.08);
            b.shift(side, Vector3::new(0.0, 0.0, 0.1));
        }
        UnplugCharger => {
            b.shift(side, Vector3::new(0.0, 0.0, 0.08));
            let spot = Vector3::from(s.goal);
            let r = pose.rotation;
            b.go(side, carry(at(spot + Vector3::new(0.0, 0.0, 0.1), r), &rel));
            b.go(
                side,
                carry(at(spot + Vector3::new(0.0, 0.0, 0.026 + 0.006), r), &rel),
            );
            b.grip(side, false);
            b.shift(side, Vector3::new(0.0, 0.0, 0.1));
        }
        _ => {}
    }
    b.go(side, rest);
    b.finish()
}

pub fn score(s: &Setup, sim: &Sim) -> f64 {
    use TaskKind::*;
    let p = sim.object_pose(s.object);
    let t = p.translation.vector;
    let z0 = s.layout.objects[s.object].pose.translation.z;
    let held = sim.holder_of(s.object).is_some();
    let lifted = held && t.z > z0 + 0.04;
    match s.task {
        HangLeftMug | HangRightMug => {
            let k = if s.task == HangLeftMug { 0 } else { 1 };
            let Shape::Mug { radius, .. } = MUG else {
                return 0.0;
            };
            let handle = (p * Point3::new(radius + 0.02, 0.0, 0.012)).coords;
            let near = (handle - Vector3::from(s.goal)).norm() < 0.1;
            let hung = sim.hung_on(s.object) == Some(k) && !held;
            stages(&[held || hung, lifted || hung, (held && near) || hung, hung])
        }
        StackLeftCup | StackRightCup => {
            let o = sim.object_pose(s.other).translation.vector;
            let Shape::Cylinder { half_height, .. } = CUP else {
                return 0.0;
            };
            let dxy = (t.x - o.x).hypot(t.y - o.y);
            let dz = t.z - o.z;
            let above = dxy < 0.03 && dz > 2.0 * half_height - 0.015;
            let stacked = !held && dxy < 0.02 && (dz - 2.0 * half_height).abs() < 0.012;
            stages(&[held || above, lifted || above, above, stacked])
        }
        InsertStraw => {
            let Shape::Capsule { half_length, .. } = STRAW else {
                return 0.0;
            };
            let axis = p.rotation * Vector3::y();
            let (bottom, tilt) = if axis.z >= 0.0 {
                (t - axis * half_length, axis.z.clamp(-1.0, 1.0).acos())
            } else {
                (t + axis * half_length, (-axis.z).clamp(-1.0, 1.0).acos())
            };
            let cup = Vector3::from(s.goal);
            let dxy = (bottom.x - cup.x).hypot(bottom.y - cup.y);
            let in_cup = dxy < 0.038 && bottom.z < TABLE_Z + 0.1;
            // A straw standing in the cup may lean on the rim (at most ~40° for this cup).
            let upright = tilt < 0.75;
            stages(&[
                held || in_cup,
                lifted || in_cup,
                (held && tilt < 0.3 && dxy < 0.08) || in_cup,
                in_cup && upright && !held,
            ])
        }
        ToastToPlate => {
            let plate = Vector3::from(s.goal);
            let dxy = (t.x - plate.x).hypot(t.y - plate.y);
            // Out of the slot: lifted clear of it, or carried away from the toaster.
            let t0 = s.layout.objects[s.object].pose.translation.vector;
            let away = (t.x - t0.x).hypot(t.y - t0.y) > 0.1;
            let out = !sim.world_held(s.object) && (t.z > z0 + 0.05 || away);
            let placed = !held && !sim.world_held(s.object) && dxy < 0.075 && t.z < plate.z + 0.03;
            let over = dxy < 0.08 && !sim.world_held(s.object);
            stages(&[held || over, (held && out) || over, over, placed])
        }
        UnplugCharger => {
            let strip = fixture_at(s, |f| matches!(f, Fixture::PowerStrip { .. }));
            let unplugged = !sim.world_held(s.object);
            let away = unplugged && (t.x < strip[0] - 0.07 || (t.y - strip[1]).abs() > 0.2);
            let on_table = !held && away && t.z < TABLE_Z + 0.026 + 0.012;
            stages(&[
                held || away,
                away || (unplugged && t.z > z0 + 0.03),
                away,
                on_table,
            ])
        }
        _ => 0.0,
    }
}
