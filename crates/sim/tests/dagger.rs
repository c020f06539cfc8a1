//! On-policy takeovers (`bridgevla sim dagger`): driven by the expert itself, every takeover continues
//! the demonstration exactly; driven by a policy that moves half as far as it should, the takeovers
//! start off the demonstration and the recorded expert brings the arms back onto it; driven by one that
//! overshoots far off it, the way back is no faster than the demonstration moves.

use bridgevla_data::lerobot::reader::LeRobotDataset;
use bridgevla_sim::collect::record_episode;
use bridgevla_sim::dagger::{DaggerConfig, collect_dagger};
use bridgevla_sim::policy::{ActionChunk, EpisodeContext, ExpertPolicy, Observation, Policy};
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::TaskKind;
use nalgebra::Vector3;

const TASK: TaskKind = TaskKind::OpenDrawer;
const SEED: u64 = 0;

fn config(out: std::path::PathBuf, window: usize) -> DaggerConfig {
    DaggerConfig {
        tasks: vec![TASK],
        layouts: 1,
        seed: SEED,
        every: 12,
        window,
        recovery_frames: 10,
        execute_steps: 4,
        ensemble: None,
        image_size: 16,
        policy_seed: 0,
        out,
    }
}

/// The expert's chunks with every translation scaled by `.0`: below 1 it lags further behind its plan each
/// chunk, above 1 it overshoots further.
struct ScaledSteps(f64, ExpertPolicy);

