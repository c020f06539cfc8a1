//! The policy server (SPEC §9): a websocket endpoint wire-compatible with openpi's, plus `GET /healthz`.
//!
//! Per connection: one binary metadata frame, then request → reply until the client leaves. A bad
//! request gets a text frame with the error and a close with code 1011; other connections keep going.
//! Requests from all connections queue to one model thread, which takes every request waiting (up to
//! `max_batch`) as one batch, so several clients share each forward pass.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use rmpv::Value;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, oneshot};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};

use crate::protocol::{Observation, PolicyOutput, reply};
use crate::wire;

/// A policy the server can drive: the model behind `bridgevla serve`, or anything with the same contract.
pub trait Policy: Send + 'static {
    /// The metadata frame sent on connect (k, `action_hz`, column layout, camera keys, image size, targets).
    fn metadata(&self) -> Value;
    /// One result per observation, in order. An `Err` fails that request only.
    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>>;
}

#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Most requests in one forward pass.
    pub max_batch: usize,
    /// Largest websocket message accepted (a 4K RGB frame is ~25 MB; three views fit).
    pub max_message_bytes: usize,
    /// Requests waiting for the model before new ones wait for room.
    pub queue_capacity: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            max_batch: 8,
            max_message_bytes: 128 << 20,
            queue_capacity: 64,
        }
    }
}

struct Job {
    obs: Observation,
    done: oneshot::Sender<(Result<PolicyOutput, String>, f64)>,
}

/// The model thread: blocks for one request, then drains whatever else is waiting into the same batch.
fn model_loop<P: Policy>(mut policy: P, mut jobs: mpsc::Receiver<Job>, max_batch: usize) {
    while let Some(first) = jobs.blocking_recv() {
        let mut batch = vec![first];
        while batch.len() < max_batch {
            match jobs.try_recv() {
                Ok(job) => batch.push(job),
                Err(_) => break,
            }
        }
        // The observations move into the batch (no copy of their images).
        let (obs, done): (Vec<Observation>, Vec<_>) = batch.into_iter().map(|j| (j.obs, j.done)).unzip();
        let start = Instant::now();
        let mut results = policy.infer_batch(&obs);
        let infer_ms = start.elapsed().as_secs_f64() * 1e3;
        results.resize_with(done.len(), || Err("policy returned too few results".into()));
        for (done, result) in done.into_iter().zip(results) {
            // A client that left mid-request dropped its receiver; its reply is simply discarded.
            let _ = done.send((result, infer_ms));
        }
    }
}

