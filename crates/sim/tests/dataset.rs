//! The one rendering test: collect small robot and human datasets at the `sim-s` size through the data
//! layer's LeRobot writer, read them back with its reader, and check that
//! - poses, gripper, instruction, source kind and intrinsics survive the round trip;
//! - projecting the read-back wrist pose with the read-back head pose `T_wc` and intrinsics lands on the
//!   rendered gripper / hand: the pixel changes when the same episode is rendered without the effectors;
//! - a wrong camera convention (MuJoCo axes, no OpenCV flip) would *not* land there (the check has teeth).

use bridgevla_data::episode::View;
use bridgevla_data::lerobot::reader::LeRobotDataset;
use bridgevla_sim::collect::{CollectConfig, RecordOptions, SIM_S_SIZE, collect, record_episode_with};
use bridgevla_sim::physics::Sim;
use bridgevla_sim::render::Renderer;
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

fn iso(row: &[f32; 7]) -> Isometry3<f64> {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(
        row[6] as f64,
        row[3] as f64,
        row[4] as f64,
        row[5] as f64,
    ));
    Isometry3::from_parts(Translation3::new(row[0] as f64, row[1] as f64, row[2] as f64), q)
}

/// Fraction of (frame, side) projections that land where the effector is drawn.
fn hit_rate(
    t_wc: &[Isometry3<f64>],
    wrists: [&[[f32; 7]]; 2],
    k: [f64; 4],
    with: &bridgevla_data::FrameSource,
    without: &bridgevla_data::FrameSource,
) -> (f64, usize) {
    let (mut hits, mut total) = (0, 0);
    for t in (0..t_wc.len()).step_by(2) {
        let (a, b) = (with.frame(t).unwrap(), without.frame(t).unwrap());
        for w in wrists {
            let p = t_wc[t].inverse() * Point3::from(iso(&w[t]).translation.vector);
            if p.z <= 0.05 {
                continue;
            }
            let (u, v) = (k[0] * p.x / p.z + k[2], k[1] * p.y / p.z + k[3]);
            let (u, v) = (u.round() as i64, v.round() as i64);
            if u < 2 || v < 2 || u >= a.width as i64 - 2 || v >= a.height as i64 - 2 {
                continue;
            }
            total += 1;
            // Any pixel of the 3×3 neighbourhood (estimator noise and rounding) that the effector covers.
            let covered = (-1..=1).any(|dv| {
                (-1..=1).any(|du| {
                    let (x, y) = ((u + du) as usize, (v + dv) as usize);
                    let (pa, pb) = (a.pixel(x, y), b.pixel(x, y));
                    (0..3)
                        .map(|c| (pa[c] as i32 - pb[c] as i32).abs())
                        .max()
                        .unwrap_or(0)
                        > 20
                })
            });
            hits += covered as usize;
        }
    }
    (hits as f64 / total.max(1) as f64, total)
}

