//! The server end to end over loopback with the project's own client: the metadata frame, replies and
//! their layout, `/healthz`, every kind of bad request (each answered by a text frame and close 1011 while
//! the server keeps serving), clients leaving mid-request and mid-frame, a slow reader, a burst of
//! connections beyond capacity (refused with a text frame and close 1013), a drain that answers the
//! request in flight before closing with 1001, and 8 concurrent clients with no lost or misrouted reply.

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bridgevla_actions::{Pose, execute_eef6d};
use bridgevla_serve::wire::{self, NdArray};
use bridgevla_serve::{
    ClientError, DrainReport, Observation, Policy, PolicyClient, PolicyOutput, Reply, ServerConfig,
    ServerHandle, spawn,
};
use common::{EchoPolicy, K, expected_value, observation};
use rmpv::Value;
use tungstenite::Message;
use tungstenite::protocol::{Role, WebSocket};

fn start(policy: EchoPolicy, config: ServerConfig) -> (ServerHandle, String) {
    let server = spawn("127.0.0.1:0", policy, config).expect("bind");
    let url = format!("ws://{}", server.local_addr);
    (server, url)
}

#[test]
fn replies_follow_the_layout() {
    let (server, url) = start(EchoPolicy::default(), ServerConfig::default());
    let mut client = PolicyClient::connect(&url).expect("connect");
    assert_eq!(
        wire::get(client.metadata(), "horizon").and_then(Value::as_u64),
        Some(K as u64)
    );

    let mut obs = observation("put the cup into the bowl 7", 250);
    let left = Pose::from_xyz_euler([0.3, 0.2, 0.9], [0.1, -0.2, 0.3]);
    let right = Pose::from_xyz_euler([-0.3, 0.2, 0.9], [0.0, 0.4, -1.0]);
    obs.eef_pose = Some([left, right]);
    obs.return_wrist3d = true;
    let reply = client.infer(&obs).expect("infer");
    let v = expected_value(&obs) * 1e-3;
    assert_eq!(reply.horizon, K);
    assert_eq!(reply.actions.len(), K * 14);
    for j in 0..K {
        let row = &reply.actions[j * 14..j * 14 + 14];
        assert!(row[..12].iter().all(|&x| x == v), "row {j}: {row:?}");
        // Raw gripper values i / 8 are thresholded at 0.5 in `actions`, kept raw in `gripper`.
        for side in 0..2 {
            let raw = (j * 2 + side) as f32 / (K * 2) as f32;
            assert_eq!(reply.gripper[j * 2 + side], raw);
            assert_eq!(row[12 + side], if raw >= 0.5 { 1.0 } else { 0.0 });
        }
    }
    assert_eq!(reply.wrist3d.as_ref().map(Vec::len), Some(K * 6));
    assert!(reply.infer_ms >= 0.0);
    // Absolute targets are W[t]·a_i of the relative chunk.
    let chunk: Vec<f64> = reply.eef6d.iter().map(|&x| x as f64).collect();
    let want = execute_eef6d([&left, &right], &chunk).expect("execute");
    let [tl, tr] = reply.eef_target.expect("targets were asked for");
    for j in 0..K {
        for (side, got) in [&tl, &tr].into_iter().enumerate() {
            let w = want[j][side].to_xyz_quat();
            for c in 0..7 {
                assert!(
                    (got[j * 7 + c] as f64 - w[c]).abs() < 1e-5,
                    "target {j} side {side} col {c}"
                );
            }
        }
    }
    client.close();
    server.shutdown();
}

/// The whole HTTP response to `GET /healthz`.
fn healthz(addr: SocketAddr) -> String {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .expect("write");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("read");
    text
}

#[test]
fn healthz_answers_200() {
    let (server, _url) = start(EchoPolicy::default(), ServerConfig::default());
    let text = healthz(server.local_addr);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    server.shutdown();
}

