//! Evaluation layouts without physics: held-out layouts differ between trials, repeat for a layout seed,
//! come from the training distribution and never equal a training layout; the paper protocol's two
//! fixed scenes per task are exactly the scenes they always were (a golden file written from the code
//! before held-out layouts existed).
//!
//! `BRIDGEVLA_BLESS=1 cargo test -p bridgevla-sim --test layouts` rewrites the golden file; do that only
//! when the paper scenes are meant to change.

use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};

/// Every number of a setup that a rollout depends on, printed exactly (`{:?}` of an f64 round-trips).
fn fingerprint(s: &Setup) -> String {
    let iso = |p: &nalgebra::Isometry3<f64>| {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        format!(
            "t {:?} {:?} {:?} q {:?} {:?} {:?} {:?}",
            t.x, t.y, t.z, q.x, q.y, q.z, q.w
        )
    };
    let mut out = format!(
        "instruction {:?}\nside {} object {} other {} goal {:?} extent {:?}\nhead {}\n",
        s.instruction,
        s.side,
        s.object,
        s.other,
        s.goal,
        s.extent,
        iso(&s.layout.head)
    );
    for r in &s.layout.rest {
        out += &format!("rest {}\n", iso(r));
    }
    for f in &s.layout.fixtures {
        out += &format!("fixture {f:?}\n");
    }
    for o in &s.layout.objects {
        out += &format!(
            "object {:?} {:?} {:?} {:?} {} fixed {}\n",
            o.name,
            o.noun,
            o.shape,
            o.rgba,
            iso(&o.pose),
            o.fixed_until_grasped
        );
    }
    out
}

fn paper_scenes() -> String {
    let mut out = String::new();
    for task in TaskKind::ALL {
        for scene in 0..2u8 {
            let s = Setup::new(task, Embodiment::Robot, LayoutMode::Eval { scene });
            out += &format!("## {} scene {scene}\n{}", task.name(), fingerprint(&s));
        }
    }
    out
}

#[test]
fn the_paper_protocol_scenes_are_unchanged() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/paper_scenes.txt");
    let now = paper_scenes();
    if std::env::var_os("BRIDGEVLA_BLESS").is_some() {
        std::fs::write(&path, &now).unwrap();
    }
    let golden = std::fs::read_to_string(&path).unwrap();
    for (i, (a, b)) in golden.lines().zip(now.lines()).enumerate() {
        assert_eq!(a, b, "paper scene line {} changed", i + 1);
    }
    assert_eq!(golden.lines().count(), now.lines().count());
}

/// A layout as (structure, numbers): the fingerprint with every number taken out, and those numbers.
fn split(s: &Setup) -> (String, Vec<f64>) {
    let text = fingerprint(s);
    let mut structure = String::new();
    let mut numbers = Vec::new();
    for tok in text.split(|c: char| c.is_whitespace() || "[]{}(),:".contains(c)) {
        match tok.parse::<f64>() {
            Ok(v) => {
                numbers.push(v);
                structure += "# ";
            }
            Err(_) => {
                structure += tok;
                structure += " ";
            }
        }
    }
    (structure, numbers)
}

fn heldout(task: TaskKind, seed: u64, trial: u64) -> Setup {
    Setup::new(task, Embodiment::Robot, LayoutMode::Heldout { seed, trial })
}

#[test]
fn held_out_layouts_differ_between_trials_and_repeat_for_a_seed() {
    for task in TaskKind::ALL {
        let mut seen = Vec::new();
        for seed in [0, 1, 12345] {
            for trial in 0..8 {
                let a = heldout(task, seed, trial);
                assert_eq!(
                    fingerprint(&a),
                    fingerprint(&heldout(task, seed, trial)),
                    "{task} not reproducible"
                );
                let f = fingerprint(&a);
                assert!(
                    !seen.contains(&f),
                    "{task} seed {seed} trial {trial} repeats a layout"
                );
                seen.push(f);
            }
        }
    }
}

#[test]
fn held_out_layouts_follow_the_training_distribution() {
    // Head offset and 0..=2 distractors as in collection (the paper scenes keep the head still and always
    // have two); the task's own objects stay in training's ranges (same code path).
    let nominal = Setup::new(
        TaskKind::OpenDrawer,
        Embodiment::Robot,
        LayoutMode::Eval { scene: 0 },
    )
    .layout
    .head;
    for task in [TaskKind::OpenDrawer, TaskKind::StackLeftCup, TaskKind::PickPlace] {
        let distractors = |s: &Setup| {
            s.layout
                .objects
                .iter()
                .filter(|o| o.name.starts_with("distractor"))
                .count()
        };
        let mut counts = [0usize; 3];
        let mut train_counts = [0usize; 3];
        for trial in 0..60 {
            let s = heldout(task, 3, trial);
            counts[distractors(&s)] += 1;
            assert!((s.layout.head.translation.vector - nominal.translation.vector).norm() > 1e-6);
            assert!((s.layout.head.translation.vector - nominal.translation.vector).norm() < 0.1);
            train_counts[distractors(&Setup::new(
                task,
                Embodiment::Robot,
                LayoutMode::Train { seed: trial },
            ))] += 1;
        }
        assert!(
            counts.iter().all(|&c| c > 5),
            "{task}: distractor counts {counts:?}"
        );
        assert!(
            train_counts.iter().all(|&c| c > 5),
            "{task}: training's {train_counts:?}"
        );
    }
}

#[test]
fn held_out_layouts_never_equal_a_training_layout() {
    // Every task; training seeds 0..300 (collection counts up from small seeds) against four layout seeds
    // × 16 trials, compared number by number.
    for task in TaskKind::ALL {
        let train: Vec<(String, Vec<f64>)> = (0..300)
            .map(|seed| split(&Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed })))
            .collect();
        let mut closest = f64::INFINITY;
        for seed in [0, 1, 2, 777] {
            for trial in 0..16 {
                let (structure, numbers) = split(&heldout(task, seed, trial));
                for (tseed, (ts, tn)) in train.iter().enumerate() {
                    if *ts != structure {
                        continue;
                    }
                    let d = numbers
                        .iter()
                        .zip(tn)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    assert!(
                        d > 1e-9,
                        "{task}: held-out ({seed}, {trial}) equals training seed {tseed}"
                    );
                    closest = closest.min(d);
                }
            }
        }
        assert!(
            closest.is_finite(),
            "{task}: no training layout had a held-out layout's structure"
        );
    }
}
