//! The policy server (SPEC §9): a websocket endpoint wire-compatible with openpi's, plus `GET /healthz`.
//!
//! Per connection: one binary metadata frame, then request → reply until the client leaves. A bad
//! request gets a text frame with the error and a close with code 1011; other connections keep going.
//! Requests from all connections queue to one model thread, which takes every request waiting (up to
//! `max_batch`) as one batch, so several clients share each forward pass.
//!
//! Capacity: at most `max_connections` websocket connections are served at once. A client has at most one
//! request outstanding (openpi's protocol is request → reply), so that also bounds the requests queued for
//! the model; a connection beyond it gets a text frame saying so and close 1013 (try again later), and
//! `/healthz` still answers. A slow reader only holds up its own connection: each one is its own task.
//!
//! Stopping: [`ServerHandle::drain`] (what `bridgevla serve` does on SIGTERM) closes the listener, lets every
//! request already received finish and be answered, closes each connection with 1001 (going away) once it
//! is idle, and reports what it finished; [`ServerHandle::shutdown`] stops at once.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use futures_util::{FutureExt, SinkExt, StreamExt};
use rmpv::Value;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc, oneshot, watch};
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
    /// Websocket connections served at once; one more is refused with an error frame and close 1013.
    pub max_connections: usize,
    /// How long [`ServerHandle::drain`] waits for the requests in flight before it gives up on them.
    pub drain_timeout: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            max_batch: 8,
            max_message_bytes: 128 << 20,
            queue_capacity: 64,
            max_connections: 64,
            drain_timeout: Duration::from_secs(30),
        }
    }
}

/// What a drain found and finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DrainReport {
    /// Websocket connections open when the drain began.
    pub connections: usize,
    /// Requests received and not yet answered when the drain began.
    pub in_flight: usize,
    /// Whether every connection finished within `drain_timeout` (else the rest were dropped).
    pub finished: bool,
}

impl std::fmt::Display for DrainReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} requests in flight and {} connections when the drain began; {}",
            self.in_flight,
            self.connections,
            if self.finished {
                "all answered and closed"
            } else {
                "the drain timed out and dropped the rest"
            }
        )
    }
}

/// What every connection task shares.
struct Shared {
    jobs: mpsc::Sender<Job>,
    metadata: Arc<Vec<u8>>,
    config: ServerConfig,
    /// One permit per websocket connection served.
    slots: Arc<Semaphore>,
    /// Requests received and not yet answered.
    in_flight: Arc<AtomicUsize>,
    /// Becomes true when a drain begins.
    draining: watch::Receiver<bool>,
}

/// Counts one request in flight for as long as it lives.
struct InFlight<'a>(&'a AtomicUsize);

