//! Gradient all-reduce over NCCL for data-parallel training on GPUs (feature `nccl`).
//!
//! One process per GPU, started with the usual `RANK`/`WORLD_SIZE`/`MASTER_ADDR`/`MASTER_PORT`. Rank 0
//! makes NCCL's unique id and the TCP rendezvous of [`Collective`] carries its 128 bytes to the other
//! ranks, on this node or others; NCCL then sums device buffers directly (NVLink, PCIe or the network).

use std::ffi::c_char;

use candle_core::cuda_backend::cudarc::nccl::safe::{Comm, Id, ReduceOp};
use candle_core::cuda_backend::{CudaDevice, CudaStorage};
use candle_core::op::BackpropOp;
use candle_core::{DType, Device, Storage, Tensor};

use crate::distributed::{Collective, DistError};

fn nccl_err(what: &str, e: impl std::fmt::Debug) -> DistError {
    DistError::Nccl(format!("{what}: {e:?}"))
}

/// An NCCL communicator on this process's GPU.
pub struct NcclComm {
    comm: Comm,
    device: CudaDevice,
}

impl NcclComm {
    /// Joins the NCCL clique of the job `collective` belongs to, on `device`'s stream.
    pub fn connect(collective: &mut Collective, device: &Device) -> Result<Self, DistError> {
        let Device::Cuda(cuda) = device else {
            return Err(DistError::Nccl(format!(
                "NCCL reduces GPU buffers; this process runs on {device:?}"
            )));
        };
        let mut bytes = Vec::new();
        if collective.rank() == 0 {
            let id = Id::new().map_err(|e| nccl_err("ncclGetUniqueId", e))?;
            bytes = id.internal().iter().map(|c| *c as u8).collect();
        }
        collective.broadcast_bytes(&mut bytes)?;
        let internal: [c_char; 128] = bytes
            .iter()
            .map(|b| *b as c_char)
            .collect::<Vec<_>>()
            .try_into()
            .map_err(|v: Vec<c_char>| {
                DistError::Nccl(format!("unique id of {} bytes, expected 128", v.len()))
            })?;
        let comm = Comm::from_rank(
            cuda.cuda_stream(),
            collective.rank(),
            collective.world_size(),
            Id::uninit(internal),
        )
        .map_err(|e| nccl_err("ncclCommInitRank", e))?;
        Ok(NcclComm {
            comm,
            device: cuda.clone(),
        })
    }

    /// The sum of `t` (f32, on this GPU) over all ranks, as a new tensor of `t`'s shape.
    pub fn all_reduce_sum(&self, t: &Tensor) -> Result<Tensor, DistError> {
        let t = t.to_dtype(DType::F32)?.contiguous()?;
        let n = t.elem_count();
        let mut out = self.device.alloc_zeros::<f32>(n)?;
        {
            let (storage, layout) = t.storage_and_layout();
            let Storage::Cuda(src) = &*storage else {
                return Err(DistError::Nccl(format!(
                    "all-reduce of a tensor on {:?}, not this GPU",
                    t.device()
                )));
            };
            let src = src.as_cuda_slice::<f32>()?;
            let src = src.slice(layout.start_offset()..layout.start_offset() + n);
            self.comm
                .all_reduce(&src, &mut out, &ReduceOp::Sum)
                .map_err(|e| nccl_err("ncclAllReduce", e))?;
        }
        let storage = Storage::Cuda(CudaStorage::wrap_cuda_slice(out, self.device.clone()));
        Ok(Tensor::from_storage(
            storage,
            t.shape().clone(),
            BackpropOp::none(),
            false,
        ))
    }
}
