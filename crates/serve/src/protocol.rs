//! The request and reply of one inference (SPEC §8–§9), parsed from and written to the wire's msgpack maps.
//!
//! Request keys: `observation/images/head` (uint8 H×W×3, required), `observation/images/left_wrist` and
//! `observation/images/right_wrist` (optional), `prompt` (UTF-8), optional `observation/eef_pose/left|right`
//! (7 floats: xyz + quaternion xyzw, world frame), optional `observation/gripper` (2 floats, 1 = closed; a
//! checkpoint trained with the proprioceptive state needs it and the poses), `return_wrist3d` (bool), and for real-time chunking
//! `prev_actions` (m×14 in the layout of `actions`, already re-expressed in the current end-effector frame;
//! row j is step t+j+1 like the reply's row j, so a remainder starts at the step after the observation) with
//! `delay` (steps that execute before the new chunk arrives: 0 ≤ delay ≤ m, those rows come back exactly)
//! and optional `inpaint` (`"hard"`, the default: only the delayed rows are pinned; `"soft"`: the rest of the
//! remainder is also pulled towards the previous actions with decaying weights). The gripper columns of
//! `prev_actions` may be the thresholded 0/1 of a previous reply or raw values in [0, 1].
//!
//! Reply: `actions` (k×14: eef6d left, eef6d right, gripper left/right thresholded at 0.5), `eef6d` (k×12),
//! `gripper` (k×2, raw), `eef_target/left|right` (k×7) when poses were sent, `wrist3d` (k×6) on request,
//! `server_timing: {infer_ms}`.

use bridgevla_actions::{Pose, execute_eef6d};
use bridgevla_model::policy::InpaintMask;
use rmpv::Value;
use thiserror::Error;

use crate::wire::{self, NdArray, WireError};

pub const KEY_HEAD: &str = "observation/images/head";
pub const KEY_LEFT_WRIST: &str = "observation/images/left_wrist";
pub const KEY_RIGHT_WRIST: &str = "observation/images/right_wrist";
pub const KEY_PROMPT: &str = "prompt";
pub const KEY_EEF_LEFT: &str = "observation/eef_pose/left";
pub const KEY_EEF_RIGHT: &str = "observation/eef_pose/right";
/// Gripper states `[left, right]` (1 = closed): needed, with the poses, by a checkpoint that takes the
/// proprioceptive state.
pub const KEY_GRIPPER: &str = "observation/gripper";
pub const KEY_PREV_ACTIONS: &str = "prev_actions";
pub const KEY_DELAY: &str = "delay";
pub const KEY_INPAINT: &str = "inpaint";

/// Largest accepted image side: a 4K frame, so that a garbage shape cannot ask for gigabytes.
pub const MAX_IMAGE_SIDE: usize = 4096;

/// Columns of `actions`, as the metadata frame names them.
pub const ACTION_COLUMNS: [&str; 14] = [
    "left_x",
    "left_y",
    "left_z",
    "left_roll",
    "left_pitch",
    "left_yaw",
    "right_x",
    "right_y",
    "right_z",
    "right_roll",
    "right_pitch",
    "right_yaw",
    "left_gripper",
    "right_gripper",
];

/// Why a request cannot be served; sent back as the text of the error frame.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RequestError {
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("{key}: expected uint8 H×W×3, got {dtype} with shape {shape:?}")]
    BadImage {
        key: String,
        dtype: String,
        shape: Vec<usize>,
    },
    #[error("{key}: image of {height}×{width} exceeds the {MAX_IMAGE_SIDE}-pixel limit")]
    ImageTooLarge {
        key: String,
        height: usize,
        width: usize,
    },
    #[error("{key}: not valid UTF-8")]
    NotUtf8 { key: String },
    #[error("{key}: {message}")]
    BadValue { key: String, message: String },
    #[error("request is a msgpack {0}, expected a map")]
    NotAMap(&'static str),
}

/// An RGB image as received: `height × width × 3` bytes, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageU8 {
    pub height: usize,
    pub width: usize,
    pub data: Vec<u8>,
}

