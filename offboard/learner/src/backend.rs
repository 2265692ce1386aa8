//! The burn backends the learner runs on. [`Agent`](crate::agent::Agent) trains on any backend
//! with autodiff; actors always act on [`Cpu`].
//!
//! [`Train`] is the one an application trains on, picked by this crate's cargo features: the
//! flex CPU backend by default, burn's CUDA backend with `cuda`.

use burn::backend::Autodiff;

/// The CPU backend (flex: matrix products through the gemm crate, with threads and SIMD).
pub type Cpu = burn::backend::Flex;

/// Training on the CPU.
pub type CpuTrain = Autodiff<Cpu>;

/// Training on an NVIDIA GPU (CUDA is loaded when the first tensor is made).
#[cfg(feature = "cuda")]
pub type CudaTrain = Autodiff<burn::backend::Cuda>;

/// The backend training runs on in this build.
#[cfg(not(feature = "cuda"))]
pub type Train = CpuTrain;

/// The backend training runs on in this build.
#[cfg(feature = "cuda")]
pub type Train = CudaTrain;
