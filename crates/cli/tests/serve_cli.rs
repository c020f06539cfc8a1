//! `bridgevla serve` + `bridgevla client --replay` end to end: a random `tiny` checkpoint from `bridgevla
//! init`, a small robot dataset written with the data crate's LeRobot writer, the server as its own
//! process on a free loopback port, and the replay's JSON line (request count, horizon, latency
//! percentiles, action error over every valid step). A missing episode is a clear error. SIGTERM lets the
//! requests in flight finish (each answered, then close 1001) and the server exits 0. `bench serve` prints
//! its JSON line (structure only: timings are never asserted), with the Python server where
//! `BRIDGEVLA_PYTHON` has openpi-client, and drives a checkpoint with 16 real-time-chunking clients
//! without a failed request.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bridgevla_data::episode::{Episode, FrameSource, SourceKind};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};
use serde_json::Value;

const FRAMES: usize = 10;

fn bridgevla() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bridgevla"))
}

fn write_dataset(dir: &Path) {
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
    ep.gripper = Some((0..FRAMES).map(|i| [(i >= 5) as u8 as f32, 0.0]).collect());
    let frames: Vec<RgbImage> = (0..FRAMES)
        .map(|i| {
            RgbImage::new(
                32,
                24,
                (0..32 * 24 * 3).map(|p| ((p + 9 * i) % 251) as u8).collect(),
            )
            .unwrap()
        })
        .collect();
    ep.cameras.head = Some(FrameSource::Decoded(frames.clone().into()));
    ep.cameras.left_wrist = Some(FrameSource::Decoded(frames.into()));
    let mut w = LeRobotWriter::create(dir, &DatasetMeta::new(SourceKind::Robot, 15.0)).unwrap();
    w.write_episode(&ep).unwrap();
    w.finish().unwrap();
}

/// Stops the server process (ours, by its handle) however the test ends.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn healthy(port: u16) -> bool {
    let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(2)));
    let mut text = String::new();
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .is_ok()
        && s.read_to_string(&mut text).is_ok()
        && text.starts_with("HTTP/1.1 200")
}

