//! Spatial vision-language answers checked against what MuJoCo renders and against the expert's grasps.

use bridgevla_sim::physics::Sim;
use bridgevla_sim::render::{Renderer, View};
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};
use bridgevla_sim::vl::{VlOptions, generate_with, spatial_questions};

fn answer(pairs: &[(String, String)], question: &str) -> Option<String> {
    pairs.iter().find(|(q, _)| q == question).map(|(_, a)| a.clone())
}

/// `(u, v)` → the two integers.
fn pixel(a: &str) -> (i64, i64) {
    let inner = a.trim_start_matches('(').trim_end_matches(')');
    let mut it = inner.split(", ").map(|x| x.parse::<i64>().unwrap());
    (it.next().unwrap(), it.next().unwrap())
}

/// `3 cm right, 2 cm up, 10 cm farther.` → metres along the head camera's x, y, z.
fn offset(a: &str) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (i, part) in a.trim_end_matches('.').split(", ").enumerate() {
        let mut w = part.split(' ');
        let cm: f64 = w.next().unwrap().parse().unwrap();
        let sign = match w.nth(1).unwrap() {
            "right" | "down" | "farther" => 1.0,
            "left" | "up" | "closer" => -1.0,
            other => panic!("unknown direction {other} in {a:?}"),
        };
        out[i] = sign * cm / 100.0;
    }
    out
}

#[test]
fn pointed_grippers_lie_on_the_pixels_the_grippers_cover() {
    let size = 112;
    for (task, seed) in [(TaskKind::OpenDrawer, 3), (TaskKind::StackLeftCup, 5)] {
        let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed });
        let mut sim = Sim::with_offscreen(&setup.layout, size, size).unwrap();
        let mut r = Renderer::new(&sim, size, size).unwrap();
        let plan = setup.plan(&sim);
        let mut distances = Vec::new();
        for (k, f) in plan.frames.iter().enumerate() {
            sim.frame(f.pose, f.grip);
            if k % 8 != 0 {
                continue;
            }
            sim.forward();
            let with = r.render(&mut sim, View::Head).unwrap();
            sim.set_effectors_hidden(true);
            sim.forward();
            let without = r.render(&mut sim, View::Head).unwrap();
            sim.set_effectors_hidden(false);
            sim.forward();
            // Pixels the arms cover: those that change when the arms are lifted out of the scene.
            let covered: Vec<(i64, i64)> = (0..size as i64)
                .flat_map(|v| (0..size as i64).map(move |u| (u, v)))
                .filter(|&(u, v)| {
                    let i = 3 * (v as usize * size as usize + u as usize);
                    (0..3).any(|c| with.pixels[i + c].abs_diff(without.pixels[i + c]) > 8)
                })
                .collect();
            let pairs = spatial_questions(&setup, &sim, size);
            let mut us = Vec::new();
            for (i, side) in ["left", "right"].into_iter().enumerate() {
                // A held object may cover the point between closed fingers.
                if f.grip[i] {
                    continue;
                }
                // A gripper outside the view gets no pointing question.
                let q = format!("Point to the {side} gripper in the head view.");
                let Some(a) = answer(&pairs, &q) else { continue };
                let (u, v) = pixel(&a);
                let nearest = covered
                    .iter()
                    .map(|&(x, y)| (((x - u).pow(2) + (y - v).pow(2)) as f64).sqrt())
                    .fold(f64::INFINITY, f64::min);
                // The grasp point lies between the fingertips, just beyond them along the gripper:
                // seen from the head it falls up to a few pixels below the fingers' pixels.
                assert!(
                    nearest <= 5.0,
                    "{task} frame {k} {side}: ({u}, {v}) is {nearest:.1} px from the arm"
                );
                us.push(u);
                distances.push(nearest);
            }
            if let [l, r] = us[..] {
                assert!(
                    l < r,
                    "{task} frame {k}: the left gripper is left of the right one"
                );
            }
        }
        assert!(
            distances.len() >= 3,
            "{task}: {} pointed grippers checked",
            distances.len()
        );
        distances.sort_by(f64::total_cmp);
        let median = distances[distances.len() / 2];
        assert!(
            median <= 3.0,
            "{task}: median distance {median:.1} px ({distances:?})"
        );
    }
}

#[test]
fn at_the_expert_grasp_the_contact_point_is_at_the_gripper() {
    for (task, seed, thing) in [
        (TaskKind::OpenDrawer, 1, "the drawer handle"),
        (TaskKind::CloseMicrowave, 2, "the microwave handle"),
        (TaskKind::StackLeftCup, 4, "the left cup"),
    ] {
        let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed });
        let mut sim = Sim::new(&setup.layout).unwrap();
        let plan = setup.plan(&sim);
        let grasp = plan
            .frames
            .iter()
            .position(|f| f.grip[0] || f.grip[1])
            .expect("the expert closes a gripper");
        let side = if plan.frames[grasp].grip[0] {
            "left"
        } else {
            "right"
        };
        // Halfway there, the point is well away from the gripper; at the grasp, on it.
        let mut far = None;
        for (k, f) in plan.frames[..grasp].iter().enumerate() {
            sim.frame(f.pose, f.grip);
            if k == grasp / 3 {
                far = Some(spatial_questions(&setup, &sim, 112));
            }
        }
        let near = spatial_questions(&setup, &sim, 112);
        let q = format!("Where is {thing} relative to the {side} gripper?");
        let names: Vec<&String> = near.iter().map(|(q, _)| q).collect();
        let a = answer(&near, &q).unwrap_or_else(|| panic!("{task}: no {q:?} among {names:?}"));
        let d = offset(&a);
        let norm = d.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(norm <= 0.03, "{task}: {thing} at the grasp is {a}");
        let d_far = offset(&answer(&far.unwrap(), &q).unwrap());
        let far_norm = d_far.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(
            far_norm > 0.05,
            "{task}: a third of the way in, {thing} is already {far_norm:.3} m away"
        );
    }
}

#[test]
fn all_views_samples_name_the_prefix_views_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let opts = VlOptions {
        stride: Some(20),
        all_views: true,
        spatial: true,
    };
    let samples = generate_with(&[TaskKind::OpenDrawer], 1, 0, dir.path(), 64, opts).unwrap();
    let ds = bridgevla_data::vl::VlDataset::open(&dir.path().join("vl.json"), None).unwrap();
    assert_eq!(ds.len(), samples.len());
    let s0 = ds.get(0).unwrap();
    assert_eq!(s0.images.len(), 3);
    let first = &samples[0].conversations[0].value;
    assert!(first.starts_with("<image>\n<image>\n<image>\n"), "{first}");
    // Every 20th frame plus the last, each with spatial questions.
    let frames: std::collections::BTreeSet<&str> =
        samples.iter().map(|s| s.id.rsplit_once('_').unwrap().0).collect();
    assert!(frames.len() >= 3, "{frames:?}");
    assert!(
        samples
            .iter()
            .any(|s| s.conversations[0].value.contains("Point to the drawer handle"))
    );
}