/// One observation, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub head: ImageU8,
    pub left_wrist: Option<ImageU8>,
    pub right_wrist: Option<ImageU8>,
    pub prompt: String,
    /// Current end-effector poses `[left, right]` in the world frame, when the robot sent them.
    pub eef_pose: Option<[Pose; 2]>,
    /// Current gripper states `[left, right]` (1 = closed), when the robot sent them.
    pub gripper: Option<[f64; 2]>,
    pub return_wrist3d: bool,
    /// Unexecuted remainder of the previous chunk (m×14), for real-time chunking.
    pub prev_actions: Option<Vec<f32>>,
    pub delay: usize,
    /// How the remainder past `delay` is treated (`inpaint`, default hard).
    pub inpaint: InpaintMask,
}

fn image(req: &Value, key: &str) -> Result<Option<ImageU8>, RequestError> {
    let Some(v) = wire::get(req, key) else {
        return Ok(None);
    };
    if v.is_nil() {
        return Ok(None);
    }
    let a = NdArray::from_value(v, key)?;
    let ok = a.dtype == wire::DType::U8
        && a.shape.len() == 3
        && a.shape[2] == 3
        && a.shape[0] > 0
        && a.shape[1] > 0;
    if !ok {
        return Err(RequestError::BadImage {
            key: key.into(),
            dtype: a.dtype.numpy_str().into(),
            shape: a.shape,
        });
    }
    let (height, width) = (a.shape[0], a.shape[1]);
    if height > MAX_IMAGE_SIDE || width > MAX_IMAGE_SIDE {
        return Err(RequestError::ImageTooLarge {
            key: key.into(),
            height,
            width,
        });
    }
    Ok(Some(ImageU8 {
        height,
        width,
        data: a.data,
    }))
}

fn text(req: &Value, key: &str) -> Result<String, RequestError> {
    match wire::get(req, key) {
        None => Err(WireError::Missing(key.into()).into()),
        Some(Value::String(s)) => s
            .as_str()
            .map(str::to_string)
            .ok_or(RequestError::NotUtf8 { key: key.into() }),
        Some(Value::Binary(b)) => {
            String::from_utf8(b.clone()).map_err(|_| RequestError::NotUtf8 { key: key.into() })
        }
        // openpi clients sometimes send the prompt as a numpy string scalar / 0-d array of bytes.
        Some(other) => Err(WireError::Type {
            key: key.into(),
            expected: "a string".into(),
            got: wire::type_name(other).into(),
        }
        .into()),
    }
}

/// A list of floats, sent as a numpy array or a msgpack list; `expected` describes it for errors.
fn floats(v: &Value, key: &str, expected: &str) -> Result<Vec<f64>, RequestError> {
    if NdArray::is_array(v) {
        return Ok(NdArray::from_value(v, key)?.to_f64(key)?);
    }
    let Some(items) = v.as_array() else {
        return Err(WireError::Type {
            key: key.into(),
            expected: expected.into(),
            got: wire::type_name(v).into(),
        }
        .into());
    };
    Ok(items
        .iter()
        .map(|x| wire::scalar_f64(x, key))
        .collect::<Result<_, _>>()?)
}

/// The gripper states: two finite floats.
fn gripper(req: &Value) -> Result<Option<[f64; 2]>, RequestError> {
    let key = KEY_GRIPPER;
    let Some(v) = wire::get(req, key).filter(|v| !v.is_nil()) else {
        return Ok(None);
    };
    let values = floats(v, key, "2 floats")?;
    match values.as_slice() {
        [l, r] if l.is_finite() && r.is_finite() => Ok(Some([*l, *r])),
        _ => Err(RequestError::BadValue {
            key: key.into(),
            message: format!("{values:?}, expected 2 finite floats (left, right; 1 = closed)"),
        }),
    }
}

fn pose(req: &Value, key: &str) -> Result<Option<Pose>, RequestError> {
    let Some(v) = wire::get(req, key) else {
        return Ok(None);
    };
    let values = floats(v, key, "7 floats")?;
    // Replies are f32: a pose beyond f32's range (found by the fuzzer: z = −9e61 m) would come back as
    // infinite absolute targets, so it is refused here like any other non-finite value.
    if let Some(v) = values.iter().find(|v| !(**v as f32).is_finite()) {
        return Err(RequestError::BadValue {
            key: key.into(),
            message: format!("{v:e} is not a finite f32 (expected xyz + quaternion xyzw)"),
        });
    }
    Pose::from_xyz_quat(&values)
        .map(Some)
        .map_err(|e| RequestError::BadValue {
            key: key.into(),
            message: format!("{e} (expected xyz + quaternion xyzw)"),
        })
}