#[test]
fn client_replays_an_episode_against_bridgevla_serve() {
    let tmp = tempfile::tempdir().unwrap();
    let (ckpt, data) = (tmp.path().join("ckpt"), tmp.path().join("data"));
    init_tiny(&ckpt);
    write_dataset(&data);
    let (_server, port) = serve(&ckpt, Stdio::null());

    let url = format!("ws://127.0.0.1:{port}");
    let out = bridgevla()
        .args(["client", "--server", &url, "--replay", data.to_str().unwrap()])
        .args(["--max-requests", "4", "--stride", "2", "--json"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_str(stdout.lines().last().expect("a JSON line")).unwrap();
    assert_eq!(v["requests"], 4, "{v}");
    assert_eq!(v["horizon"], 4);
    assert_eq!(v["action_hz"], 15.0);
    assert_eq!(v["image_size"], 56);
    assert_eq!(v["instruction"], "put the block into the bowl");
    for key in ["round_trip_ms", "infer_ms", "overhead_ms"] {
        let p = &v[key];
        let (p50, p90, p99) = (
            p["p50"].as_f64().unwrap(),
            p["p90"].as_f64().unwrap(),
            p["p99"].as_f64().unwrap(),
        );
        assert!(p50.is_finite() && p50 <= p90 && p90 <= p99, "{key}: {p}");
    }
    assert!(v["round_trip_ms"]["p50"].as_f64().unwrap() > 0.0);
    // Steps 0, 2, 4, 6 with k = 4 over 10 frames: only step 6's last target (frame 10) is padded.
    let err = &v["action_error"];
    assert_eq!(err["steps"], 15, "{err}");
    for key in ["translation_m", "rotation_rad", "first_step_translation_m"] {
        let e = err[key].as_f64().unwrap();
        assert!(e.is_finite() && e > 0.0, "{key}: {err}");
    }
    let acc = err["gripper_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc), "{err}");

    // A missing episode is an error that names it.
    let out = bridgevla()
        .args(["client", "--server", &url, "--replay", data.to_str().unwrap()])
        .args(["--episode", "3", "--json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("episode 3"), "{stderr}");
}

/// `eval --server URL` drives a policy server through the simulator (each query the views, instruction,
/// poses and grippers; each reply's chunk executed); a task at another rate than the server's is refused.
#[test]
fn eval_drives_a_policy_server_in_closed_loop() {
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("ckpt");
    init_tiny(&ckpt);
    let (_server, port) = serve(&ckpt, Stdio::null());
    let url = format!("ws://127.0.0.1:{port}");
    let eval = |tasks: &str| {
        bridgevla()
            .args([
                "eval", "--server", &url, "--tasks", tasks, "--trials", "1", "--json",
            ])
            .arg("--out")
            .arg(tmp.path().join("eval"))
            .output()
            .unwrap()
    };
    let out = eval("open_drawer");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let report: Value = serde_json::from_str(text.lines().last().unwrap_or_default()).unwrap();
    assert_eq!(report["policy"], url.as_str(), "{report}");
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 1, "{report}");
    assert!(trials[0]["frames"].as_u64().unwrap() > 0, "{report}");

    // The server's chunks are at 15 Hz; the ALOHA scenes run at 50 Hz.
    let out = eval("aloha_transfer_cube");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("action_hz = 15") && err.contains("50 Hz"), "{err}");
    // A checkpoint and a server at once is refused by the argument parser.
    let out = bridgevla()
        .args([
            "eval",
            "--server",
            &url,
            "--checkpoint",
            "expert",
            "--tasks",
            "open_drawer",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
}

/// `bridgevla serve --checkpoint ckpt` on a free local port (its stderr to `stderr`), once it answers
/// `/healthz`; the server stops when the handle drops.
fn serve(ckpt: &Path, stderr: Stdio) -> (Server, u16) {
    let port = free_port();
    let server = Server(
        bridgevla()
            .arg("serve")
            .arg("--checkpoint")
            .arg(ckpt)
            .args(["--host", "127.0.0.1", "--port", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    while !healthy(port) {
        assert!(Instant::now() < deadline, "the server never became healthy");
        std::thread::sleep(Duration::from_millis(100));
    }
    (server, port)
}

/// A fresh random `tiny` checkpoint from `bridgevla init`.
fn init_tiny(dir: &Path) {
    let out = bridgevla()
        .args(["init", "--preset", "tiny", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// A free port: bind one, release it, hand it to the server.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn sigterm_answers_the_requests_in_flight_then_exits_0() {
    use bridgevla_serve::wire;
    use bridgevla_serve::{ImageU8, Observation, Reply};
    use tungstenite::Message;

    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("ckpt");
    init_tiny(&ckpt);
    let (mut server, port) = serve(&ckpt, Stdio::piped());
    let request = |i: u8| {
        let obs = Observation {
            head: ImageU8 {
                height: 24,
                width: 32,
                data: vec![i; 24 * 32 * 3],
            },
            left_wrist: None,
            right_wrist: None,
            prompt: format!("put the block into the bowl {i}"),
            eef_pose: None,
            gripper: None,
            return_wrist3d: false,
            prev_actions: None,
            delay: 0,
            inpaint: Default::default(),
        };
        Message::Binary(wire::encode(&obs.to_request()).unwrap().into())
    };
    let read_reply = |ws: &mut tungstenite::WebSocket<_>| match ws.read().expect("a reply") {
        Message::Binary(b) => Reply::from_value(&wire::decode(&b).unwrap()).expect("a reply"),
        other => panic!("expected a reply, got {other:?}"),
    };
    // Each client sends two requests back to back. Once the first is answered, the second is at the
    // server (in the model, or read and queued, or in the socket when the drain looks): SIGTERM then must
    // still answer it.
    let url = format!("ws://127.0.0.1:{port}");
    let mut clients: Vec<_> = (0..4u8)
        .map(|c| {
            let (mut ws, _) = tungstenite::connect(&url).unwrap();
            let _metadata = ws.read().unwrap();
            ws.send(request(2 * c)).unwrap();
            ws.send(request(2 * c + 1)).unwrap();
            ws
        })
        .collect();
    for ws in &mut clients {
        assert_eq!(read_reply(ws).horizon, 4);
    }
    let pid = server.0.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    for ws in &mut clients {
        let second = read_reply(ws);
        assert_eq!((second.horizon, second.actions.len()), (4, 4 * 14));
        match ws.read() {
            Ok(Message::Close(Some(c))) => assert_eq!(u16::from(c.code), 1001, "{c:?}"),
            other => panic!("expected close 1001 after the last reply, got {other:?}"),
        }
    }
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(status) = server.0.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "the server did not exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    server
        .0
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert_eq!(status.code(), Some(0), "{stderr}");
    assert!(
        stderr.contains("SIGTERM: draining") && stderr.contains("all answered"),
        "{stderr}"
    );
    assert!(
        TcpStream::connect(("127.0.0.1", port)).is_err(),
        "still listening"
    );
}

#[test]
fn bench_serve_drives_a_checkpoint_with_16_real_time_chunking_clients() {
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("ckpt");
    init_tiny(&ckpt);
    let out = bridgevla()
        .args(["bench", "serve", "--checkpoint", ckpt.to_str().unwrap(), "--rtc"])
        .args(["--clients", "16", "--requests", "32", "--model-only"])
        .args(["--image-size", "32", "--views", "2", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(v["preset"], "tiny", "{v}");
    assert_eq!(v["failed_requests"], 0, "{v}");
    // k = 4: two steps executed between requests, delay 1.
    assert_eq!(v["rtc"]["execute"], 2, "{v}");
    assert_eq!(v["rtc"]["delay"], 1, "{v}");
    assert!(v["cpu"].is_string() && v["kernels"].is_string(), "{v}");
    for (run, clients) in [("sequential", 1), ("concurrent", 16)] {
        let r = &v["bridgevla_model"][run];
        assert_eq!(r["requests"], 32, "{run}: {r}");
        assert_eq!(r["clients"], clients);
        assert_eq!(r["failed"], 0);
        // Every request after a client's first carries the remainder, and its delayed row came back.
        assert_eq!(r["rtc_requests"], 32 - clients, "{run}: {r}");
        assert_eq!(r["rtc_pinned_mismatches"], 0, "{run}: {r}");
    }
    let c = &v["concurrent"];
    assert_eq!(
        (c["clients"].as_u64(), c["failed"].as_u64()),
        (Some(16), Some(0)),
        "{c}"
    );
    for key in ["infer_ms", "round_trip_ms"] {
        let (p50, p99) = (
            c[format!("{key}_p50")].as_f64().unwrap(),
            c[format!("{key}_p99")].as_f64().unwrap(),
        );
        assert!(p50.is_finite() && p50 > 0.0 && p50 <= p99, "{key}: {c}");
    }
    assert!(
        v.get("bridgevla_cheap").is_none(),
        "--model-only ran the comparison"
    );
}

#[test]
fn bench_serve_prints_one_json_line() {
    let py = std::env::var("BRIDGEVLA_PYTHON").ok().filter(|py| {
        Command::new(py)
            .args(["-c", "import openpi_client, websockets"])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    let mut cmd = bridgevla();
    cmd.args([
        "bench",
        "serve",
        "--preset",
        "tiny",
        "--requests",
        "8",
        "--clients",
        "2",
    ])
    .args(["--image-size", "32", "--json"]);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tools/serve/openpi_style_server.py"
    );
    if let Some(py) = &py {
        cmd.args(["--python", py, "--python-server", script]);
    } else {
        // Our server is still benchmarked; only the openpi side is skipped.
        bridgevla_model::testing::report_skip(
            "python",
            "bench_serve_prints_one_json_line",
            "BRIDGEVLA_PYTHON does not import openpi_client and websockets: openpi's server not benchmarked",
        );
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let mut sides = vec!["bridgevla_model", "bridgevla_cheap"];
    if py.is_some() {
        sides.push("openpi_python");
        assert!(
            v["overhead_ratio_p50"].as_f64().is_some_and(f64::is_finite),
            "{v}"
        );
    }
    for side in sides {
        for (run, clients) in [("sequential", 1), ("concurrent", 2)] {
            let r = &v[side][run];
            assert_eq!(r["requests"], 8, "{side} {run}: {r}");
            assert_eq!(r["clients"], clients);
            assert!(
                r["overhead_ms"]["p50"].as_f64().is_some() && r["requests_per_s"].as_f64().unwrap() > 0.0
            );
        }
    }
}
