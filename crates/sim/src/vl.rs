//! Vision-language co-training data from the simulated scenes (paper §3.2): question–answer pairs
//! generated from scene state — which objects there are, how many, where (left or right half of the
//! view), left or right of what, open or closed, in or out — paired with the head-camera image of that
//! state, written in the LLaVA conversation format that `bridgevla_data::vl::VlDataset` reads:
//!
//! ```text
//! DIR/vl.json    [{"id", "image": "images/<id>.png", "conversations": [{"from": "human", "value": "<image>\n…"},
//!                                                                     {"from": "gpt", "value": "…"}]}]
//! DIR/images/    head views, H × W RGB PNG
//! ```
//!
//! States are sampled along expert runs (start, middle, end, or every `stride`-th frame), so doors are
//! seen both closed and open. Left and right are from the camera's point of view (image columns).
//!
//! With [`VlOptions::spatial`] each state also gets spatial questions, the grounding Qwen2.5-VL is
//! pretrained on: where a thing the arms act on is in the head view (pixel coordinates of the image, as
//! Qwen's `point_2d`), and where it is relative to each gripper, in centimetres along the head camera's
//! axes (the frame of the bridging action, so that the answer means the same for a hand). With
//! [`VlOptions::all_views`] a sample holds the policy's three views (head, left wrist, right wrist) in the
//! order of its prefix.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;

use crate::error::{Result, SimError};
use crate::geom::mujoco_to_opencv;
use crate::media::write_png;
use crate::physics::Sim;
use crate::render::{Renderer, Rgb, View, intrinsics};
use crate::rng::SimRng;
use crate::scene::{Embodiment, Fixture, HEAD_FOVY_DEG};
use crate::tasks::{LayoutMode, Setup, TaskKind};

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Turn {
    pub from: String,
    pub value: String,
}

/// One image file, or several in prompt order (LLaVA's `"image"` takes either).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ImageRef {
    One(String),
    Many(Vec<String>),
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VlSample {
    pub id: String,
    pub image: ImageRef,
    pub conversations: Vec<Turn>,
}

/// A named thing in the scene with its world position (for left/right questions).
fn things(setup: &Setup, sim: &Sim) -> Vec<(String, Vector3<f64>)> {
    let mut out = Vec::new();
    for (i, o) in setup.layout.objects.iter().enumerate() {
        out.push((o.noun.clone(), sim.object_pose(i).translation.vector));
    }
    for f in &setup.layout.fixtures {
        let (name, at) = match f {
            Fixture::Microwave { at, .. } => ("the microwave".to_string(), at),
            Fixture::Drawer { at, .. } => ("the drawer".to_string(), at),
            Fixture::MugHolder { at } => ("the mug holder".to_string(), at),
            Fixture::Toaster { at } => ("the toaster".to_string(), at),
            Fixture::PowerStrip { at } => ("the power strip".to_string(), at),
            Fixture::Plate { at } => ("the plate".to_string(), at),
            Fixture::Bin { name, at, .. } => (format!("the {name}"), at),
            Fixture::FixedCup { at } => ("the cup".to_string(), at),
        };
        out.push((name, Vector3::new(at[0], at[1], crate::scene::TABLE_Z)));
    }
    unique_names(out)
}

/// The first of each name: two distractors may share a noun with nothing else, and answers must be
/// unambiguous.
fn unique_names(mut named: Vec<(String, Vector3<f64>)>) -> Vec<(String, Vector3<f64>)> {
    let mut seen = std::collections::BTreeSet::new();
    named.retain(|(n, _)| seen.insert(n.clone()));
    named
}

/// Image column of a world point in the head view (OpenCV x), for left/right answers.
fn column(head: &Isometry3<f64>, p: &Vector3<f64>) -> f64 {
    let c = mujoco_to_opencv(head).inverse() * Point3::from(*p);
    c.x / c.z.max(1e-6)
}

fn qa(q: String, a: String) -> (String, String) {
    (q, a)
}

/// The points the arms act on: grasp points of the movable objects and the handles of doors and drawers.
fn contact_points(setup: &Setup, sim: &Sim) -> Vec<(String, Vector3<f64>)> {
    let mut out: Vec<(String, Vector3<f64>)> = setup
        .layout
        .objects
        .iter()
        .enumerate()
        .map(|(i, o)| (o.noun.clone(), sim.object_grasp_point(i)))
        .collect();
    for (joint, noun) in [
        ("drawer_slide", "the drawer handle"),
        ("mw_hinge", "the microwave handle"),
    ] {
        if let (Some(j), Some(q)) = (sim.joint(joint), sim.joint_value(joint)) {
            out.push((noun.to_string(), j.handle_at(q)));
        }
    }
    unique_names(out)
}

