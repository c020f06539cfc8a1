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
//! States are sampled along expert runs (start, middle, end), so doors are seen both closed and open.
//! Left and right are from the camera's point of view (image columns).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;

use crate::error::{Result, SimError};
use crate::geom::mujoco_to_opencv;
use crate::media::write_png;
use crate::physics::Sim;
use crate::render::{Renderer, View};
use crate::rng::SimRng;
use crate::scene::{Embodiment, Fixture};
use crate::tasks::{LayoutMode, Setup, TaskKind};

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Turn {
    pub from: String,
    pub value: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VlSample {
    pub id: String,
    pub image: String,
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
    // Two distractors may share a noun with nothing else; keep nouns unique so answers are unambiguous.
    let mut seen = std::collections::BTreeSet::new();
    out.retain(|(n, _)| seen.insert(n.clone()));
    out
}

/// Image column of a world point in the head view (OpenCV x), for left/right answers.
fn column(head: &Isometry3<f64>, p: &Vector3<f64>) -> f64 {
    let c = mujoco_to_opencv(head).inverse() * Point3::from(*p);
    c.x / c.z.max(1e-6)
}

fn qa(q: String, a: String) -> (String, String) {
    (q, a)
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
            let marks = [0, plan.len() / 2, plan.len()];
            let mut rng = SimRng::new(s).fork(0x71 + task as u64);
            for k in 0..=plan.len() {
                if k > 0 {
                    let f = &plan.frames[k - 1];
                    sim.frame(f.pose, f.grip);
                }
                if !marks.contains(&k) {
                    continue;
                }
                sim.forward();
                let img = r.render(&mut sim, View::Head)?;
                let id = format!("{}_{s}_{k}", task.name());
                let rel = PathBuf::from("images").join(format!("{id}.png"));
                write_png(&dir.join(&rel), &img)?;
                for (qi, (q, a)) in questions(&setup, &sim, &mut rng).into_iter().enumerate() {
                    samples.push(VlSample {
                        id: format!("{id}_{qi}"),
                        image: rel.to_string_lossy().into_owned(),
                        conversations: vec![
                            Turn {
                                from: "human".into(),
                                value: format!("<image>\n{q}"),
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
