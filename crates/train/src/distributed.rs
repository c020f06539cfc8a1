//! Data-parallel training across processes: a TCP rendezvous configured by the usual `RANK`, `WORLD_SIZE`,
//! `MASTER_ADDR`, `MASTER_PORT` variables, an all-reduce (sum) of gradient buffers over it, and the gathers
//! that sharded optimizer state needs (each rank's updated weights to every rank, each rank's moments to
//! rank 0 for the checkpoint).
//!
//! On CPU the reduction itself runs over TCP: rank 0 receives every rank's buffer, adds them in rank order and
//! sends the sum back, so every rank gets bit-identical gradients whatever the arrival order. A gather works
//! the same way, rank 0 putting the buffers end to end in rank order. With NCCL on
//! GPUs (feature `nccl`, see [`crate::nccl`]) the same rendezvous carries NCCL's unique id and the reduction
//! runs device to device.
//!
//! Because the batch loss is Σ w·loss / B_global (SPEC §5), the sum of the ranks' gradients is the gradient
//! of the global batch: N processes with B/N samples each step exactly like one process with B.
//!
//! A rank that dies or hangs never leaves the others waiting forever: every read and write on the TCP
//! connections gives up after `BRIDGEVLA_DIST_TIMEOUT` seconds (default 1800, [`DEFAULT_TIMEOUT`]), a closed
//! connection fails at once, and the error names the rank on the other end. When rank 0's reduction fails
//! on rank r it tells the remaining ranks, so that each of them names r too. (NCCL's own reductions are not
//! covered: NCCL has its own watchdog.)