/// Pixel of world point `p` in a head image `size` pixels square (OpenCV pinhole, the renderer's
/// intrinsics), or None when it is behind the camera or outside the image.
pub fn head_pixel(head: &Isometry3<f64>, p: &Vector3<f64>, size: u32) -> Option<(i64, i64)> {
    let c = mujoco_to_opencv(head).inverse() * Point3::from(*p);
    if c.z <= 1e-3 {
        return None;
    }
    let [fx, fy, cx, cy] = intrinsics(HEAD_FOVY_DEG, size, size);
    let (u, v) = (fx * c.x / c.z + cx, fy * c.y / c.z + cy);
    let inside = |x: f64| (-0.5..size as f64 - 0.5).contains(&x);
    (inside(u) && inside(v)).then(|| (u.round() as i64, v.round() as i64))
}

/// `d` (metres, head-camera OpenCV axes: x right, y down, z forward) in words, whole centimetres.
fn offset_words(d: &Vector3<f64>) -> String {
    let part = |v: f64, pos: &str, neg: &str| {
        let cm = (v * 100.0).round();
        format!("{} cm {}", cm.abs() as i64, if cm < 0.0 { neg } else { pos })
    };
    format!(
        "{}, {}, {}.",
        part(d.x, "right", "left"),
        part(d.y, "down", "up"),
        part(d.z, "farther", "closer")
    )
}

/// Spatial questions about the current state of `sim` seen in a head image `size` pixels square: where
/// each gripper and each contact point is in the image, and where each contact point is relative to each
/// gripper.
pub fn spatial_questions(setup: &Setup, sim: &Sim, size: u32) -> Vec<(String, String)> {
    let head = sim.head();
    let to_cam = mujoco_to_opencv(&head).inverse().rotation;
    let who = if setup.layout.embodiment.is_human() {
        "hand"
    } else {
        "gripper"
    };
    let grippers = [("left", sim.grasp_point(0)), ("right", sim.grasp_point(1))];
    let mut out = Vec::new();
    let points = contact_points(setup, sim);
    let named = grippers
        .iter()
        .map(|(side, p)| (format!("the {side} {who}"), *p))
        .chain(points.iter().cloned());
    for (n, p) in named {
        if let Some((u, v)) = head_pixel(&head, &p, size) {
            out.push(qa(
                format!("Point to {n} in the head view."),
                format!("({u}, {v})"),
            ));
        }
    }
    for (n, p) in &points {
        for (side, g) in &grippers {
            out.push(qa(
                format!("Where is {n} relative to the {side} {who}?"),
                offset_words(&(to_cam * (p - g))),
            ));
        }
    }
    out
}

/// What [`generate_with`] samples, renders and asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct VlOptions {
    /// Every `stride`-th frame of each expert run, the last included (None: start, middle and end).
    pub stride: Option<usize>,
    /// Each sample holds the three views of the policy's prefix (head, left wrist, right wrist) instead
    /// of the head view alone.
    pub all_views: bool,
    /// Add [`spatial_questions`] to every state.
    pub spatial: bool,
}

/// Question–answer pairs about the current state of `sim`.
pub fn questions(setup: &Setup, sim: &Sim, rng: &mut SimRng) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let items = things(setup, sim);
    let head = sim.head();
    let names: Vec<&str> = items.iter().map(|(n, _)| n.as_str()).collect();
    out.push(qa(
        "What objects can you see on the table?".into(),
        format!("I can see {}.", join(&names)),
    ));
    let free = setup.layout.objects.len();
    out.push(qa(
        "How many movable objects are on the table?".into(),
        format!("{free}"),
    ));
    if let Some((n, p)) = items.get(rng.below(items.len())) {
        let side = if column(&head, p) < 0.0 { "left" } else { "right" };
        out.push(qa(
            format!("Is {n} on the left or on the right side of the image?"),
            format!("On the {side}."),
        ));
    }
    if items.len() >= 2 {
        let i = rng.below(items.len());
        let mut j = rng.below(items.len() - 1);
        if j >= i {
            j += 1;
        }
        let (a, pa) = &items[i];
        let (b, pb) = &items[j];
        let rel = if column(&head, pa) < column(&head, pb) {
            "left"
        } else {
            "right"
        };
        out.push(qa(
            format!("Is {a} to the left or to the right of {b}?"),
            format!("{} is to the {rel} of {b}.", cap(a)),
        ));
    }
    if let Some(q) = sim.joint_value("mw_hinge") {
        let state = if q > 0.3 {
            "open"
        } else if q < 0.08 {
            "closed"
        } else {
            "partly open"
        };
        out.push(qa(
            "Is the microwave door open or closed?".into(),
            format!("The microwave door is {state}."),
        ));
    }
    if let Some(q) = sim.joint_value("drawer_slide") {
        let state = if q > 0.05 {
            "open"
        } else if q < 0.015 {
            "closed"
        } else {
            "partly open"
        };
        out.push(qa(
            "Is the drawer open or closed?".into(),
            format!("The drawer is {state}."),
        ));
    }
    for (i, o) in setup.layout.objects.iter().enumerate() {
        let held = sim.holder_of(i).map(|s| if s == 0 { "left" } else { "right" });
        if let Some(hand) = held {
            let who = if setup.layout.embodiment.is_human() {
                "hand"
            } else {
                "gripper"
            };
            out.push(qa(
                format!("What is the {hand} {who} holding?"),
                format!("It is holding {}.", o.noun),
            ));
        }
        if o.name == "charger" {
            let a = if sim.world_held(i) {
                "Yes, it is plugged into the power strip."
            } else {
                "No, it is unplugged."
            };
            out.push(qa("Is the charger plugged in?".into(), a.into()));
        }
        if o.name == "toast" {
            let a = if sim.world_held(i) {
                "It is in the toaster."
            } else if held.is_some() {
                "It is being held."
            } else {
                "It is out of the toaster."
            };
            out.push(qa("Where is the toast?".into(), a.into()));
        }
    }
    out
}