/// A running server; dropping it does not stop it, [`ServerHandle::shutdown`] does.
pub struct ServerHandle {
    pub local_addr: SocketAddr,
    shutdown: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ServerHandle {
    pub fn shutdown(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    /// Blocks until the server stops (it runs until shut down or the process ends).
    pub fn wait(mut self) {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Binds `addr` and serves `policy` on background threads (a tokio runtime and the model thread).
pub fn spawn<P: Policy>(addr: &str, policy: P, config: ServerConfig) -> std::io::Result<ServerHandle> {
    let std_listener = std::net::TcpListener::bind(addr)?;
    std_listener.set_nonblocking(true)?;
    let local_addr = std_listener.local_addr()?;
    let metadata = Arc::new(wire::encode(&policy.metadata()).map_err(std::io::Error::other)?);
    let (tx, rx) = mpsc::channel(config.queue_capacity.max(1));
    let max_batch = config.max_batch.max(1);
    std::thread::Builder::new()
        .name("bridgevla-model".into())
        .spawn(move || model_loop(policy, rx, max_batch))?;
    let (stop_tx, stop_rx) = oneshot::channel();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .build()?;
    let thread = std::thread::Builder::new()
        .name("bridgevla-serve".into())
        .spawn(move || {
            runtime.block_on(async move {
                let Ok(listener) = TcpListener::from_std(std_listener) else {
                    return;
                };
                tokio::select! {
                    _ = accept_loop(listener, tx, metadata, config) => {}
                    _ = stop_rx => {}
                }
            });
        })?;
    Ok(ServerHandle {
        local_addr,
        shutdown: Some(stop_tx),
        thread: Some(thread),
    })
}

async fn accept_loop(
    listener: TcpListener,
    jobs: mpsc::Sender<Job>,
    metadata: Arc<Vec<u8>>,
    config: ServerConfig,
) {
    loop {
        let Ok((stream, _peer)) = listener.accept().await else {
            continue;
        };
        let (jobs, metadata, config) = (jobs.clone(), metadata.clone(), config.clone());
        tokio::spawn(async move {
            let _ = handle_connection(stream, jobs, metadata, config).await;
        });
    }
}

/// Reads the HTTP request head without consuming it, so that a websocket upgrade still sees it whole.
async fn peek_head(stream: &TcpStream) -> std::io::Result<String> {
    let mut buf = vec![0u8; 8192];
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let n = tokio::time::timeout_at(deadline.into(), stream.peek(&mut buf))
            .await
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "request head"))??;
        let head = String::from_utf8_lossy(&buf[..n]).into_owned();
        if head.contains("\r\n\r\n") || n == buf.len() || n == 0 {
            return Ok(head);
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

async fn handle_connection(
    mut stream: TcpStream,
    jobs: mpsc::Sender<Job>,
    metadata: Arc<Vec<u8>>,
    config: ServerConfig,
) -> ConnResult {
    stream.set_nodelay(true)?;
    let head = peek_head(&stream).await?;
    let request_line = head.lines().next().unwrap_or_default().to_string();
    let is_upgrade = head.to_ascii_lowercase().contains("upgrade: websocket");
    if !is_upgrade {
        let response: &[u8] = if request_line.starts_with("GET /healthz") {
            b"HTTP/1.1 200 OK\r\nContent-Type: text/plain\r\nContent-Length: 2\r\nConnection: close\r\n\r\nok"
        } else {
            b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        };
        stream.write_all(response).await?;
        stream.shutdown().await?;
        return Ok(());
    }
    let ws_config = WebSocketConfig::default()
        .max_message_size(Some(config.max_message_bytes))
        .max_frame_size(Some(config.max_message_bytes));
    let mut ws = tokio_tungstenite::accept_async_with_config(stream, Some(ws_config)).await?;
    ws.send(Message::Binary(metadata.as_ref().clone().into())).await?;
    while let Some(msg) = ws.next().await {
        let bytes = match msg {
            Ok(Message::Binary(b)) => b,
            Ok(Message::Close(_)) => break,
            Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => continue,
            Ok(Message::Text(_)) => {
                fail(&mut ws, "expected a binary msgpack frame, got text".into()).await;
                break;
            }
            Err(e) => {
                fail(&mut ws, format!("bad websocket message: {e}")).await;
                break;
            }
        };
        let obs = match wire::decode(&bytes)
            .map_err(Into::into)
            .and_then(|v| Observation::from_request(&v))
        {
            Ok(obs) => obs,
            Err(e) => {
                fail(&mut ws, format!("bad request: {e}")).await;
                break;
            }
        };
        // The reply needs only the poses and flags; the images go to the model thread without a copy.
        let for_reply = reply_context(&obs);
        let (done, result) = oneshot::channel();
        if jobs.send(Job { obs, done }).await.is_err() {
            fail(&mut ws, "the model thread has stopped".into()).await;
            break;
        }
        let Ok((result, infer_ms)) = result.await else {
            fail(&mut ws, "the model thread dropped the request".into()).await;
            break;
        };
        let encoded = result
            .map_err(|e| format!("inference failed: {e}"))
            .and_then(|out| reply(&for_reply, &out, infer_ms).map_err(|e| e.to_string()))
            .and_then(|v| wire::encode(&v).map_err(|e| e.to_string()));
        match encoded {
            Ok(bytes) => ws.send(Message::Binary(bytes.into())).await?,
            Err(e) => {
                fail(&mut ws, e).await;
                break;
            }
        }
    }
    Ok(())
}

/// What [`reply`] reads of a request (poses and flags), without its images.
fn reply_context(obs: &Observation) -> Observation {
    Observation {
        head: crate::protocol::ImageU8 {
            height: 0,
            width: 0,
            data: Vec::new(),
        },
        left_wrist: None,
        right_wrist: None,
        prompt: String::new(),
        eef_pose: obs.eef_pose,
        gripper: obs.gripper,
        return_wrist3d: obs.return_wrist3d,
        prev_actions: None,
        delay: obs.delay,
        inpaint: obs.inpaint,
    }
}

/// The error frame of SPEC §9: the message as text, then close 1011.
async fn fail<S>(ws: &mut tokio_tungstenite::WebSocketStream<S>, message: String)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let _ = ws.send(Message::Text(message.into())).await;
    let close = CloseFrame {
        code: CloseCode::Error,
        reason: "Internal server error".into(),
    };
    let _ = ws.close(Some(close)).await;
}

/// Connection errors end that connection only; they are dropped by the accept loop.
type ConnResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;
