//! Microwave and drawer tasks: open / close the hinged door, take the bowl out / place it in, wipe the top
//! with the towel (either direction), open / close the drawer.
//!
//! Doors and drawers are operated by their handles (grasp, move along the joint's arc or line, release);
//! "close" pushes through the grasped handle too (the gripper geometry does not collide, see `scene.rs`).

use std::f64::consts::FRAC_PI_2;

use nalgebra::{UnitQuaternion, Vector3};

use super::catalog::{Placer, object_on_table};
use super::pick_place::grasp_pose;
use super::plan::{Plan, PlanBuilder};
use super::{Setup, TaskKind, stages};
use crate::physics::Sim;
use crate::rng::SimRng;
use crate::scene::{Fixture, Shape, TABLE_Z, microwave, top_down};

/// Door angle that counts as open, and the one the opening expert pulls to.
const DOOR_OPEN: f64 = 1.2;
const DOOR_PULL: f64 = 1.45;
const DOOR_CLOSED: f64 = 0.08;
const DRAWER_OPEN: f64 = 0.15;
const DRAWER_PULL: f64 = 0.19;
const DRAWER_CLOSED: f64 = 0.015;

/// A horizontal approach along world yaw `yaw` (effector z horizontal), fingers vertical, tilted down by
/// `pitch`.
pub fn front(yaw: f64, pitch: f64) -> UnitQuaternion<f64> {
    front_level(yaw, pitch) * UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2)
}

/// The same approach with the fingers horizontal (closing across a vertical bar such as the door
/// handle).
pub fn front_level(yaw: f64, pitch: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
        * UnitQuaternion::from_euler_angles(0.0, FRAC_PI_2 + pitch, 0.0)
}

/// The wiping grip: top-down tilted forward by this much (radians), so the arm reaches the far side of
/// the microwave top without stretching.
const WIPE_TILT: f64 = 0.9;