/// Sends one raw frame and expects a text error containing `needle`, then close code 1011.
fn expect_error(url: &str, frame: Message, needle: &str) {
    let (mut ws, _) = tungstenite::connect(url).expect("connect");
    let _metadata = ws.read().expect("metadata");
    ws.send(frame)
        .unwrap_or_else(|e| panic!("sending the request for {needle:?}: {e}"));
    match ws.read().expect("error frame") {
        Message::Text(t) => assert!(t.contains(needle), "error {t:?} does not mention {needle:?}"),
        other => panic!("expected a text error frame, got {other:?}"),
    }
    match ws.read() {
        Ok(Message::Close(Some(c))) => assert_eq!(u16::from(c.code), 1011),
        other => panic!("expected close 1011, got {other:?}"),
    }
}

/// An oversized frame is refused from its header, so the server may close while the client is still
/// writing the payload: then the client sees a reset instead of the error frame. Either way the server must
/// refuse it (never answer with a reply) and carry on.
fn expect_oversize_rejected(url: &str, bytes: usize) {
    let (mut ws, _) = tungstenite::connect(url).expect("connect");
    let _metadata = ws.read().expect("metadata");
    if ws.send(Message::Binary(vec![0u8; bytes].into())).is_err() {
        return;
    }
    match ws.read() {
        Ok(Message::Text(t)) => assert!(t.contains("bad websocket message"), "{t}"),
        Ok(other) => panic!("an oversized frame was answered with {other:?}"),
        Err(_) => {}
    }
}

fn request_with(f: impl FnOnce(&mut Vec<(Value, Value)>)) -> Message {
    let Value::Map(mut m) = observation("open the drawer 1", 0).to_request() else {
        unreachable!()
    };
    f(&mut m);
    Message::Binary(wire::encode(&Value::Map(m)).expect("encode").into())
}

fn set(m: &mut Vec<(Value, Value)>, key: &str, v: Value) {
    m.retain(|(k, _)| wire::key_text(k).as_deref() != Some(key));
    m.push((key.into(), v));
}

#[test]
fn bad_requests_get_an_error_frame_and_the_server_keeps_serving() {
    let config = ServerConfig {
        max_message_bytes: 1 << 20,
        ..ServerConfig::default()
    };
    let (server, url) = start(EchoPolicy::default(), config);
    let head = "observation/images/head";
    expect_error(
        &url,
        request_with(|m| m.retain(|(k, _)| wire::key_text(k).as_deref() != Some(head))),
        head,
    );
    expect_error(
        &url,
        request_with(|m| set(m, head, NdArray::from_f32(vec![2, 2, 3], &[0.0; 12]).to_value())),
        "uint8",
    );
    expect_error(
        &url,
        request_with(|m| set(m, head, NdArray::from_u8(vec![4, 4], vec![0; 16]).to_value())),
        "[4, 4]",
    );
    expect_error(
        &url,
        request_with(|m| set(m, "prompt", Value::Binary(vec![0xff, 0xfe, 0x00]))),
        "prompt: not valid UTF-8",
    );
    expect_error(
        &url,
        request_with(|m| set(m, "observation/images/left_wrist", "a string".into())),
        "left_wrist",
    );
    expect_error(
        &url,
        request_with(|m| {
            set(
                m,
                "observation/eef_pose/left",
                NdArray::from_f32(vec![7], &[0.0; 7]).to_value(),
            )
        }),
        "eef_pose/left",
    );
    // Finite in f64 but not in the f32 reply (a fuzzer find).
    expect_error(
        &url,
        request_with(|m| {
            let mut pose = [0.0f64; 7];
            pose[2] = -9e61;
            pose[6] = 1.0;
            let data = pose.iter().flat_map(|v| v.to_le_bytes()).collect();
            let mut a = NdArray::from_u8(vec![7], data);
            a.dtype = wire::DType::F64;
            set(m, "observation/eef_pose/left", a.to_value());
            set(
                m,
                "observation/eef_pose/right",
                NdArray::from_f32(vec![7], &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]).to_value(),
            );
        }),
        "observation/eef_pose/left: -9e61 is not a finite f32",
    );
    // Grippers: two finite floats.
    expect_error(
        &url,
        request_with(|m| {
            set(
                m,
                "observation/gripper",
                NdArray::from_f32(vec![3], &[0.0; 3]).to_value(),
            )
        }),
        "observation/gripper: [0.0, 0.0, 0.0], expected 2 finite floats",
    );
    expect_error(
        &url,
        request_with(|m| set(m, "observation/gripper", "closed".into())),
        "observation/gripper",
    );
    // Data shorter than its declared shape.
    let mut short = NdArray::from_u8(vec![8, 8, 3], vec![0; 8 * 8 * 3]);
    short.data.truncate(10);
    expect_error(&url, request_with(|m| set(m, head, short.to_value())), "bytes");
    expect_error(&url, Message::Binary(vec![0xc1, 0x00, 0x17].into()), "msgpack");
    expect_error(
        &url,
        Message::Binary(wire::encode(&Value::from(3)).unwrap().into()),
        "expected a map",
    );
    expect_error(&url, Message::Text("hello".into()), "binary");
    expect_oversize_rejected(&url, 2 << 20);
    let fail = request_with(|m| set(m, "prompt", "fail".into()));
    expect_error(&url, fail, "the policy refused");

    // Everyone else is still served.
    let mut client = PolicyClient::connect(&url).expect("connect");
    assert_eq!(
        client
            .infer(&observation("close the drawer 3", 9))
            .expect("infer")
            .horizon,
        K
    );
    server.shutdown();
}