fn cap(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().collect::<String>() + c.as_str())
        .unwrap_or_default()
}

fn join(items: &[&str]) -> String {
    match items {
        [] => "nothing".into(),
        [a] => a.to_string(),
        [rest @ .., last] => format!("{} and {last}", rest.join(", ")),
    }
}

/// Writes VL samples for `episodes` seeds of each task (three states per run) under `dir`.
pub fn generate(
    tasks: &[TaskKind],
    episodes: usize,
    seed: u64,
    dir: &Path,
    image_size: u32,
) -> Result<Vec<VlSample>> {
    generate_with(tasks, episodes, seed, dir, image_size, VlOptions::default())
}

/// [`generate`] with the sampling, views and questions of `opts`.
pub fn generate_with(
    tasks: &[TaskKind],
    episodes: usize,
    seed: u64,
    dir: &Path,
    image_size: u32,
    opts: VlOptions,
) -> Result<Vec<VlSample>> {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).map_err(SimError::io(&images))?;
    let mut renderer: Option<Renderer> = None;
    let mut samples = Vec::new();
    for &task in tasks {
        for e in 0..episodes as u64 {
            let s = seed + e;
            let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed: s });
            let mut sim = Sim::with_offscreen(&setup.layout, image_size, image_size)?;
            if renderer.is_none() {
                renderer = Some(Renderer::new(&sim, image_size, image_size)?);
            }
            let Some(r) = renderer.as_mut() else { continue };
            let plan = setup.plan(&sim);
            let marks: Vec<usize> = match opts.stride {
                Some(n) => (0..=plan.len())
                    .filter(|k| k % n.max(1) == 0 || *k == plan.len())
                    .collect(),
                None => vec![0, plan.len() / 2, plan.len()],
            };
            let mut rng = SimRng::new(s).fork(0x71 + task as u64);
            for k in 0..=plan.len() {
                if k > 0 {
                    let f = &plan.frames[k - 1];
                    sim.frame(f.pose, f.grip);
                }
                if !marks.contains(&k) {
                    continue;
                }
                let id = format!("{}_{s}_{k}", task.name());
                let views: Vec<Rgb> = if opts.all_views {
                    r.render_all(&mut sim)?.into()
                } else {
                    sim.forward();
                    vec![r.render(&mut sim, View::Head)?]
                };
                let mut files = Vec::with_capacity(views.len());
                for (img, view) in views.iter().zip(["head", "left_wrist", "right_wrist"]) {
                    let name = if opts.all_views {
                        format!("{id}_{view}.png")
                    } else {
                        format!("{id}.png")
                    };
                    let rel = PathBuf::from("images").join(name);
                    write_png(&dir.join(&rel), img)?;
                    files.push(rel.to_string_lossy().into_owned());
                }
                let mut pairs = questions(&setup, &sim, &mut rng);
                if opts.spatial {
                    pairs.extend(spatial_questions(&setup, &sim, image_size));
                }
                let placeholders = "<image>\n".repeat(files.len());
                for (qi, (q, a)) in pairs.into_iter().enumerate() {
                    samples.push(VlSample {
                        id: format!("{id}_{qi}"),
                        image: if files.len() == 1 {
                            ImageRef::One(files[0].clone())
                        } else {
                            ImageRef::Many(files.clone())
                        },
                        conversations: vec![
                            Turn {
                                from: "human".into(),
                                value: format!("{placeholders}{q}"),
                            },
                            Turn {
                                from: "gpt".into(),
                                value: a,
                            },
                        ],
                    });
                }
            }
        }
    }
    let path = dir.join("vl.json");
    let json = serde_json::to_string_pretty(&samples).map_err(|e| SimError::Write {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&path, json).map_err(SimError::io(&path))?;
    Ok(samples)
}