pub fn setup(s: &mut Setup, rng: &mut SimRng, placer: &mut Placer) {
    use TaskKind::*;
    match s.task {
        OpenDrawer | CloseDrawer => {
            let at = [rng.uniform(0.9, 0.98), rng.uniform(-0.35, 0.35)];
            let open = if s.task == CloseDrawer {
                rng.uniform(0.16, 0.2)
            } else {
                0.0
            };
            s.layout.fixtures.push(Fixture::Drawer { at, open });
            placer.occupy([at[0] - 0.1, at[1]], 0.3);
            s.side = if at[1] >= 0.0 { 0 } else { 1 };
            s.extent = [open, 0.0, 0.0];
        }
        _ => {
            // Close enough that the arms reach the far side of the top, far enough that the opened door's
            // handle stays at a comfortable distance in front of the torso.
            let at = [rng.uniform(0.9, 0.95), rng.uniform(-0.08, 0.08)];
            let door = match s.task {
                OpenMicrowave | WipeLeftToRight | WipeRightToLeft => 0.0,
                CloseMicrowave => rng.uniform(1.35, 1.75),
                _ => rng.uniform(1.65, 1.85),
            };
            s.layout.fixtures.push(Fixture::Microwave { at, door });
            placer.occupy([at[0] - 0.05, at[1]], 0.36);
            // The opened door sweeps the area left of the front; keep distractors off it.
            placer.occupy([at[0] - 0.4, at[1] + 0.25], 0.2);
            // The door swings towards the robot's left (hinge on the left edge): the left arm opens and
            // closes it; the right arm, clear of the open door, moves the bowl.
            s.side = if matches!(s.task, OpenMicrowave | CloseMicrowave) {
                0
            } else {
                1
            };
            s.extent = [door, 0.0, 0.0];
            let bowl = Shape::Bowl {
                radius: 0.065,
                half_height: 0.025,
            };
            let blue = [0.35, 0.55, 0.9, 1.0];
            match s.task {
                BowlOutOfMicrowave => {
                    let inside = [at[0] + rng.uniform(-0.04, 0.03), at[1] + rng.uniform(-0.08, 0.08)];
                    let mut o = object_on_table("bowl", "the bowl", bowl, blue, inside, std::f64::consts::PI);
                    o.pose.translation.z += microwave::WALL + 0.002;
                    s.layout.objects.push(o);
                    s.object = 0;
                    let spot = placer.place(rng, (0.45, 0.55), (at[1] - 0.25, at[1] - 0.05), 0.08);
                    s.goal = [spot[0], spot[1], TABLE_Z];
                }
                BowlIntoMicrowave => {
                    let spot = placer.place(rng, (0.45, 0.55), (at[1] - 0.25, at[1] - 0.02), 0.08);
                    s.layout.objects.push(object_on_table(
                        "bowl",
                        "the bowl",
                        bowl,
                        blue,
                        spot,
                        std::f64::consts::PI,
                    ));
                    s.object = 0;
                    s.goal = [
                        at[0] + rng.uniform(-0.02, 0.02),
                        at[1] + rng.uniform(-0.05, 0.05),
                        TABLE_Z,
                    ];
                }
                WipeLeftToRight | WipeRightToLeft => {
                    let l2r = s.task == WipeLeftToRight;
                    let from = if l2r { 1.0 } else { -1.0 };
                    // Folded: narrow enough across y for the open gripper to straddle it.
                    let towel = Shape::Box {
                        half: [0.055, 0.03, 0.006],
                    };
                    let start = [
                        at[0] + rng.uniform(-0.05, 0.02),
                        at[1] + from * rng.uniform(0.12, 0.15),
                    ];
                    let mut o =
                        object_on_table("towel", "the towel", towel, [0.9, 0.3, 0.45, 1.0], start, 0.0);
                    o.pose.translation.z += microwave::HEIGHT;
                    s.layout.objects.push(o);
                    s.object = 0;
                    s.side = if l2r { 0 } else { 1 };
                    s.goal = [start[0], at[1] - from * 0.13, TABLE_Z + microwave::HEIGHT];
                }
                _ => {}
            }
        }
    }
}

fn microwave_at(s: &Setup) -> [f64; 2] {
    s.layout
        .fixtures
        .iter()
        .find_map(|f| {
            if let Fixture::Microwave { at, .. } = f {
                Some(*at)
            } else {
                None
            }
        })
        .unwrap_or([0.95, 0.0])
}