#[test]
fn a_client_leaving_mid_request_does_not_disturb_others() {
    let policy = EchoPolicy {
        delay_ms: 50,
        ..EchoPolicy::default()
    };
    let (server, url) = start(policy.clone(), ServerConfig::default());
    {
        let (mut ws, _) = tungstenite::connect(&url).expect("connect");
        let _ = ws.read().expect("metadata");
        let req = wire::encode(&observation("leaving 1", 1).to_request()).unwrap();
        ws.send(Message::Binary(req.into())).expect("send");
        // Dropped here, before the reply.
    }
    {
        // Half a frame: the header promises 4096 masked bytes, 100 arrive, then the socket closes.
        let (mut ws, _) = tungstenite::connect(&url).expect("connect");
        let _ = ws.read().expect("metadata");
        let tungstenite::stream::MaybeTlsStream::Plain(tcp) = ws.get_mut() else {
            unreachable!("loopback is plain TCP")
        };
        let mut partial = vec![0x82, 0x80 | 126, 0x10, 0x00, 1, 2, 3, 4];
        partial.extend([7u8; 100]);
        tcp.write_all(&partial).expect("write half a frame");
    }
    let mut client = PolicyClient::connect(&url).expect("connect");
    let obs = observation("staying 2", 2);
    let reply = client.infer(&obs).expect("infer");
    assert_eq!(reply.eef6d[0], expected_value(&obs) * 1e-3);
    let text = healthz(server.local_addr);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    server.shutdown();
}

#[test]
fn a_slow_reader_does_not_hold_up_other_clients() {
    // 300 pipelined replies of 256 steps (~29 kB each, ~9 MB in all) that the slow client does not read
    // while another client is served: more than loopback's socket buffers hold, so the server's writes to
    // the slow client stall.
    const PIPELINED: usize = 300;
    let policy = EchoPolicy {
        horizon: 256,
        ..EchoPolicy::default()
    };
    let (server, url) = start(policy, ServerConfig::default());
    let (mut slow, _) = tungstenite::connect(&url).expect("connect");
    let _ = slow.read().expect("metadata");
    let tungstenite::stream::MaybeTlsStream::Plain(tcp) = slow.get_ref() else {
        unreachable!("loopback is plain TCP")
    };
    // A second handle on the same socket writes the requests, so that writing never waits for reading.
    let mut writer = WebSocket::from_raw_socket(tcp.try_clone().expect("clone"), Role::Client, None);
    let requests: Vec<Observation> = (0..PIPELINED)
        .map(|i| observation(&format!("slow {i}"), (i % 250) as u8))
        .collect();
    let sent = requests.clone();
    let writer = std::thread::spawn(move || {
        for obs in &sent {
            let bytes = wire::encode(&obs.to_request()).expect("encode");
            writer.send(Message::Binary(bytes.into())).expect("send");
        }
    });
    let read_reply = |ws: &mut WebSocket<_>| match ws.read().expect("reply") {
        Message::Binary(b) => Reply::from_value(&wire::decode(&b).expect("msgpack")).expect("reply"),
        other => panic!("expected a reply, got {other:?}"),
    };
    // The server is on the slow client's requests; now it is not read for a while.
    let first = read_reply(&mut slow);
    assert_eq!(first.eef6d[0], expected_value(&requests[0]) * 1e-3);

    let mut quick = PolicyClient::connect(&url).expect("connect");
    for r in 0..20 {
        let obs = observation(&format!("quick {r}"), r as u8);
        assert_eq!(
            quick.infer(&obs).expect("served").eef6d[0],
            expected_value(&obs) * 1e-3
        );
    }
    // Every late reply is there, in order.
    for obs in &requests[1..] {
        assert_eq!(read_reply(&mut slow).eef6d[0], expected_value(obs) * 1e-3);
    }
    writer.join().expect("writer");
    server.shutdown();
}

