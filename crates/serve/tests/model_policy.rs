//! A real `tiny` checkpoint behind the server with real-time chunking: the delayed rows of `prev_actions`
//! come back exactly in `actions` and `eef6d`, the metadata frame describes the keys, a remainder with
//! delay 0 and the hard mask pins nothing, and each malformed remainder gets a 1011 error naming its key
//! while the server keeps serving.

use std::path::PathBuf;

use bridgevla_actions::{Component, NormStats, NormStatsFile};
use bridgevla_model::policy::{InpaintMask, PolicyBundle};
use bridgevla_serve::wire::{self, NdArray};
use bridgevla_serve::{ImageU8, ModelPolicy, Observation, Policy, PolicyClient, ServerConfig, spawn};
use candle_core::Device;
use rmpv::Value;
use tungstenite::Message;

const K: usize = 4;

/// A fresh random `tiny` checkpoint with eef6d statistics that make normalization a real affine map.
fn checkpoint(tag: &str) -> PathBuf {
    checkpoint_with(tag, false)
}

/// [`checkpoint`], optionally taking the proprioceptive state.
fn checkpoint_with(tag: &str, state_input: bool) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bridgevla-serve-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut cfg = bridgevla_model::policy::preset_config("tiny").unwrap();
    cfg.state_input = state_input;
    let bundle = PolicyBundle::init_config(cfg, None, 0, &Device::Cpu).unwrap();
    let mut stats = NormStatsFile::default();
    stats.insert(
        Component::Eef6d,
        NormStats {
            mean: vec![0.0; 12],
            std: vec![1.0; 12],
            q01: vec![-0.1; 12],
            q99: vec![0.2; 12],
            per_step: None,
        },
    );
    bundle.save(&dir, Some(&stats.to_json())).unwrap();
    dir
}

fn observation(prev: Option<Vec<f32>>, delay: usize) -> Observation {
    Observation {
        head: ImageU8 {
            height: 30,
            width: 40,
            data: (0..30 * 40 * 3).map(|i| (i % 253) as u8).collect(),
        },
        left_wrist: None,
        right_wrist: None,
        prompt: "put the cup into the bowl".into(),
        eef_pose: None,
        gripper: None,
        return_wrist3d: false,
        prev_actions: prev,
        delay,
        inpaint: InpaintMask::Hard,
    }
}

/// m rows in the `actions` layout: eef6d inside the statistics' range, grippers 0/1.
fn remainder(m: usize) -> Vec<f32> {
    (0..m)
        .flat_map(|j| {
            let mut row: Vec<f32> = (0..12).map(|c| 0.01 * (j * 12 + c) as f32 - 0.05).collect();
            row.extend([(j % 2) as f32, 1.0 - (j % 2) as f32]);
            row
        })
        .collect()
}

