//! A blocking client for the policy server (and for any openpi server), for robot control loops, the
//! `bridgevla client` replay command and tests.
//!
//! ```no_run
//! use bridgevla_serve::{ImageU8, Observation, PolicyClient};
//! let mut client = PolicyClient::connect("ws://127.0.0.1:8000")?;
//! let obs = Observation {
//!     head: ImageU8 { height: 224, width: 224, data: vec![0; 224 * 224 * 3] },
//!     left_wrist: None, right_wrist: None, prompt: "open the drawer".into(),
//!     eef_pose: None, gripper: None, return_wrist3d: false, prev_actions: None, delay: 0,
//!     inpaint: Default::default(),
//! };
//! let reply = client.infer(&obs)?;
//! println!("{} steps, {:.1} ms", reply.horizon, reply.infer_ms);
//! # Ok::<(), bridgevla_serve::ClientError>(())
//! ```

use std::net::TcpStream;

use rmpv::Value;
use thiserror::Error;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

use crate::protocol::Observation;
use crate::wire::{self, NdArray, WireError};

#[derive(Debug, Error)]
pub enum ClientError {
    #[error("websocket: {0}")]
    Socket(#[from] tungstenite::Error),
    #[error("server sent an error: {0}")]
    Server(String),
    #[error("malformed reply: {0}")]
    Reply(#[from] WireError),
    #[error("server closed the connection")]
    Closed,
}

/// One reply, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    pub horizon: usize,
    /// k×14.
    pub actions: Vec<f32>,
    /// k×12.
    pub eef6d: Vec<f32>,
    /// k×2, raw.
    pub gripper: Vec<f32>,
    /// k×6, when asked for.
    pub wrist3d: Option<Vec<f32>>,
    /// `[left, right]`, k×7 each, when poses were sent.
    pub eef_target: Option<[Vec<f32>; 2]>,
    pub infer_ms: f64,
}

/// An array's shape and values.
type Shaped = (Vec<usize>, Vec<f32>);

impl Reply {
    pub fn from_value(v: &Value) -> Result<Reply, WireError> {
        let array = |key: &str| -> Result<Option<Shaped>, WireError> {
            wire::get(v, key)
                .map(|a| NdArray::from_value(a, key).and_then(|a| Ok((a.shape.clone(), a.to_f32(key)?))))
                .transpose()
        };
        let required = |key: &str| array(key)?.ok_or_else(|| WireError::Missing(key.into()));
        let (shape, actions) = required("actions")?;
        let timing =
            wire::get(v, "server_timing").ok_or_else(|| WireError::Missing("server_timing".into()))?;
        let infer_ms = wire::scalar_f64(
            wire::get(timing, "infer_ms")
                .ok_or_else(|| WireError::Missing("server_timing.infer_ms".into()))?,
            "server_timing.infer_ms",
        )?;
        let eef_target = match (array("eef_target/left")?, array("eef_target/right")?) {
            (Some((_, l)), Some((_, r))) => Some([l, r]),
            _ => None,
        };
        Ok(Reply {
            horizon: shape.first().copied().unwrap_or(0),
            actions,
            eef6d: required("eef6d")?.1,
            gripper: required("gripper")?.1,
            wrist3d: array("wrist3d")?.map(|(_, w)| w),
            eef_target,
            infer_ms,
        })
    }
}

pub struct PolicyClient {
    socket: WebSocket<MaybeTlsStream<TcpStream>>,
    metadata: Value,
}

impl PolicyClient {
    /// Connects and reads the metadata frame.
    pub fn connect(url: &str) -> Result<Self, ClientError> {
        let (mut socket, _response) = tungstenite::connect(url)?;
        if let MaybeTlsStream::Plain(s) = socket.get_mut() {
            // Small frames in a request/reply loop: don't let Nagle hold them back.
            let _ = s.set_nodelay(true);
        }
        let metadata = match Self::read(&mut socket)? {
            Message::Binary(b) => wire::decode(&b)?,
            other => {
                return Err(ClientError::Server(format!(
                    "expected a metadata frame, got {other:?}"
                )));
            }
        };
        Ok(PolicyClient { socket, metadata })
    }

    pub fn metadata(&self) -> &Value {
        &self.metadata
    }

    fn read(socket: &mut WebSocket<MaybeTlsStream<TcpStream>>) -> Result<Message, ClientError> {
        loop {
            match socket.read()? {
                Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => continue,
                Message::Text(t) => return Err(ClientError::Server(t.to_string())),
                Message::Close(_) => return Err(ClientError::Closed),
                m => return Ok(m),
            }
        }
    }

    /// Sends any request map and returns the raw reply map.
    pub fn infer_value(&mut self, request: &Value) -> Result<Value, ClientError> {
        self.send_bytes(wire::encode(request)?)
    }

    /// Sends raw bytes as one binary frame (tests use it for garbage) and returns the decoded reply.
    pub fn send_bytes(&mut self, bytes: Vec<u8>) -> Result<Value, ClientError> {
        self.socket.send(Message::Binary(bytes.into()))?;
        match Self::read(&mut self.socket)? {
            Message::Binary(b) => Ok(wire::decode(&b)?),
            other => Err(ClientError::Server(format!("unexpected frame {other:?}"))),
        }
    }

    pub fn infer(&mut self, obs: &Observation) -> Result<Reply, ClientError> {
        Ok(Reply::from_value(&self.infer_value(&obs.to_request())?)?)
    }

    pub fn close(mut self) {
        let _ = self.socket.close(None);
        let _ = self.socket.flush();
    }
}