#[test]
fn a_burst_beyond_capacity_is_refused_with_an_error_frame_and_the_admitted_requests_queue() {
    const CAPACITY: usize = 3;
    let policy = EchoPolicy {
        delay_ms: 20,
        ..EchoPolicy::default()
    };
    let config = ServerConfig {
        max_connections: CAPACITY,
        max_batch: 2,
        ..ServerConfig::default()
    };
    let (server, url) = start(policy.clone(), config);
    let mut admitted: Vec<PolicyClient> = (0..CAPACITY)
        .map(|_| PolicyClient::connect(&url).expect("admitted"))
        .collect();
    // A burst of ten more connections at once: each is told why, with close 1013 (try again later).
    let burst: Vec<_> = (0..10)
        .map(|_| {
            let url = url.clone();
            std::thread::spawn(move || {
                let (mut ws, _) = tungstenite::connect(&url).expect("handshake");
                let text = match ws.read().expect("a frame") {
                    Message::Text(t) => t.to_string(),
                    other => panic!("expected the capacity error frame, got {other:?}"),
                };
                let code = match ws.read() {
                    Ok(Message::Close(Some(c))) => u16::from(c.code),
                    other => panic!("expected a close frame, got {other:?}"),
                };
                (text, code)
            })
        })
        .collect();
    for t in burst {
        let (text, code) = t.join().expect("burst client");
        assert!(text.contains("server at capacity: 3 connections"), "{text}");
        assert_eq!(code, 1013);
    }
    // The project's client reports it as the server's error.
    match PolicyClient::connect(&url) {
        Err(ClientError::Server(m)) => assert!(m.contains("at capacity"), "{m}"),
        Err(e) => panic!("expected the capacity error, got {e}"),
        Ok(_) => panic!("a connection beyond capacity was admitted"),
    }
    let text = healthz(server.local_addr);
    assert!(text.starts_with("HTTP/1.1 200"), "healthz at capacity: {text}");

    // The admitted clients' simultaneous requests queue for the model and are all answered.
    std::thread::scope(|s| {
        for (c, client) in admitted.iter_mut().enumerate() {
            s.spawn(move || {
                for r in 0..5 {
                    let obs = observation(&format!("admitted {}", c * 100 + r), r as u8);
                    let reply = client.infer(&obs).expect("served");
                    assert_eq!(reply.eef6d[0], expected_value(&obs) * 1e-3);
                }
            });
        }
    });
    let batches = policy.batches.lock().unwrap().clone();
    assert_eq!(batches.iter().sum::<usize>(), CAPACITY * 5);
    assert!(batches.iter().all(|&b| b <= 2), "{batches:?}");

    // A freed slot admits the next client (its connection task ends shortly after the close).
    admitted.pop().expect("one").close();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut next = loop {
        match PolicyClient::connect(&url) {
            Ok(c) => break c,
            Err(ClientError::Server(m)) if m.contains("at capacity") => {
                assert!(Instant::now() < deadline, "the freed slot never came back");
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => panic!("{e}"),
        }
    };
    let obs = observation("next 9", 9);
    assert_eq!(
        next.infer(&obs).expect("served").eef6d[0],
        expected_value(&obs) * 1e-3
    );
    server.shutdown();
}

/// A policy that reports each batch it starts and holds it until released, so that a test knows a request
/// is inside the model.
struct GatePolicy {
    started: mpsc::Sender<usize>,
    release: mpsc::Receiver<()>,
}

impl Policy for GatePolicy {
    fn metadata(&self) -> Value {
        EchoPolicy::default().metadata()
    }

    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>> {
        let _ = self.started.send(batch.len());
        let _ = self.release.recv();
        EchoPolicy::default().infer_batch(batch)
    }
}

#[test]
fn a_drain_answers_the_request_in_flight_then_closes_going_away() {
    let (started_tx, started) = mpsc::channel();
    let (release, release_rx) = mpsc::channel();
    let policy = GatePolicy {
        started: started_tx,
        release: release_rx,
    };
    let server = spawn("127.0.0.1:0", policy, ServerConfig::default()).expect("bind");
    let (addr, url) = (server.local_addr, format!("ws://{}", server.local_addr));
    let connect = || {
        let (mut ws, _) = tungstenite::connect(&url).expect("connect");
        let _ = ws.read().expect("metadata");
        ws
    };
    let (mut busy, mut idle) = (connect(), connect());
    let obs = observation("in flight 5", 5);
    busy.send(Message::Binary(wire::encode(&obs.to_request()).unwrap().into()))
        .expect("send");
    assert_eq!(started.recv().expect("the model starts the request"), 1);

    let drain = std::thread::spawn(move || server.drain());
    // The listener closes first: new connections are refused while the request is still held.
    let deadline = Instant::now() + Duration::from_secs(30);
    while TcpStream::connect(addr).is_ok() {
        assert!(
            Instant::now() < deadline,
            "the listener stayed open during the drain"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let close_code = |ws: &mut WebSocket<_>| match ws.read() {
        Ok(Message::Close(Some(c))) => u16::from(c.code),
        other => panic!("expected a close frame, got {other:?}"),
    };
    // The idle connection is closed as going away, without waiting for the busy one.
    assert_eq!(close_code(&mut idle), 1001);

    release.send(()).expect("release");
    let reply = match busy.read().expect("the reply") {
        Message::Binary(b) => Reply::from_value(&wire::decode(&b).unwrap()).expect("reply"),
        other => panic!("the request in flight was not answered: {other:?}"),
    };
    assert_eq!(reply.eef6d[0], expected_value(&obs) * 1e-3);
    assert_eq!(close_code(&mut busy), 1001);
    assert_eq!(
        drain.join().expect("drain"),
        DrainReport {
            connections: 2,
            in_flight: 1,
            finished: true
        }
    );
}

#[test]
fn eight_concurrent_clients_lose_no_reply() {
    let policy = EchoPolicy {
        delay_ms: 3,
        ..EchoPolicy::default()
    };
    let (server, url) = start(policy.clone(), ServerConfig::default());
    const CLIENTS: usize = 8;
    const REQUESTS: usize = 25;
    let threads: Vec<_> = (0..CLIENTS)
        .map(|c| {
            let url = url.clone();
            std::thread::spawn(move || -> Result<usize, ClientError> {
                let mut client = PolicyClient::connect(&url)?;
                for r in 0..REQUESTS {
                    let obs = observation(&format!("client {c} request {}", c * 1000 + r), (r % 250) as u8);
                    let reply = client.infer(&obs)?;
                    assert_eq!(
                        reply.eef6d[0],
                        expected_value(&obs) * 1e-3,
                        "client {c} got another's reply"
                    );
                }
                Ok(REQUESTS)
            })
        })
        .collect();
    let served: usize = threads
        .into_iter()
        .map(|t| t.join().expect("thread").expect("no error"))
        .sum();
    assert_eq!(served, CLIENTS * REQUESTS);
    let batches = policy.batches.lock().unwrap().clone();
    assert_eq!(
        batches.iter().sum::<usize>(),
        CLIENTS * REQUESTS,
        "every request reached the model once"
    );
    assert!(batches.iter().all(|&b| b <= ServerConfig::default().max_batch));
    server.shutdown();
}