impl Policy for ScaledSteps {
    fn name(&self) -> String {
        format!("steps × {}", self.0)
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn reset(&mut self, ctx: &EpisodeContext<'_>) -> bridgevla_sim::Result<()> {
        self.1.reset(ctx)
    }
    fn act(&mut self, obs: &Observation<'_>) -> bridgevla_sim::Result<ActionChunk> {
        let mut c = self.1.act(obs)?;
        for row in c.eef6d.chunks_mut(6) {
            row[..3].iter_mut().for_each(|v| *v *= self.0);
        }
        Ok(c)
    }
}

/// Left and right wrist positions of every frame of episode `i`.
fn positions(ds: &LeRobotDataset, i: usize) -> Vec<[Vector3<f64>; 2]> {
    let ep = ds.read_episode(i, false).unwrap();
    let p = |r: &[f32; 7]| Vector3::new(r[0] as f64, r[1] as f64, r[2] as f64);
    ep.left_wrist
        .iter()
        .zip(&ep.right_wrist)
        .map(|(l, r)| [p(l), p(r)])
        .collect()
}

/// The demonstration of the same layout, and the distance from `x` to its nearest frame.
fn demo() -> Vec<[Vector3<f64>; 2]> {
    let rec = record_episode(TASK, Embodiment::Robot, SEED, None).unwrap();
    assert!(rec.success);
    rec.true_eef
        .iter()
        .map(|e| [e[0].translation.vector, e[1].translation.vector])
        .collect()
}

fn off_demo(demo: &[[Vector3<f64>; 2]], x: &[Vector3<f64>; 2]) -> (f64, usize) {
    demo.iter()
        .enumerate()
        .map(|(j, d)| ((d[0] - x[0]).norm() + (d[1] - x[1]).norm(), j))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap()
}

#[test]
fn takeovers_of_the_expert_itself_continue_its_demonstration() {
    // Executed a few steps a chunk, or ensembled over every frame's chunk as `eval` does (whose alignment of
    // steps to frames `eval.rs`'s ensembling test checks).
    for ensemble in [None, Some(0.01)] {
        let dir = tempfile::tempdir().unwrap();
        expert_takeovers_continue_the_demonstration(DaggerConfig {
            ensemble,
            ..config(dir.path().join("d"), 0)
        });
    }
}

fn expert_takeovers_continue_the_demonstration(cfg: DaggerConfig) {
    let demo = demo();
    let mut policy = ExpertPolicy::new(4);
    let s = collect_dagger(&cfg, &mut policy, &mut |_, _, _| {}).unwrap();
    // Every takeover succeeds, up to the frame where the expert has solved the task on its own.
    assert_eq!(s.skipped, 0, "{s:?}");
    assert!(s.episodes >= 2 && s.solved_by_policy <= 1, "{s:?}");
    assert!(s.mean_offset < 1e-4, "{s:?}");
    let ds = LeRobotDataset::open(&cfg.out).unwrap();
    for i in 0..ds.len() {
        let ep = positions(&ds, i);
        // Recorded to the end: the rest of the demonstration, frame for frame.
        assert!(ep.len() < demo.len(), "episode {i}");
        let j0 = demo.len() - ep.len();
        for (j, x) in ep.iter().enumerate() {
            let d = (demo[j0 + j][0] - x[0]).norm() + (demo[j0 + j][1] - x[1]).norm();
            assert!(d < 1e-4, "episode {i} frame {j}: {d} m off");
        }
    }
}

#[test]
fn takeovers_of_a_lagging_policy_record_the_way_back_to_the_demonstration() {
    let dir = tempfile::tempdir().unwrap();
    let demo = demo();
    let mut policy = ScaledSteps(0.5, ExpertPolicy::new(4));
    let s = collect_dagger(&config(dir.path().join("d"), 16), &mut policy, &mut |_, _, _| {}).unwrap();
    assert!(s.episodes >= 2, "{s:?}");
    assert!(s.mean_offset > 0.01, "the policy should be off the plan: {s:?}");
    let ds = LeRobotDataset::open(dir.path().join("d")).unwrap();
    let mut starts_off = 0;
    for i in 0..ds.len() {
        let ep = positions(&ds, i);
        assert_eq!(ep.len(), 16, "episode {i}: the window");
        if off_demo(&demo, &ep[0]).0 > 0.005 {
            starts_off += 1;
        }
        // The offset has decayed after 10 frames: the arms are back on the demonstration.
        let (d, _) = off_demo(&demo, &ep[10]);
        assert!(
            d < 2e-3,
            "episode {i}: {d} m off the demonstration after the recovery"
        );
    }
    assert!(
        starts_off >= 2,
        "{starts_off} of {} takeovers started off the demonstration",
        ds.len()
    );
}

/// The largest distance either wrist moves between two consecutive frames of `frames`.
fn top_step(frames: &[[Vector3<f64>; 2]]) -> f64 {
    frames
        .windows(2)
        .flat_map(|w| [(w[1][0] - w[0][0]).norm(), (w[1][1] - w[0][1]).norm()])
        .fold(0.0, f64::max)
}

#[test]
fn a_policy_far_off_its_plan_is_brought_back_at_the_experts_pace() {
    let dir = tempfile::tempdir().unwrap();
    let demo = demo();
    let top = top_step(&demo);
    let mut policy = ScaledSteps(3.0, ExpertPolicy::new(4));
    // Asked to come back within a single frame, the expert still takes as many as its own top speed needs.
    let cfg = DaggerConfig {
        recovery_frames: 1,
        ..config(dir.path().join("d"), 0)
    };
    let s = collect_dagger(&cfg, &mut policy, &mut |_, _, _| {}).unwrap();
    let ds = LeRobotDataset::open(dir.path().join("d")).unwrap();
    let mut far = 0;
    for i in 0..ds.len() {
        let ep = positions(&ds, i);
        if off_demo(&demo, &ep[0]).0 > 3.0 * top {
            far += 1;
        }
        // The plan's motion plus the way back, each at most the plan's top speed (and the arms' tracking).
        let step = top_step(&ep);
        assert!(
            step <= 2.0 * top + 2e-3,
            "episode {i}: {step} m in one frame, the demonstration at most {top} m"
        );
    }
    assert!(far >= 1, "no takeover started far off the demonstration: {s:?}");
}
