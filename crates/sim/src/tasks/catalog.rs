//! The pick-and-place object and container catalogs, free-spot placement and distractors.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::Setup;
use crate::rng::SimRng;
use crate::scene::{Fixture, Object, Shape, TABLE_Z};

/// (noun, shape, colour) of each pick-and-place object.
pub const OBJECTS: [(&str, Shape, [f32; 4]); 14] = [
    (
        "the red block",
        Shape::Box {
            half: [0.022, 0.022, 0.022],
        },
        [0.85, 0.12, 0.1, 1.0],
    ),
    (
        "the green block",
        Shape::Box {
            half: [0.022, 0.022, 0.022],
        },
        [0.15, 0.7, 0.2, 1.0],
    ),
    (
        "the blue block",
        Shape::Box {
            half: [0.022, 0.022, 0.022],
        },
        [0.15, 0.3, 0.85, 1.0],
    ),
    (
        "the yellow can",
        Shape::Cylinder {
            radius: 0.027,
            half_height: 0.04,
        },
        [0.95, 0.85, 0.1, 1.0],
    ),
    (
        "the tomato can",
        Shape::Cylinder {
            radius: 0.03,
            half_height: 0.035,
        },
        [0.8, 0.2, 0.15, 1.0],
    ),
    (
        "the orange ball",
        Shape::Sphere { radius: 0.03 },
        [1.0, 0.55, 0.05, 1.0],
    ),
    (
        "the apple",
        Shape::Sphere { radius: 0.033 },
        [0.75, 0.1, 0.12, 1.0],
    ),
    (
        "the lemon",
        Shape::Sphere { radius: 0.027 },
        [0.98, 0.92, 0.3, 1.0],
    ),
    (
        "the banana",
        Shape::Capsule {
            radius: 0.017,
            half_length: 0.05,
        },
        [0.98, 0.85, 0.25, 1.0],
    ),
    (
        "the carrot",
        Shape::Capsule {
            radius: 0.015,
            half_length: 0.045,
        },
        [0.95, 0.45, 0.05, 1.0],
    ),
    (
        "the purple box",
        Shape::Box {
            half: [0.03, 0.02, 0.025],
        },
        [0.5, 0.2, 0.65, 1.0],
    ),
    (
        "the soap",
        Shape::Box {
            half: [0.035, 0.022, 0.014],
        },
        [0.7, 0.9, 0.95, 1.0],
    ),
    (
        "the sponge",
        Shape::Box {
            half: [0.04, 0.026, 0.018],
        },
        [0.7, 0.85, 0.2, 1.0],
    ),
    (
        "the milk carton",
        Shape::Box {
            half: [0.025, 0.025, 0.045],
        },
        [0.95, 0.95, 0.95, 1.0],
    ),
];

/// (noun, inner half sizes, wall height, colour) of each container.
pub const CONTAINERS: [(&str, [f64; 2], f64, [f32; 4]); 4] = [
    ("the blue bin", [0.09, 0.09], 0.07, [0.2, 0.35, 0.8, 1.0]),
    ("the green basket", [0.08, 0.11], 0.06, [0.25, 0.6, 0.3, 1.0]),
    ("the brown box", [0.1, 0.085], 0.08, [0.5, 0.33, 0.18, 1.0]),
    ("the black tray", [0.11, 0.09], 0.035, [0.12, 0.12, 0.12, 1.0]),
];

/// Occupied footprint discs on the table, for rejection sampling of free spots.
#[derive(Debug, Default)]
pub struct Placer {
    discs: Vec<([f64; 2], f64)>,
}

impl Placer {
    pub fn occupy(&mut self, at: [f64; 2], radius: f64) {
        self.discs.push((at, radius));
    }

    /// A free spot in the box `x`×`y` for a disc of `radius`; falls back to the last draw after 300 tries
    /// (layouts are sized so that this does not happen in practice).
    pub fn place(&mut self, rng: &mut SimRng, x: (f64, f64), y: (f64, f64), radius: f64) -> [f64; 2] {
        let mut p = [0.0; 2];
        for _ in 0..300 {
            p = [rng.uniform(x.0, x.1), rng.uniform(y.0, y.1)];
            if self
                .discs
                .iter()
                .all(|(c, r)| (c[0] - p[0]).hypot(c[1] - p[1]) > r + radius + 0.02)
            {
                break;
            }
        }
        self.occupy(p, radius);
        p
    }
}

/// An upright object resting on the table at `at` with yaw `yaw`.
pub fn object_on_table(
    name: &str,
    noun: &str,
    shape: Shape,
    rgba: [f32; 4],
    at: [f64; 2],
    yaw: f64,
) -> Object {
    Object {
        name: name.to_string(),
        noun: noun.to_string(),
        shape,
        rgba,
        pose: Isometry3::from_parts(
            Translation3::new(at[0], at[1], TABLE_Z + shape.rest_height() + 0.001),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        ),
        fixed_until_grasped: false,
    }
}

pub fn bin(index: usize, at: [f64; 2]) -> Fixture {
    let (noun, half, height, rgba) = CONTAINERS[index];
    Fixture::Bin {
        name: noun.trim_start_matches("the ").to_string(),
        at,
        half,
        height,
        rgba,
    }
}

/// Adds `n` catalog objects not already in the scene, on free spots of the reachable table area.
pub fn add_distractors(setup: &mut Setup, rng: &mut SimRng, placer: &mut Placer, n: usize) {
    for _ in 0..n {
        let used: Vec<String> = setup.layout.objects.iter().map(|o| o.noun.clone()).collect();
        let free: Vec<usize> = (0..OBJECTS.len())
            .filter(|&i| !used.iter().any(|u| u == OBJECTS[i].0))
            .collect();
        if free.is_empty() {
            return;
        }
        let (noun, shape, rgba) = OBJECTS[free[rng.below(free.len())]];
        let at = placer.place(rng, (0.45, 0.8), (-0.55, 0.55), shape.footprint());
        let name = format!("distractor {}", setup.layout.objects.len());
        setup.layout.objects.push(object_on_table(
            &name,
            noun,
            shape,
            rgba,
            at,
            rng.uniform(-1.5, 1.5),
        ));
    }
}