pub fn plan(s: &Setup, sim: &Sim) -> Plan {
    use TaskKind::*;
    let side = s.side;
    let mut b = PlanBuilder::new(sim.eef_poses());
    let rest = sim.layout().rest[side];
    match s.task {
        OpenMicrowave | CloseMicrowave => {
            let Some(j) = sim.joint("mw_hinge") else {
                return b.finish();
            };
            let q0 = sim.joint_value("mw_hinge").unwrap_or(0.0);
            let q1 = if s.task == OpenMicrowave { DOOR_PULL } else { 0.0 };
            let h = j.handle_at(q0);
            let rot = |q: f64| front_level(-q, 0.0);
            let approach = rot(q0) * Vector3::z();
            // Come down to the pre-grasp from above: a wide-open door's handle stands right below the
            // rest pose, and a direct path would sweep the fingers through it.
            let pre = h - approach * 0.1;
            b.go(side, grasp_pose(pre + Vector3::new(0.0, 0.0, 0.12), rot(q0)));
            b.go(side, grasp_pose(pre, rot(q0)));
            b.go(side, grasp_pose(h, rot(q0)));
            b.grip(side, true);
            let n = ((q1 - q0).abs() / 0.12).ceil().max(1.0) as usize;
            let path: Vec<_> = (1..=n)
                .map(|i| {
                    let q = q0 + (q1 - q0) * i as f64 / n as f64;
                    grasp_pose(j.handle_at(q), rot(q))
                })
                .collect();
            b.follow(side, &path, 3);
            b.wait(2);
            b.grip(side, false);
            let back = rot(q1) * Vector3::z();
            b.shift(side, -back * 0.1);
            b.go(side, rest);
        }
        OpenDrawer | CloseDrawer => {
            let Some(j) = sim.joint("drawer_slide") else {
                return b.finish();
            };
            let q0 = sim.joint_value("drawer_slide").unwrap_or(0.0);
            let q1 = if s.task == OpenDrawer { DRAWER_PULL } else { 0.0 };
            let rot = top_down(FRAC_PI_2);
            let h = j.handle_at(q0);
            b.go(side, grasp_pose(h + Vector3::new(0.0, 0.0, 0.1), rot));
            b.go(side, grasp_pose(h, rot));
            b.grip(side, true);
            b.go(side, grasp_pose(j.handle_at(q1), rot));
            b.wait(2);
            b.grip(side, false);
            b.shift(side, Vector3::new(0.0, 0.0, 0.1));
            b.go(side, rest);
        }
        BowlOutOfMicrowave | BowlIntoMicrowave => {
            let mw = microwave_at(s);
            let g = sim.object_grasp_point(s.object);
            let rot = front(0.0, 0.35);
            let approach = rot * Vector3::z();
            let out_x = mw[0] - microwave::HALF_DEPTH - 0.14;
            b.go(side, grasp_pose(g - approach * 0.12, rot));
            b.go(side, grasp_pose(g, rot));
            b.grip(side, true);
            let gp = g - sim.object_pose(s.object).translation.vector; // grasp point relative to the bowl
            if s.task == BowlOutOfMicrowave {
                b.shift(side, Vector3::new(0.0, 0.0, 0.03));
                // Straight out of the opening, at the lifted height.
                let p = g + Vector3::new(0.0, 0.0, 0.03);
                b.go(side, grasp_pose(Vector3::new(out_x, p.y, p.z), rot));
                let over = Vector3::new(s.goal[0], s.goal[1], TABLE_Z + 0.1) + gp;
                b.go(side, grasp_pose(over, rot));
                b.go(
                    side,
                    grasp_pose(Vector3::new(over.x, over.y, TABLE_Z + 0.035 + gp.z), rot),
                );
            } else {
                let floor = TABLE_Z + microwave::WALL;
                b.shift(side, Vector3::new(0.0, 0.0, floor + 0.04 - TABLE_Z));
                let z = floor + 0.04 + 0.025 + gp.z;
                b.go(side, grasp_pose(Vector3::new(out_x, s.goal[1] + gp.y, z), rot));
                b.go(
                    side,
                    grasp_pose(Vector3::new(s.goal[0] + gp.x, s.goal[1] + gp.y, z), rot),
                );
                b.go(
                    side,
                    grasp_pose(
                        Vector3::new(s.goal[0] + gp.x, s.goal[1] + gp.y, floor + 0.03 + gp.z),
                        rot,
                    ),
                );
            }
            b.grip(side, false);
            b.shift(side, -approach * 0.08);
            if s.task == BowlIntoMicrowave {
                let p = b.pose(side);
                b.go(
                    side,
                    nalgebra::Isometry3::from_parts(
                        nalgebra::Translation3::new(out_x - 0.05, p.translation.y, p.translation.z),
                        p.rotation,
                    ),
                );
            }
            b.go(side, rest);
        }
        WipeLeftToRight | WipeRightToLeft => {
            let g = sim.object_grasp_point(s.object);
            let rot = UnitQuaternion::from_euler_angles(0.0, -WIPE_TILT, 0.0) * top_down(0.0);
            b.go(side, grasp_pose(g + Vector3::new(0.0, 0.0, 0.1), rot));
            b.go(side, grasp_pose(g, rot));
            b.grip(side, true);
            // A slow, slightly wavy stroke, as wiping is.
            let n = 8;
            let path: Vec<_> = (1..=n)
                .map(|i| {
                    let u = i as f64 / n as f64;
                    let y = g.y + (s.goal[1] - g.y) * u;
                    let x = g.x + 0.02 * (u * std::f64::consts::TAU).sin();
                    grasp_pose(Vector3::new(x, y, g.z), rot)
                })
                .collect();
            b.follow(side, &path, 3);
            b.grip(side, false);
            b.shift(side, Vector3::new(0.0, 0.0, 0.1));
            b.go(side, rest);
        }
        _ => {}
    }
    b.finish()
}

