//! Replaying a LeRobot episode against a server: every step's views arrive letterboxed to the server's
//! `image_size` with the episode's instruction and poses, and the action error of a policy that always
//! predicts "stay still, gripper open" equals the recorded chunks' own size (translation norm, rotation
//! angle, fraction of open grippers), computed here independently from `extract_chunk`.

use std::sync::{Arc, Mutex};

use bridgevla_actions::{Component, ComponentSet, Pose, extract_chunk};
use bridgevla_data::chunks::pose_track;
use bridgevla_data::episode::{Episode, FrameSource, SourceKind};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};
use bridgevla_data::source::DatasetSource;
use bridgevla_serve::replay::ReplayConfig;
use bridgevla_serve::{Observation, Policy, PolicyClient, PolicyOutput, ServerConfig, replay, spawn};
use rmpv::Value;

const K: usize = 4;
const SIZE: usize = 16;
const FRAMES: usize = 12;

/// Predicts the identity motion and open grippers, and records what it was sent.
#[derive(Clone, Default)]
struct StillPolicy {
    seen: Arc<Mutex<Vec<Observation>>>,
}

impl Policy for StillPolicy {
    fn metadata(&self) -> Value {
        Value::Map(vec![
            ("horizon".into(), Value::from(K as u64)),
            ("action_hz".into(), Value::F64(15.0)),
            ("image_size".into(), Value::from(SIZE as u64)),
        ])
    }

    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>> {
        self.seen.lock().unwrap().extend(batch.iter().cloned());
        batch
            .iter()
            .map(|_| {
                Ok(PolicyOutput {
                    eef6d: vec![0.0; K * 12],
                    gripper: vec![0.1; K * 2],
                    wrist3d: None,
                })
            })
            .collect()
    }
}

fn episode() -> Episode {
    let mut ep = Episode::new(SourceKind::Robot, 15.0, "put the block into the bowl".to_string());
    for i in 0..FRAMES {
        let a = i as f32 * 0.1;
        let (s, c) = (a * 0.5).sin_cos();
        ep.push_frame(
            [0.0, -0.3, 0.5, 0.0, 0.0, 0.0, 1.0],
            [0.1 * a.cos(), 0.1 * a.sin(), 0.4, 0.0, 0.0, s, c],
            [0.3, 0.02 * i as f32, 0.4, s, 0.0, 0.0, c],
        );
    }
    ep.gripper = Some((0..FRAMES).map(|i| [(i >= 6) as u8 as f32, 0.0]).collect());
    // 20×10 frames: letterboxed to 16×16 with black bars above and below.
    let frames: Vec<RgbImage> = (0..FRAMES)
        .map(|i| RgbImage::new(20, 10, vec![(50 + 10 * i) as u8; 20 * 10 * 3]).unwrap())
        .collect();
    ep.cameras.head = Some(FrameSource::Decoded(frames.into()));
    ep
}

#[test]
fn replay_sends_every_step_and_measures_the_error_of_a_still_policy() {
    let dir = std::env::temp_dir().join(format!("bridgevla-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let ep = episode();
    let mut w = LeRobotWriter::create(&dir, &DatasetMeta::new(SourceKind::Robot, 15.0)).unwrap();
    w.write_episode(&ep).unwrap();
    w.finish().unwrap();

    let policy = StillPolicy::default();
    let server = spawn("127.0.0.1:0", policy.clone(), ServerConfig::default()).unwrap();
    let mut client = PolicyClient::connect(&format!("ws://{}", server.local_addr)).unwrap();
    let source = DatasetSource::open(&dir, None, Default::default()).unwrap();
    let cfg = ReplayConfig {
        episode: 0,
        stride: 2,
        max_requests: Some(5),
    };
    let report = replay(&mut client, &source, &cfg).unwrap();
    server.shutdown();

    assert_eq!(report.requests, 5);
    assert_eq!(report.horizon, K);
    assert_eq!(report.image_size, Some(SIZE));
    let rt = report.round_trip_ms.unwrap();
    assert!(rt.p50 > 0.0 && rt.p50 <= rt.p90 && rt.p90 <= rt.p99 && rt.p99 <= rt.max);
    assert!(report.infer_ms.is_some() && report.overhead_ms.is_some());

    // What the server saw: steps 0, 2, 4, 6, 8, letterboxed, with the episode's prompt and poses.
    let seen = policy.seen.lock().unwrap().clone();
    assert_eq!(seen.len(), 5);
    for (i, obs) in seen.iter().enumerate() {
        let t = 2 * i;
        assert_eq!((obs.head.height, obs.head.width), (SIZE, SIZE));
        assert_eq!(obs.head.data[0], 0, "top bar is black");
        let mid = (SIZE / 2 * SIZE + SIZE / 2) * 3;
        assert_eq!(obs.head.data[mid], (50 + 10 * t) as u8, "step {t} sent frame {t}");
        assert_eq!(obs.prompt, ep.instruction);
        let [l, _] = obs.eef_pose.expect("poses sent");
        let want = Pose::from_xyz_quat(&ep.left_wrist[t].map(f64::from)).unwrap();
        assert!((l.translation() - want.translation()).norm() < 1e-6);
        assert!(
            obs.left_wrist.is_none(),
            "no wrist view recorded: the server blanks it"
        );
    }

    // The still policy's error is the recorded motion itself.
    let track = pose_track(&ep, &dir).unwrap();
    let set: ComponentSet = [Component::Eef6d, Component::Gripper].into_iter().collect();
    let (mut trans, mut rot, mut open, mut n, mut steps) = (0.0, 0.0, 0usize, 0usize, 0usize);
    for t in [0, 2, 4, 6, 8] {
        let c = extract_chunk(&track, t, K, set).unwrap();
        let (eef, grip) = (c.eef6d.unwrap(), c.gripper.unwrap());
        for j in (0..K).filter(|&j| !c.is_pad[j]) {
            steps += 1;
            for arm in 0..2 {
                let v = &eef[j * 12 + arm * 6..j * 12 + arm * 6 + 6];
                let p = Pose::from_xyz_euler([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
                trans += p.translation().norm();
                rot += p.rotation().angle();
                open += usize::from(grip[j * 2 + arm] < 0.5);
                n += 1;
            }
        }
    }
    // Step 8 + 4 = 12 is past the last frame (11): one padded step.
    assert_eq!(steps, 5 * K - 1);
    let err = report.action_error.expect("a robot dataset has eef6d");
    assert_eq!(err.steps, steps);
    let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-6;
    assert!(close(err.translation_m, trans / n as f64), "{err:?}");
    assert!(close(err.rotation_rad, rot / n as f64), "{err:?}");
    assert!(close(err.gripper_accuracy, open as f64 / n as f64), "{err:?}");
    assert!(err.translation_m.unwrap() > 1e-3, "the episode moves");
    std::fs::remove_dir_all(&dir).unwrap();
}