fn flag(req: &Value, key: &str) -> Result<bool, RequestError> {
    match wire::get(req, key) {
        None | Some(Value::Nil) => Ok(false),
        Some(Value::Boolean(b)) => Ok(*b),
        Some(v) => Ok(wire::scalar_f64(v, key)? != 0.0),
    }
}

impl Observation {
    /// Parses and validates one request map.
    pub fn from_request(req: &Value) -> Result<Observation, RequestError> {
        if !req.is_map() {
            return Err(RequestError::NotAMap(wire::type_name(req)));
        }
        let head = image(req, KEY_HEAD)?.ok_or_else(|| WireError::Missing(KEY_HEAD.into()))?;
        let eef_pose = match (pose(req, KEY_EEF_LEFT)?, pose(req, KEY_EEF_RIGHT)?) {
            (Some(l), Some(r)) => Some([l, r]),
            (None, None) => None,
            (Some(_), None) => return Err(WireError::Missing(KEY_EEF_RIGHT.into()).into()),
            (None, Some(_)) => return Err(WireError::Missing(KEY_EEF_LEFT.into()).into()),
        };
        let prev_actions = match wire::get(req, KEY_PREV_ACTIONS) {
            None | Some(Value::Nil) => None,
            Some(v) => {
                let a = NdArray::from_value(v, KEY_PREV_ACTIONS)?;
                if a.shape.len() != 2 || a.shape[1] != ACTION_COLUMNS.len() || a.shape[0] == 0 {
                    return Err(RequestError::BadValue {
                        key: KEY_PREV_ACTIONS.into(),
                        message: format!(
                            "shape {:?}, expected m×{} with m ≥ 1",
                            a.shape,
                            ACTION_COLUMNS.len()
                        ),
                    });
                }
                let values = a.to_f32(KEY_PREV_ACTIONS)?;
                if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                    return Err(RequestError::BadValue {
                        key: KEY_PREV_ACTIONS.into(),
                        message: format!(
                            "non-finite value at row {}, column {}",
                            i / ACTION_COLUMNS.len(),
                            i % ACTION_COLUMNS.len()
                        ),
                    });
                }
                Some(values)
            }
        };
        let delay = match wire::get(req, KEY_DELAY) {
            None | Some(Value::Nil) => 0,
            Some(v) => {
                let d = wire::scalar_f64(v, KEY_DELAY)?;
                if !(d >= 0.0 && d.fract() == 0.0 && d < 1e6) {
                    return Err(RequestError::BadValue {
                        key: KEY_DELAY.into(),
                        message: format!("{d} is not a step count"),
                    });
                }
                d as usize
            }
        };
        // A delay refers to rows of the remainder: without one, or past its end, the client is confused, and
        // silently serving a chunk that does not honour it would move the robot somewhere unexpected.
        let rows = prev_actions
            .as_ref()
            .map_or(0, |p| p.len() / ACTION_COLUMNS.len());
        if delay > rows {
            return Err(RequestError::BadValue {
                key: KEY_DELAY.into(),
                message: match prev_actions {
                    None => format!("{delay} steps without prev_actions"),
                    Some(_) => format!("{delay} steps, but prev_actions has only {rows} rows"),
                },
            });
        }
        let inpaint = match wire::get(req, KEY_INPAINT) {
            None | Some(Value::Nil) => InpaintMask::default(),
            Some(v) => {
                let name = wire::key_text(v).ok_or_else(|| WireError::Type {
                    key: KEY_INPAINT.into(),
                    expected: "a string".into(),
                    got: wire::type_name(v).into(),
                })?;
                InpaintMask::parse(&name).ok_or_else(|| RequestError::BadValue {
                    key: KEY_INPAINT.into(),
                    message: format!("{name:?}, expected \"hard\" or \"soft\""),
                })?
            }
        };
        Ok(Observation {
            head,
            left_wrist: image(req, KEY_LEFT_WRIST)?,
            right_wrist: image(req, KEY_RIGHT_WRIST)?,
            prompt: text(req, KEY_PROMPT)?,
            eef_pose,
            gripper: gripper(req)?,
            return_wrist3d: flag(req, "return_wrist3d")?,
            prev_actions,
            delay,
            inpaint,
        })
    }

    /// The request map a client sends for this observation (the inverse of [`Observation::from_request`]).
    pub fn to_request(&self) -> Value {
        let img = |i: &ImageU8| NdArray::from_u8(vec![i.height, i.width, 3], i.data.clone()).to_value();
        let mut m: Vec<(Value, Value)> = vec![
            (KEY_HEAD.into(), img(&self.head)),
            (KEY_PROMPT.into(), self.prompt.as_str().into()),
        ];
        if let Some(i) = &self.left_wrist {
            m.push((KEY_LEFT_WRIST.into(), img(i)));
        }
        if let Some(i) = &self.right_wrist {
            m.push((KEY_RIGHT_WRIST.into(), img(i)));
        }
        if let Some([l, r]) = &self.eef_pose {
            let p = |p: &Pose| NdArray::from_f32(vec![7], &p.to_xyz_quat().map(|v| v as f32)).to_value();
            m.push((KEY_EEF_LEFT.into(), p(l)));
            m.push((KEY_EEF_RIGHT.into(), p(r)));
        }
        if let Some(g) = &self.gripper {
            m.push((
                KEY_GRIPPER.into(),
                NdArray::from_f32(vec![2], &g.map(|v| v as f32)).to_value(),
            ));
        }
        if self.return_wrist3d {
            m.push(("return_wrist3d".into(), true.into()));
        }
        if let Some(prev) = &self.prev_actions {
            let rows = prev.len() / ACTION_COLUMNS.len();
            m.push((
                KEY_PREV_ACTIONS.into(),
                NdArray::from_f32(vec![rows, ACTION_COLUMNS.len()], prev).to_value(),
            ));
            m.push((KEY_DELAY.into(), Value::from(self.delay as u64)));
            if self.inpaint != InpaintMask::default() {
                m.push((KEY_INPAINT.into(), self.inpaint.name().into()));
            }
        }
        Value::Map(m)
    }
}