pub fn score(s: &Setup, sim: &Sim) -> f64 {
    use TaskKind::*;
    match s.task {
        OpenMicrowave => {
            let q = sim.joint_value("mw_hinge").unwrap_or(0.0);
            let held = sim.joint_holder("mw_hinge").is_some();
            stages(&[held || q > 0.1, q > 0.4, q > 0.8, q >= DOOR_OPEN])
        }
        CloseMicrowave => {
            let q = sim.joint_value("mw_hinge").unwrap_or(0.0);
            let q0 = s.extent[0];
            let held = sim.joint_holder("mw_hinge").is_some();
            stages(&[
                held || q < q0 - 0.1,
                q < q0 * 0.6,
                q < q0 * 0.25,
                q <= DOOR_CLOSED,
            ])
        }
        OpenDrawer => {
            let q = sim.joint_value("drawer_slide").unwrap_or(0.0);
            let held = sim.joint_holder("drawer_slide").is_some();
            stages(&[held || q > 0.02, q > 0.06, q > 0.11, q >= DRAWER_OPEN])
        }
        CloseDrawer => {
            let q = sim.joint_value("drawer_slide").unwrap_or(0.0);
            let q0 = s.extent[0];
            let held = sim.joint_holder("drawer_slide").is_some();
            stages(&[
                held || q < q0 - 0.02,
                q < q0 * 0.6,
                q < q0 * 0.3,
                q <= DRAWER_CLOSED,
            ])
        }
        BowlOutOfMicrowave | BowlIntoMicrowave => {
            let mw = microwave_at(s);
            let p = sim.object_pose(s.object);
            let t = p.translation.vector;
            let z0 = s.layout.objects[s.object].pose.translation.z;
            let held = sim.holder_of(s.object).is_some();
            let inside = t.x > mw[0] - microwave::HALF_DEPTH + 0.02
                && t.x < mw[0] + microwave::HALF_DEPTH - 0.02
                && (t.y - mw[1]).abs() < microwave::HALF_WIDTH - 0.03;
            let upright = crate::geom::tilt(&p.rotation) < 0.35;
            if s.task == BowlOutOfMicrowave {
                let outside = t.x < mw[0] - microwave::HALF_DEPTH - 0.03;
                let lifted = held && t.z > z0 + 0.015;
                stages(&[
                    held || outside,
                    lifted || outside,
                    outside,
                    outside && !held && upright && t.z < TABLE_Z + 0.04,
                ])
            } else {
                let lifted = held && t.z > z0 + 0.015;
                stages(&[
                    held || inside,
                    lifted || inside,
                    inside,
                    inside && !held && upright && t.z < TABLE_Z + microwave::WALL + 0.04,
                ])
            }
        }
        WipeLeftToRight | WipeRightToLeft => {
            let t = sim.object_pose(s.object).translation.vector;
            let y0 = s.layout.objects[s.object].pose.translation.y;
            let frac = (t.y - y0) / (s.goal[1] - y0);
            let held = sim.holder_of(s.object).is_some();
            let on_top = t.z > TABLE_Z + microwave::HEIGHT - 0.01;
            stages(&[
                held || frac > 0.1,
                on_top && frac > 0.33,
                on_top && frac > 0.66,
                on_top && frac > 0.8 && !held,
            ])
        }
        _ => 0.0,
    }
}
