//! Data-parallel training across processes: a TCP rendezvous configured by the usual `RANK`, `WORLD_SIZE`,
//! `MASTER_ADDR`, `MASTER_PORT` variables, and an all-reduce (sum) of gradient buffers over it.
//!
//! On CPU the reduction itself runs over TCP: rank 0 receives every rank's buffer, adds them in rank order and
//! sends the sum back, so every rank gets bit-identical gradients whatever the arrival order. With NCCL on
//! GPUs (feature `nccl`, see [`crate::nccl`]) the same rendezvous carries NCCL's unique id and the reduction
//! runs device to device.
//!
//! Because the batch loss is Σ w·loss / B_global (SPEC §5), the sum of the ranks' gradients is the gradient
//! of the global batch: N processes with B/N samples each step exactly like one process with B.

use std::io::{self, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use candle_core::Tensor;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DistError {
    #[error("{var}: {message}")]
    Env { var: &'static str, message: String },
    #[error("rendezvous with {addr}: {source}")]
    Connect { addr: String, source: io::Error },
    #[error("all-reduce: {0}")]
    Io(#[from] io::Error),
    #[error("all-reduce: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("NCCL: {0}")]
    Nccl(String),
    #[error("all-reduce: rank {rank} sent {got} values, expected {expected}")]
    Length {
        rank: usize,
        expected: usize,
        got: usize,
    },
}

/// Where this process stands in the job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorldConfig {
    pub rank: usize,
    pub world_size: usize,
    /// This process's GPU on its node (`LOCAL_RANK`; default: the rank, as on a single node).
    pub local_rank: usize,
    pub master_addr: String,
    pub master_port: u16,
}

impl WorldConfig {
    /// A single process (no environment needed).
    pub fn single() -> Self {
        WorldConfig {
            rank: 0,
            world_size: 1,
            local_rank: 0,
            master_addr: "127.0.0.1".into(),
            master_port: 0,
        }
    }

    /// From `RANK`, `WORLD_SIZE`, `LOCAL_RANK`, `MASTER_ADDR`, `MASTER_PORT`; a single process when
    /// `WORLD_SIZE` is unset.
    pub fn from_env() -> Result<Self, DistError> {
        Self::from_vars(|var| std::env::var(var).ok())
    }

    /// As [`WorldConfig::from_env`], reading the variables through `get`.
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> Result<Self, DistError> {
        let Some(world) = get("WORLD_SIZE") else {
            return Ok(Self::single());
        };
        let parse = |var: &'static str, v: Option<String>| -> Result<usize, DistError> {
            let v = v.ok_or(DistError::Env {
                var,
                message: "not set (WORLD_SIZE is)".into(),
            })?;
            v.parse().map_err(|_| DistError::Env {
                var,
                message: format!("{v:?} is not a number"),
            })
        };
        let world_size = parse("WORLD_SIZE", Some(world))?;
        let rank = parse("RANK", get("RANK"))?;
        if world_size == 0 || rank >= world_size {
            return Err(DistError::Env {
                var: "RANK",
                message: format!("rank {rank} with world size {world_size}"),
            });
        }
        let master_port = parse("MASTER_PORT", get("MASTER_PORT").or(Some("29500".into())))?;
        let master_port = u16::try_from(master_port).map_err(|_| DistError::Env {
            var: "MASTER_PORT",
            message: format!("{master_port} is not a port"),
        })?;
        let local_rank = match get("LOCAL_RANK") {
            Some(v) => parse("LOCAL_RANK", Some(v))?,
            None => rank,
        };
        Ok(WorldConfig {
            rank,
            world_size,
            local_rank,
            master_addr: get("MASTER_ADDR").unwrap_or("127.0.0.1".into()),
            master_port,
        })
    }
}

/// The connections of one process: rank 0 holds one per other rank, the others one to rank 0.
pub struct Collective {
    rank: usize,
    world_size: usize,
    peers: Vec<TcpStream>,
    /// The device-to-device path, once [`Collective::use_nccl`] set it up.
    #[cfg(feature = "nccl")]
    nccl: Option<crate::nccl::NcclComm>,
}

fn write_f32s(s: &mut TcpStream, values: &[f32]) -> io::Result<()> {
    let mut buf = Vec::with_capacity(8 + values.len() * 4);
    buf.extend_from_slice(&(values.len() as u64).to_le_bytes());
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    s.write_all(&buf)
}

fn read_f32s(s: &mut TcpStream) -> io::Result<Vec<f32>> {
    let mut len = [0u8; 8];
    s.read_exact(&mut len)?;
    let n = u64::from_le_bytes(len) as usize;
    let mut bytes = vec![
        0u8;
        n.checked_mul(4)
            .ok_or_else(|| io::Error::other("length overflow"))?
    ];
    s.read_exact(&mut bytes)?;
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

impl Collective {
    /// Joins the job: rank 0 listens on `MASTER_PORT` and waits for everyone; the others connect, retrying
    /// until `timeout` (ranks start in any order).
    pub fn connect(world: &WorldConfig, timeout: Duration) -> Result<Self, DistError> {
        let addr = format!("{}:{}", world.master_addr, world.master_port);
        let mut peers = Vec::new();
        if world.world_size > 1 && world.rank == 0 {
            let listener = TcpListener::bind(&addr).map_err(|source| DistError::Connect {
                addr: addr.clone(),
                source,
            })?;
            let mut by_rank: Vec<Option<TcpStream>> = (0..world.world_size).map(|_| None).collect();
            for _ in 1..world.world_size {
                let (mut s, _) = listener.accept()?;
                s.set_nodelay(true)?;
                let mut r = [0u8; 8];
                s.read_exact(&mut r)?;
                let r = u64::from_le_bytes(r) as usize;
                if r == 0 || r >= world.world_size || by_rank[r].is_some() {
                    return Err(DistError::Io(io::Error::other(format!(
                        "unexpected rank {r} joined"
                    ))));
                }
                by_rank[r] = Some(s);
            }
            peers = by_rank.into_iter().flatten().collect();
        } else if world.world_size > 1 {
            let deadline = Instant::now() + timeout;
            let mut s = loop {
                match TcpStream::connect(&addr) {
                    Ok(s) => break s,
                    Err(e) if Instant::now() >= deadline => {
                        return Err(DistError::Connect { addr, source: e });
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(20)),
                }
            };
            s.set_nodelay(true)?;
            s.write_all(&(world.rank as u64).to_le_bytes())?;
            peers.push(s);
        }
        Ok(Collective {
            rank: world.rank,
            world_size: world.world_size,
            peers,
            #[cfg(feature = "nccl")]
            nccl: None,
        })
    }

    pub fn rank(&self) -> usize {
        self.rank
    }

    pub fn world_size(&self) -> usize {
        self.world_size
    }

    /// From now on, reduces tensors on `device` over NCCL (rank 0's unique id travels over this rendezvous).
    #[cfg(feature = "nccl")]
    pub fn use_nccl(&mut self, device: &candle_core::Device) -> Result<(), DistError> {
        if self.world_size > 1 {
            self.nccl = Some(crate::nccl::NcclComm::connect(self, device)?);
        }
        Ok(())
    }

    /// The sum of a 1-D f32 tensor over all ranks: device to device over NCCL where set up, else through
    /// the host with [`Collective::all_reduce_sum`].
    pub fn all_reduce_tensor(&mut self, t: &Tensor) -> Result<Tensor, DistError> {
        if self.world_size == 1 {
            return Ok(t.clone());
        }
        #[cfg(feature = "nccl")]
        if let Some(nccl) = &self.nccl {
            return nccl.all_reduce_sum(t);
        }
        let mut values = t.to_vec1::<f32>()?;
        self.all_reduce_sum(&mut values)?;
        Ok(Tensor::from_vec(values, t.dims(), t.device())?)
    }

    /// Sends rank 0's `bytes` to every rank (replacing theirs).
    pub fn broadcast_bytes(&mut self, bytes: &mut Vec<u8>) -> Result<(), DistError> {
        if self.rank == 0 {
            for peer in &mut self.peers {
                peer.write_all(&(bytes.len() as u64).to_le_bytes())?;
                peer.write_all(bytes)?;
            }
        } else if let Some(peer) = self.peers.first_mut() {
            let mut len = [0u8; 8];
            peer.read_exact(&mut len)?;
            let n = u64::from_le_bytes(len);
            if n > 1 << 20 {
                return Err(DistError::Io(io::Error::other(format!(
                    "broadcast of {n} bytes: not a bridgevla rank 0"
                ))));
            }
            bytes.resize(n as usize, 0);
            peer.read_exact(bytes)?;
        }
        Ok(())
    }

    /// Replaces `values` by the sum over all ranks, bit-identical on every rank.
    pub fn all_reduce_sum(&mut self, values: &mut [f32]) -> Result<(), DistError> {
        if self.world_size == 1 {
            return Ok(());
        }
        if self.rank == 0 {
            // Add in rank order (0, 1, 2, ...) so the result does not depend on who arrived first.
            let mut sum: Vec<f64> = values.iter().map(|&v| v as f64).collect();
            for (i, peer) in self.peers.iter_mut().enumerate() {
                let got = read_f32s(peer)?;
                if got.len() != values.len() {
                    return Err(DistError::Length {
                        rank: i + 1,
                        expected: values.len(),
                        got: got.len(),
                    });
                }
                sum.iter_mut().zip(&got).for_each(|(s, g)| *s += *g as f64);
            }
            values.iter_mut().zip(&sum).for_each(|(v, s)| *v = *s as f32);
            for peer in &mut self.peers {
                write_f32s(peer, values)?;
            }
        } else {
            let peer = &mut self.peers[0];
            write_f32s(peer, values)?;
            let got = read_f32s(peer)?;
            if got.len() != values.len() {
                return Err(DistError::Length {
                    rank: 0,
                    expected: values.len(),
                    got: got.len(),
                });
            }
            values.copy_from_slice(&got);
        }
        Ok(())
    }
}