/// What a policy returns for one observation, unnormalized: relative `eef6d` (k×12), raw gripper (k×2),
/// and `wrist3d` (k×6) when it was asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyOutput {
    pub eef6d: Vec<f32>,
    pub gripper: Vec<f32>,
    pub wrist3d: Option<Vec<f32>>,
}

/// The reply map of one inference.
pub fn reply(obs: &Observation, out: &PolicyOutput, infer_ms: f64) -> Result<Value, RequestError> {
    let k = out.gripper.len() / 2;
    if out.eef6d.len() != k * 12 || out.gripper.len() != k * 2 || k == 0 {
        return Err(RequestError::BadValue {
            key: "policy output".into(),
            message: format!(
                "eef6d has {} values and gripper {}, expected k×12 and k×2",
                out.eef6d.len(),
                out.gripper.len()
            ),
        });
    }
    let mut actions = Vec::with_capacity(k * 14);
    for j in 0..k {
        actions.extend_from_slice(&out.eef6d[j * 12..j * 12 + 12]);
        actions.extend(
            out.gripper[j * 2..j * 2 + 2]
                .iter()
                .map(|&g| if g >= 0.5 { 1.0 } else { 0.0 }),
        );
    }
    let mut m: Vec<(Value, Value)> = vec![
        (
            "actions".into(),
            NdArray::from_f32(vec![k, 14], &actions).to_value(),
        ),
        (
            "eef6d".into(),
            NdArray::from_f32(vec![k, 12], &out.eef6d).to_value(),
        ),
        (
            "gripper".into(),
            NdArray::from_f32(vec![k, 2], &out.gripper).to_value(),
        ),
    ];
    if let Some([l, r]) = &obs.eef_pose {
        let chunk: Vec<f64> = out.eef6d.iter().map(|&v| v as f64).collect();
        let targets = execute_eef6d([l, r], &chunk).map_err(|e| RequestError::BadValue {
            key: "policy output".into(),
            message: e.to_string(),
        })?;
        for (side, name) in ["eef_target/left", "eef_target/right"].into_iter().enumerate() {
            let rows: Vec<f32> = targets
                .iter()
                .flat_map(|t| t[side].to_xyz_quat().map(|v| v as f32))
                .collect();
            m.push((name.into(), NdArray::from_f32(vec![k, 7], &rows).to_value()));
        }
    }
    if obs.return_wrist3d
        && let Some(w) = &out.wrist3d
    {
        m.push((
            "wrist3d".into(),
            NdArray::from_f32(vec![w.len() / 6, 6], w).to_value(),
        ));
    }
    m.push((
        "server_timing".into(),
        Value::Map(vec![("infer_ms".into(), Value::F64(infer_ms))]),
    ));
    Ok(Value::Map(m))
}