#[test]
fn collected_datasets_read_back_with_wrists_on_the_rendered_effectors() {
    let dir = tempfile::tempdir().unwrap();
    for (emb, task) in [
        (Embodiment::Robot, TaskKind::PickPlace),
        (Embodiment::HumanLab, TaskKind::OpenDrawer),
    ] {
        let out = dir.path().join(emb.as_str());
        let cfg = CollectConfig {
            embodiment: emb,
            tasks: vec![task],
            episodes: 1,
            seed: 4,
            out: out.clone(),
            image_size: SIM_S_SIZE,
            perturb: None,
        };
        let summary = collect(&cfg).unwrap();
        assert_eq!(summary.episodes, 1);

        let ds = LeRobotDataset::open(&out).unwrap();
        assert_eq!(ds.len(), 1);
        let ep = ds.read_episode(0, true).unwrap();
        let probe = Sim::with_offscreen(
            &Setup::new(task, emb, LayoutMode::Train { seed: 4 }).layout,
            SIM_S_SIZE,
            SIM_S_SIZE,
        )
        .unwrap();
        let mut r = Renderer::new(&probe, SIM_S_SIZE, SIM_S_SIZE).unwrap();
        let rec = record_episode_with(task, emb, 4, Some(&mut r), RecordOptions::default()).unwrap();
        let bare = record_episode_with(
            task,
            emb,
            4,
            Some(&mut r),
            RecordOptions {
                hide_effectors: true,
                ..RecordOptions::default()
            },
        )
        .unwrap();

        // Round trip of the non-image fields.
        assert_eq!(ep.len(), rec.episode.len());
        // The reader renormalizes quaternions, so rows agree to f32 rounding.
        for (a, b) in [
            (&ep.head_camera, &rec.episode.head_camera),
            (&ep.left_wrist, &rec.episode.left_wrist),
            (&ep.right_wrist, &rec.episode.right_wrist),
        ] {
            let worst = a
                .iter()
                .zip(b.iter())
                .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs()))
                .fold(0.0, f32::max);
            assert!(worst < 1e-6, "{}: pose rows differ by {worst}", emb.as_str());
        }
        assert_eq!(ep.gripper, rec.episode.gripper);
        assert_eq!(ep.instruction, rec.episode.instruction);
        assert_eq!(ep.source_kind, rec.episode.source_kind);
        let ki = ep.head_intrinsics.expect("head intrinsics stored");
        assert_eq!((ki.width, ki.height), (SIM_S_SIZE, SIM_S_SIZE));
        let head = ep.cameras.get(View::Head).expect("head view stored");
        assert_eq!(
            head.frame(10).unwrap().data,
            rec.episode
                .cameras
                .get(View::Head)
                .unwrap()
                .frame(10)
                .unwrap()
                .data
        );
        let has_wrist_views = ep.cameras.get(View::LeftWrist).is_some();
        assert_eq!(
            has_wrist_views,
            emb == Embodiment::Robot,
            "humans have no wrist cameras"
        );

        let t_wc: Vec<_> = ep.head_camera.iter().map(iso).collect();
        let k = [ki.fx, ki.fy, ki.cx, ki.cy];
        let without = bare.episode.cameras.get(View::Head).unwrap();
        let (rate, n) = hit_rate(&t_wc, [&ep.left_wrist, &ep.right_wrist], k, head, without);
        assert!(n >= 20, "{}: only {n} projections inside the image", emb.as_str());
        assert!(
            rate >= 0.9,
            "{}: wrist projections on the effector in {:.0}% of {n}",
            emb.as_str(),
            rate * 100.0
        );

        if emb == Embodiment::Robot {
            replay_read_back_actions(&ep, task, 4);
        }

        // Negative control: the MuJoCo camera pose used as if it were OpenCV-style misses.
        let flip = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        let wrong: Vec<_> = t_wc
            .iter()
            .map(|p| Isometry3::from_parts(p.translation, p.rotation * flip))
            .collect();
        let (wrong_rate, _) = hit_rate(&wrong, [&ep.left_wrist, &ep.right_wrist], k, head, without);
        assert!(
            wrong_rate < 0.5,
            "{}: the wrong convention hits {:.0}%",
            emb.as_str(),
            wrong_rate * 100.0
        );
    }
}

/// The read-back dataset's own `eef6d` + `gripper` chunks (extracted by the data layer), executed
/// closed-loop as `W[t]·a_i` from the simulator's current poses with replanning every 8 steps, redo the
/// task on the same layout.
fn replay_read_back_actions(ep: &bridgevla_data::Episode, task: TaskKind, seed: u64) {
    use bridgevla_actions::{Component, ComponentSet, Pose, execute_eef6d};
    let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed });
    let mut sim = Sim::new(&setup.layout).unwrap();
    let comps: ComponentSet = [Component::Eef6d, Component::Gripper].into_iter().collect();
    let k = 16;
    while sim.frame_index() + 1 < ep.len() {
        let t = sim.frame_index();
        let chunk = bridgevla_data::chunks::chunk_at(ep, "read-back".as_ref(), t, k, None, comps).unwrap();
        let eef = sim.eef_poses().map(Pose::from_isometry);
        let targets = execute_eef6d([&eef[0], &eef[1]], chunk.eef6d.as_ref().unwrap()).unwrap();
        let grip = chunk.gripper.as_ref().unwrap();
        for (i, p) in targets.iter().enumerate().take(8) {
            if chunk.is_pad[i] {
                break;
            }
            sim.frame(
                [*p[0].isometry(), *p[1].isometry()],
                [grip[2 * i] > 0.5, grip[2 * i + 1] > 0.5],
            );
        }
    }
    assert!(
        setup.success(&sim),
        "replaying the dataset's actions fails the task (score {})",
        setup.score(&sim)
    );
}

#[test]
fn pose_only_in_the_wild_datasets_have_no_gripper_and_no_images() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("wild");
    let cfg = CollectConfig {
        embodiment: Embodiment::HumanWild,
        tasks: vec![TaskKind::WipeLeftToRight, TaskKind::OpenMicrowave],
        episodes: 2,
        seed: 0,
        out: out.clone(),
        image_size: 0,
        perturb: None,
    };
    assert_eq!(collect(&cfg).unwrap().episodes, 4);
    let ds = LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.len(), 4);
    assert_eq!(ds.source_kind(), bridgevla_actions::SourceKind::HumanWild);
    let ep = ds.read_episode(3, true).unwrap();
    assert!(ep.gripper.is_none());
    assert!(ep.cameras.get(View::Head).is_none());
    assert_eq!(ep.instruction, "open the microwave door");
    assert!(ep.head_intrinsics.is_none(), "no images, no intrinsics");
}