use std::io::{self, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use candle_core::Tensor;
use thiserror::Error;

/// Seconds a rank waits on another (for its share of an all-reduce, its reply, the rendezvous) before it
/// gives up with an error naming that rank.
pub const TIMEOUT_ENV: &str = "BRIDGEVLA_DIST_TIMEOUT";
/// 30 minutes, as `torch.distributed`: the other ranks wait in the next all-reduce while rank 0 writes a
/// checkpoint, which takes minutes for the large presets.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(1800);

/// The length rank 0 sends in place of a sum when the reduction failed: the next 8 bytes name the rank it
/// failed on, so that every rank reports the culprit rather than "rank 0 went away".
const ABORT: u64 = u64::MAX;

#[derive(Debug, Error)]
pub enum DistError {
    #[error("{var}: {message}")]
    Env { var: &'static str, message: String },
    #[error("rendezvous with {addr}: {source}")]
    Connect { addr: String, source: io::Error },
    #[error("rendezvous on {addr}: rank(s) {missing:?} did not join within {secs} s ({TIMEOUT_ENV})")]
    Missing {
        addr: String,
        missing: Vec<usize>,
        secs: f64,
    },
    #[error("{op}: rank {rank} did not answer within {secs} s ({TIMEOUT_ENV}); it hung or died")]
    PeerTimeout {
        op: &'static str,
        rank: usize,
        secs: f64,
    },
    // The I/O error is the `source`, which `{:#}` prints after the message: not repeated in it.
    #[error("{op}: rank {rank} closed the connection (it exited or crashed)")]
    PeerGone {
        op: &'static str,
        rank: usize,
        source: io::Error,
    },
    #[error("{op}: I/O with rank {rank} failed")]
    PeerIo {
        op: &'static str,
        rank: usize,
        source: io::Error,
    },
    #[error("{op}: rank {rank} failed (rank 0 gave up on it)")]
    PeerFailed { op: &'static str, rank: usize },
    #[error("all-reduce: {0}")]
    Io(#[from] io::Error),
    #[error("all-reduce: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("NCCL: {0}")]
    Nccl(String),
    #[error("{op}: rank {rank} holds {got} values, but the shares over {} ranks are {shares:?}", shares.len())]
    Share {
        op: &'static str,
        rank: usize,
        got: usize,
        shares: Vec<usize>,
    },
    #[error("{op}: rank {rank} sent {got} values, expected {expected}")]
    Length {
        op: &'static str,
        rank: usize,
        expected: usize,
        got: usize,
    },
}

impl DistError {
    /// Names `rank` in an I/O failure of `op` with it: a timeout, a closed connection, or another error.
    fn peer(op: &'static str, rank: usize, timeout: Duration, source: io::Error) -> Self {
        use io::ErrorKind::*;
        match source.kind() {
            WouldBlock | TimedOut => DistError::PeerTimeout {
                op,
                rank,
                secs: timeout.as_secs_f64(),
            },
            UnexpectedEof | ConnectionReset | ConnectionAborted | BrokenPipe => {
                DistError::PeerGone { op, rank, source }
            }
            _ => DistError::PeerIo { op, rank, source },
        }
    }

    /// The rank this error is about, when it is about one.
    pub fn rank(&self) -> Option<usize> {
        match self {
            DistError::PeerTimeout { rank, .. }
            | DistError::PeerGone { rank, .. }
            | DistError::PeerIo { rank, .. }
            | DistError::PeerFailed { rank, .. }
            | DistError::Length { rank, .. } => Some(*rank),
            _ => None,
        }
    }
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
    /// How long a rank waits on another before failing with an error naming it (`BRIDGEVLA_DIST_TIMEOUT`,
    /// seconds; default [`DEFAULT_TIMEOUT`]).
    pub timeout: Duration,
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
            timeout: DEFAULT_TIMEOUT,
        }
    }

    /// From `RANK`, `WORLD_SIZE`, `LOCAL_RANK`, `MASTER_ADDR`, `MASTER_PORT` and `BRIDGEVLA_DIST_TIMEOUT`;
    /// a single process when `WORLD_SIZE` is unset.
    pub fn from_env() -> Result<Self, DistError> {
        Self::from_vars(|var| std::env::var(var).ok())
    }

    /// As [`WorldConfig::from_env`], reading the variables through `get`.
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> Result<Self, DistError> {
        let timeout = match get(TIMEOUT_ENV) {
            None => DEFAULT_TIMEOUT,
            Some(v) => match v.parse::<f64>() {
                Ok(secs) if secs.is_finite() && secs > 0.0 => Duration::from_secs_f64(secs),
                _ => {
                    return Err(DistError::Env {
                        var: TIMEOUT_ENV,
                        message: format!("{v:?} is not a positive number of seconds"),
                    });
                }
            },
        };
        let Some(world) = get("WORLD_SIZE") else {
            return Ok(WorldConfig {
                timeout,
                ..Self::single()
            });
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
            timeout,
        })
    }
}

/// The connections of one process: rank 0 holds one per other rank, the others one to rank 0. Every read
/// and write on them gives up after the world's timeout, naming the rank on the other end.
pub struct Collective {
    rank: usize,
    world_size: usize,
    peers: Vec<TcpStream>,
    timeout: Duration,
    /// The device-to-device path, once [`Collective::use_nccl`] set it up.
    #[cfg(feature = "nccl")]
    nccl: Option<crate::nccl::NcclComm>,
}

/// What a rank receives: values (a rank's share, or rank 0's result), or word from rank 0 that the
/// operation failed on a rank.
enum Reply {
    Values(Vec<f32>),
    Abort(usize),
}

fn write_f32s(s: &mut TcpStream, values: &[f32]) -> io::Result<()> {
    let mut buf = Vec::with_capacity(8 + values.len() * 4);
    buf.extend_from_slice(&(values.len() as u64).to_le_bytes());
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    s.write_all(&buf)
}

fn read_u64(s: &mut TcpStream) -> io::Result<u64> {
    let mut b = [0u8; 8];
    s.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

/// A frame of `expected` values from `rank` (or rank 0's abort word) in operation `op`; any other length is
/// an error before anything is allocated.
fn read_frame(
    s: &mut TcpStream,
    op: &'static str,
    rank: usize,
    expected: usize,
    timeout: Duration,
) -> Result<Reply, DistError> {
    let io_err = |e| DistError::peer(op, rank, timeout, e);
    let n = read_u64(s).map_err(io_err)?;
    if n == ABORT {
        let culprit = read_u64(s).map_err(io_err)?;
        return Ok(Reply::Abort(culprit as usize));
    }
    if n != expected as u64 {
        return Err(DistError::Length {
            op,
            rank,
            expected,
            got: n as usize,
        });
    }
    let mut bytes = vec![0u8; expected * 4];
    s.read_exact(&mut bytes).map_err(io_err)?;
    Ok(Reply::Values(
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    ))
}

fn with_timeouts(s: TcpStream, timeout: Duration) -> io::Result<TcpStream> {
    s.set_nonblocking(false)?;
    s.set_nodelay(true)?;
    s.set_read_timeout(Some(timeout))?;
    s.set_write_timeout(Some(timeout))?;
    Ok(s)
}

impl Collective {
    /// Joins the job: rank 0 listens on `MASTER_PORT` and waits for everyone; the others connect, retrying
    /// (ranks start in any order). Either gives up after `timeout`; later operations wait at most the
    /// world's `timeout` on any rank.
    pub fn connect(world: &WorldConfig, timeout: Duration) -> Result<Self, DistError> {
        let addr = format!("{}:{}", world.master_addr, world.master_port);
        let deadline = Instant::now() + timeout;
        let mut peers = Vec::new();
        if world.world_size > 1 && world.rank == 0 {
            let listener = TcpListener::bind(&addr).map_err(|source| DistError::Connect {
                addr: addr.clone(),
                source,
            })?;
            // Polled, so that a rank that never starts ends the wait at the deadline.
            listener.set_nonblocking(true)?;
            let mut by_rank: Vec<Option<TcpStream>> = (0..world.world_size).map(|_| None).collect();
            let mut joined = 1;
            while joined < world.world_size {
                let mut s = match listener.accept() {
                    Ok((s, _)) => with_timeouts(s, world.timeout)?,
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        if Instant::now() >= deadline {
                            return Err(DistError::Missing {
                                addr,
                                missing: (1..world.world_size).filter(|r| by_rank[*r].is_none()).collect(),
                                secs: timeout.as_secs_f64(),
                            });
                        }
                        std::thread::sleep(Duration::from_millis(20));
                        continue;
                    }
                    Err(e) => return Err(DistError::Io(e)),
                };
                let r = read_u64(&mut s)? as usize;
                if r == 0 || r >= world.world_size || by_rank[r].is_some() {
                    return Err(DistError::Io(io::Error::other(format!(
                        "unexpected rank {r} joined"
                    ))));
                }
                by_rank[r] = Some(s);
                joined += 1;
            }
            peers = by_rank.into_iter().flatten().collect();
        } else if world.world_size > 1 {
            let s = loop {
                match TcpStream::connect(&addr) {
                    Ok(s) => break s,
                    Err(e) if Instant::now() >= deadline => {
                        return Err(DistError::Connect { addr, source: e });
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(20)),
                }
            };
            let mut s = with_timeouts(s, world.timeout)?;
            s.write_all(&(world.rank as u64).to_le_bytes())
                .map_err(|e| DistError::peer("rendezvous", 0, world.timeout, e))?;
            peers.push(s);
        }
        Ok(Collective {
            rank: world.rank,
            world_size: world.world_size,
            peers,
            timeout: world.timeout,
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
        let timeout = self.timeout;
        if self.rank == 0 {
            for (i, peer) in self.peers.iter_mut().enumerate() {
                let mut frame = (bytes.len() as u64).to_le_bytes().to_vec();
                frame.extend_from_slice(bytes);
                peer.write_all(&frame)
                    .map_err(|e| DistError::peer("broadcast", i + 1, timeout, e))?;
            }
        } else if let Some(peer) = self.peers.first_mut() {
            let io_err = |e| DistError::peer("broadcast", 0, timeout, e);
            let n = read_u64(peer).map_err(io_err)?;
            if n > 1 << 20 {
                return Err(DistError::Io(io::Error::other(format!(
                    "broadcast of {n} bytes: not a bridgevla rank 0"
                ))));
            }
            bytes.resize(n as usize, 0);
            peer.read_exact(bytes).map_err(io_err)?;
        }
        Ok(())
    }

    /// Replaces `values` by the sum over all ranks, bit-identical on every rank. A rank that closes its
    /// connection or stays silent past the timeout fails the call on every rank with an error naming it.
    pub fn all_reduce_sum(&mut self, values: &mut [f32]) -> Result<(), DistError> {
        const OP: &str = "all-reduce";
        if self.world_size == 1 {
            return Ok(());
        }
        if self.rank == 0 {
            self.at_root(|c| {
                // Add in rank order (0, 1, 2, ...) so the result does not depend on who arrived first.
                let mut sum: Vec<f64> = values.iter().map(|&v| v as f64).collect();
                for r in 1..c.world_size {
                    let got = c.receive(OP, r, values.len())?;
                    sum.iter_mut().zip(&got).for_each(|(s, g)| *s += *g as f64);
                }
                values.iter_mut().zip(&sum).for_each(|(v, s)| *v = *s as f32);
                c.send_to_all(OP, values)
            })
        } else {
            self.send_to_root(OP, values)?;
            let got = self.receive(OP, 0, values.len())?;
            values.copy_from_slice(&got);
            Ok(())
        }
    }

    /// Rank 0 gets every rank's `values` end to end in rank order (`lens[r]`: rank r's length, which every
    /// rank knows); the other ranks get None. Errors as [`Collective::all_reduce_sum`].
    pub fn gather(&mut self, values: &[f32], lens: &[usize]) -> Result<Option<Vec<f32>>, DistError> {
        self.check_lens("gather", values, lens)?;
        if self.world_size == 1 {
            return Ok(Some(values.to_vec()));
        }
        if self.rank == 0 {
            self.at_root(|c| c.gather_at_root("gather", values, lens))
                .map(Some)
        } else {
            self.send_to_root("gather", values)?;
            Ok(None)
        }
    }

    /// Every rank gets every rank's `values` end to end in rank order, bit for bit (`lens` as in
    /// [`Collective::gather`]).
    pub fn all_gather(&mut self, values: &[f32], lens: &[usize]) -> Result<Vec<f32>, DistError> {
        const OP: &str = "all-gather";
        self.check_lens(OP, values, lens)?;
        if self.world_size == 1 {
            return Ok(values.to_vec());
        }
        if self.rank == 0 {
            self.at_root(|c| {
                let all = c.gather_at_root(OP, values, lens)?;
                c.send_to_all(OP, &all)?;
                Ok(all)
            })
        } else {
            self.send_to_root(OP, values)?;
            self.receive(OP, 0, lens.iter().sum())
        }
    }

    fn check_lens(&self, op: &'static str, values: &[f32], lens: &[usize]) -> Result<(), DistError> {
        if lens.len() != self.world_size || lens[self.rank] != values.len() {
            return Err(DistError::Share {
                op,
                rank: self.rank,
                got: values.len(),
                shares: lens.to_vec(),
            });
        }
        Ok(())
    }

    /// Rank 0's part of a gather: its own values, then every other rank's, in rank order.
    fn gather_at_root(
        &mut self,
        op: &'static str,
        values: &[f32],
        lens: &[usize],
    ) -> Result<Vec<f32>, DistError> {
        let mut all = Vec::with_capacity(lens.iter().sum());
        all.extend_from_slice(values);
        for (r, &n) in lens.iter().enumerate().skip(1) {
            all.extend(self.receive(op, r, n)?);
        }
        Ok(all)
    }

    /// Runs rank 0's part of an operation; when it fails on a rank, tells the others whom it failed on
    /// (best effort: some may be gone too), so that each of them names that rank.
    fn at_root<T>(&mut self, part: impl FnOnce(&mut Self) -> Result<T, DistError>) -> Result<T, DistError> {
        let result = part(self);
        if let Err(e) = &result
            && let Some(culprit) = e.rank()
        {
            let mut frame = ABORT.to_le_bytes().to_vec();
            frame.extend_from_slice(&(culprit as u64).to_le_bytes());
            for (i, peer) in self.peers.iter_mut().enumerate() {
                if i + 1 != culprit {
                    let _ = peer.write_all(&frame);
                }
            }
        }
        result
    }

    /// The connection to `rank` (on rank 0: to rank ≥ 1; elsewhere: to rank 0, the only one).
    fn peer(&mut self, rank: usize) -> &mut TcpStream {
        let i = if self.rank == 0 { rank - 1 } else { 0 };
        &mut self.peers[i]
    }

    /// `n` values from `rank` (rank 0's abort word fails with the rank it names).
    fn receive(&mut self, op: &'static str, rank: usize, n: usize) -> Result<Vec<f32>, DistError> {
        let timeout = self.timeout;
        let from_root = self.rank != 0;
        match read_frame(self.peer(rank), op, rank, n, timeout)? {
            Reply::Values(v) => Ok(v),
            Reply::Abort(culprit) if from_root => Err(DistError::PeerFailed { op, rank: culprit }),
            Reply::Abort(_) => Err(DistError::PeerIo {
                op,
                rank,
                source: io::Error::other("sent rank 0's abort word: not a bridgevla rank"),
            }),
        }
    }

    fn send_to_root(&mut self, op: &'static str, values: &[f32]) -> Result<(), DistError> {
        let timeout = self.timeout;
        write_f32s(self.peer(0), values).map_err(|e| DistError::peer(op, 0, timeout, e))
    }

    fn send_to_all(&mut self, op: &'static str, values: &[f32]) -> Result<(), DistError> {
        let timeout = self.timeout;
        for (i, peer) in self.peers.iter_mut().enumerate() {
            write_f32s(peer, values).map_err(|e| DistError::peer(op, i + 1, timeout, e))?;
        }
        Ok(())
    }
}