impl<'a> InFlight<'a> {
    fn new(n: &'a AtomicUsize) -> Self {
        n.fetch_add(1, Ordering::SeqCst);
        InFlight(n)
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Resolves when `draining` turns true; never, if the handle that would set it is gone.
async fn drain_begins(draining: &mut watch::Receiver<bool>) {
    if draining.wait_for(|d| *d).await.is_err() {
        std::future::pending::<()>().await;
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

/// A running server; dropping it stops it as [`ServerHandle::shutdown`] does.
pub struct ServerHandle {
    pub local_addr: SocketAddr,
    shutdown: Option<oneshot::Sender<()>>,
    drain: watch::Sender<bool>,
    /// The connection permits and in-flight count, read when a drain begins.
    slots: Arc<Semaphore>,
    max_connections: usize,
    in_flight: Arc<AtomicUsize>,
    /// Ends with `Some(finished)` after a drain, `None` after a shutdown.
    thread: Option<std::thread::JoinHandle<Option<bool>>>,
}

impl ServerHandle {
    /// Stops at once: open connections are dropped, requests in flight are not answered.
    pub fn shutdown(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    /// Stops gracefully: no new connections; every request already received is answered; each connection
    /// then closes with 1001 (going away). Waits at most `drain_timeout` for them.
    pub fn drain(mut self) -> DrainReport {
        // Counted before the connections learn of the drain (idle ones close at once).
        let connections = self.max_connections - self.slots.available_permits();
        let in_flight = self.in_flight.load(Ordering::SeqCst);
        let _ = self.drain.send(true);
        let finished = self.thread.take().and_then(|t| t.join().ok().flatten());
        DrainReport {
            connections,
            in_flight,
            finished: finished.unwrap_or(false),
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
    let (drain_tx, draining) = watch::channel(false);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .build()?;
    // Semaphore permits are u32; more connections than that are not served anyway.
    let max_connections = config.max_connections.clamp(1, u32::MAX as usize);
    let slots = Arc::new(Semaphore::new(max_connections));
    let in_flight = Arc::new(AtomicUsize::new(0));
    let shared = Arc::new(Shared {
        jobs: tx,
        metadata,
        slots: slots.clone(),
        in_flight: in_flight.clone(),
        draining: draining.clone(),
        config,
    });
    let thread = std::thread::Builder::new()
        .name("bridgevla-serve".into())
        .spawn(move || {
            runtime.block_on(async move {
                let listener = TcpListener::from_std(std_listener).ok()?;
                let mut draining = draining;
                tokio::select! {
                    biased;
                    _ = stop_rx => return None,
                    _ = drain_begins(&mut draining) => {}
                    _ = accept_loop(listener, shared.clone()) => {}
                }
                // The accept loop (and with it the listener) is gone: new connections are refused.
                // Every connection task holds a permit until it ends, so holding them all means all ended.
                let all = shared.slots.acquire_many(max_connections as u32);
                let finished = tokio::time::timeout(shared.config.drain_timeout, all)
                    .await
                    .is_ok_and(|p| p.is_ok());
                Some(finished)
            })
        })?;
    Ok(ServerHandle {
        local_addr,
        shutdown: Some(stop_tx),
        drain: drain_tx,
        slots,
        max_connections,
        in_flight,
        thread: Some(thread),
    })
}

async fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    loop {
        let Ok((stream, _peer)) = listener.accept().await else {
            continue;
        };
        let shared = shared.clone();
        tokio::spawn(async move {
            let _ = handle_connection(stream, shared).await;
        });
    }
}

/// How long a client may take to send its request head, and then to finish the websocket handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Reads the HTTP request head without consuming it, so that a websocket upgrade still sees it whole.
async fn peek_head(stream: &TcpStream) -> std::io::Result<String> {
    let mut buf = vec![0u8; 8192];
    let deadline = Instant::now() + HANDSHAKE_TIMEOUT;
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

async fn handle_connection(mut stream: TcpStream, shared: Arc<Shared>) -> ConnResult {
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
    let config = &shared.config;
    let ws_config = WebSocketConfig::default()
        .max_message_size(Some(config.max_message_bytes))
        .max_frame_size(Some(config.max_message_bytes));
    // Taken before the handshake, held until this connection ends (a drain waits for all of them).
    let permit: Option<OwnedSemaphorePermit> = shared.slots.clone().try_acquire_owned().ok();
    // Bounded, so that a client that stalls in the handshake cannot hold a slot (or a drain) for ever.
    let handshake = tokio_tungstenite::accept_async_with_config(stream, Some(ws_config));
    let mut ws = tokio::time::timeout(HANDSHAKE_TIMEOUT, handshake)
        .await
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "websocket handshake"))??;
    if permit.is_none() && *shared.draining.borrow() {
        going_away(&mut ws).await;
        return Ok(());
    }
    if permit.is_none() {
        let message = format!(
            "server at capacity: {} connections are being served (max_connections); try again later",
            config.max_connections
        );
        close_with(&mut ws, message, CloseCode::Again, "Try again later").await;
        return Ok(());
    }
    ws.send(Message::Binary(shared.metadata.as_ref().clone().into()))
        .await?;
    let mut draining = shared.draining.clone();
    loop {
        let msg = if *draining.borrow() {
            // Draining: a request already received is still served; nothing more is waited for.
            match ws.next().now_or_never() {
                Some(Some(msg)) => msg,
                Some(None) => break,
                None => {
                    going_away(&mut ws).await;
                    break;
                }
            }
        } else {
            // Biased: a request that arrived with the drain is read (and served) before the drain is seen.
            tokio::select! {
                biased;
                msg = ws.next() => match msg {
                    Some(msg) => msg,
                    None => break,
                },
                _ = drain_begins(&mut draining) => continue,
            }
        };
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
        let _in_flight = InFlight::new(&shared.in_flight);
        // The reply needs only the poses and flags; the images go to the model thread without a copy.
        let for_reply = reply_context(&obs);
        let (done, result) = oneshot::channel();
        if shared.jobs.send(Job { obs, done }).await.is_err() {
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
    drop(permit);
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
    close_with(ws, message, CloseCode::Error, "Internal server error").await;
}

/// The close of a drain: 1001 (going away).
async fn going_away<S>(ws: &mut tokio_tungstenite::WebSocketStream<S>)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let close = CloseFrame {
        code: CloseCode::Away,
        reason: "server shutting down".into(),
    };
    let _ = ws.close(Some(close)).await;
}

/// `message` as a text frame, then a close frame with `code`.
async fn close_with<S>(
    ws: &mut tokio_tungstenite::WebSocketStream<S>,
    message: String,
    code: CloseCode,
    reason: &str,
) where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let _ = ws.send(Message::Text(message.into())).await;
    let close = CloseFrame {
        code,
        reason: reason.to_string().into(),
    };
    let _ = ws.close(Some(close)).await;
}

/// Connection errors end that connection only; they are dropped by the accept loop.
type ConnResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;