#[test]
fn delayed_rows_come_back_exactly_and_bad_remainders_name_their_key() {
    let dir = checkpoint("rtc");
    let policy = ModelPolicy::load(&dir, &Device::Cpu).unwrap();
    let server = spawn("127.0.0.1:0", policy, ServerConfig::default()).unwrap();
    let url = format!("ws://{}", server.local_addr);
    let mut client = PolicyClient::connect(&url).unwrap();
    let rtc = wire::get(client.metadata(), "real_time_chunking").expect("metadata names real-time chunking");
    assert_eq!(
        wire::get(rtc, "max_prev_rows").and_then(Value::as_u64),
        Some(K as u64)
    );

    let prev = remainder(3);
    for inpaint in [InpaintMask::Hard, InpaintMask::Soft] {
        let mut obs = observation(Some(prev.clone()), 2);
        obs.inpaint = inpaint;
        let reply = client.infer(&obs).unwrap();
        assert_eq!(reply.horizon, K);
        for j in 0..2 {
            for c in 0..14 {
                let (got, want) = (reply.actions[j * 14 + c], prev[j * 14 + c]);
                assert!(
                    (got - want).abs() < 1e-5,
                    "{inpaint:?} row {j} col {c}: {got} vs {want}"
                );
            }
            for c in 0..12 {
                assert!((reply.eef6d[j * 12 + c] - prev[j * 14 + c]).abs() < 1e-5);
            }
        }
        // Row 2 is past the delay: not pinned.
        let row2 = (0..12)
            .map(|c| (reply.eef6d[24 + c] - prev[28 + c]).abs())
            .fold(0f32, f32::max);
        assert!(row2 > 1e-4, "{inpaint:?}: row 2 was pinned");
    }

    // Malformed remainders: each a text frame naming the key, then close 1011.
    let base = || {
        let Value::Map(m) = observation(None, 0).to_request() else {
            unreachable!()
        };
        m
    };
    let with = |extra: Vec<(&str, Value)>| {
        let mut m = base();
        m.extend(extra.into_iter().map(|(k, v)| (Value::from(k), v)));
        Message::Binary(wire::encode(&Value::Map(m)).unwrap().into())
    };
    let arr = |rows: usize, cols: usize, v: f32| {
        NdArray::from_f32(vec![rows, cols], &vec![v; rows * cols]).to_value()
    };
    let mut nan = remainder(2);
    nan[5] = f32::NAN;
    let cases = [
        (
            with(vec![("prev_actions", arr(5, 14, 0.0)), ("delay", 1.into())]),
            "prev_actions",
        ),
        (
            with(vec![("prev_actions", arr(2, 12, 0.0)), ("delay", 1.into())]),
            "prev_actions",
        ),
        (with(vec![("prev_actions", arr(0, 14, 0.0))]), "prev_actions"),
        (
            with(vec![
                ("prev_actions", NdArray::from_f32(vec![2, 14], &nan).to_value()),
                ("delay", 1.into()),
            ]),
            "prev_actions: non-finite value at row 0, column 5",
        ),
        (
            with(vec![("prev_actions", arr(2, 14, 0.0)), ("delay", 3.into())]),
            "delay",
        ),
        (
            with(vec![("delay", 1.into())]),
            "delay: 1 steps without prev_actions",
        ),
        (
            with(vec![("prev_actions", arr(2, 14, 0.0)), ("delay", (-1).into())]),
            "delay",
        ),
        (
            with(vec![
                ("prev_actions", arr(2, 14, 0.0)),
                ("inpaint", "guided".into()),
            ]),
            "inpaint",
        ),
    ];
    for (frame, needle) in cases {
        let (mut ws, _) = tungstenite::connect(&url).unwrap();
        let _metadata = ws.read().unwrap();
        ws.send(frame).unwrap();
        match ws.read().unwrap() {
            Message::Text(t) => assert!(t.contains(needle), "{t:?} lacks {needle:?}"),
            other => panic!("expected an error frame for {needle:?}, got {other:?}"),
        }
        match ws.read() {
            Ok(Message::Close(Some(c))) => assert_eq!(u16::from(c.code), 1011),
            other => panic!("expected close 1011, got {other:?}"),
        }
    }
    // The first connection is still served.
    assert_eq!(client.infer(&observation(None, 0)).unwrap().horizon, K);
    server.shutdown();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn delay_zero_pins_nothing_and_a_bad_neighbour_fails_alone() {
    let dir = checkpoint("rtc0");
    // Two fresh servers' first batches draw the same noise.
    let mut a = ModelPolicy::load(&dir, &Device::Cpu).unwrap();
    let mut b = ModelPolicy::load(&dir, &Device::Cpu).unwrap();
    let plain = a.infer_batch(&[observation(None, 0)]);
    let zero = b.infer_batch(&[observation(Some(remainder(3)), 0)]);
    assert_eq!(plain[0].as_ref().unwrap(), zero[0].as_ref().unwrap());

    // In one batch, a remainder longer than the horizon fails its own request only.
    let mut c = ModelPolicy::load(&dir, &Device::Cpu).unwrap();
    let out = c.infer_batch(&[observation(Some(remainder(K + 1)), 1), observation(None, 0)]);
    let err = out[0].as_ref().expect_err("m > k is refused");
    assert!(
        err.starts_with("prev_actions") && err.contains("1 to 4 rows"),
        "{err}"
    );
    assert_eq!(out[1].as_ref().unwrap(), plain[0].as_ref().unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_checkpoint_with_state_input_needs_poses_and_grippers_and_uses_them() {
    let dir = checkpoint_with("state", true);
    let mut p = ModelPolicy::load(&dir, &Device::Cpu).unwrap();
    assert_eq!(
        wire::get(&p.metadata(), "state_input"),
        Some(&Value::Boolean(true))
    );
    let pose = |x: f64| bridgevla_actions::Pose::from_xyz_euler([x, 0.2, 0.5], [0.0, 0.1, 0.0]);
    let with = |x: f64, g: Option<[f64; 2]>| Observation {
        eef_pose: Some([pose(x), pose(-x)]),
        gripper: g,
        ..observation(None, 0)
    };
    // Each refusal names the missing key; the request with everything is served.
    let out = p.infer_batch(&[observation(None, 0), with(0.1, None), with(0.1, Some([0.0, 1.0]))]);
    let err = out[0].as_ref().expect_err("no poses");
    assert!(err.starts_with("observation/eef_pose/left: missing"), "{err}");
    let err = out[1].as_ref().expect_err("no grippers");
    assert!(err.starts_with("observation/gripper: missing"), "{err}");
    let served = out[2].as_ref().unwrap().clone();
    // Another state, another chunk (a fresh server draws the same noise for its first batch).
    let mut q = ModelPolicy::load(&dir, &Device::Cpu).unwrap();
    let moved = q.infer_batch(&[
        observation(None, 0),
        with(0.1, None),
        with(-0.3, Some([0.0, 1.0])),
    ]);
    assert_ne!(moved[2].as_ref().unwrap().eef6d, served.eef6d);
    // The gripper key travels through the wire format.
    let obs = with(0.1, Some([1.0, 0.0]));
    assert_eq!(
        Observation::from_request(&obs.to_request()).unwrap().gripper,
        Some([1.0, 0.0])
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
