//! The burn backends the learner runs on. [`Agent`](crate::agent::Agent) trains on any
//! [`TrainBackend`]: a backend with autodiff and the networks' [`Activations`]; actors always
//! act on [`Cpu`].
//!
//! [`Train`] is the one an application trains on, picked by this crate's cargo features: the
//! flex CPU backend by default, burn's CUDA backend with `cuda`.

pub mod activation;

pub use activation::Activations;

use burn::backend::Autodiff;
use burn::tensor::backend::AutodiffBackend;

use crate::Error;

/// What the agent trains on: a backend with autodiff whose networks' activations are single
/// operations, on it and on its inner backend (where the target networks live), and that can
/// say whether it runs on this machine.
pub trait TrainBackend: AutodiffBackend<InnerBackend: Activations> + Activations + Available {}

impl<B> TrainBackend for B where B: AutodiffBackend<InnerBackend: Activations> + Activations + Available {}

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

/// Whether a backend can run on this machine, asked before anything makes a tensor on it
/// (burn's CUDA backend panics where the NVIDIA driver is missing).
pub trait Available: burn::tensor::backend::Backend {
    /// `Ok` where the backend can run here; otherwise what is missing.
    fn check_available() -> Result<(), Error> {
        Ok(())
    }
}

impl Available for Cpu {}

impl<B: Available, C: burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy> Available for Autodiff<B, C> {
    fn check_available() -> Result<(), Error> {
        B::check_available()
    }
}

#[cfg(feature = "cuda")]
impl Available for burn::backend::Cuda {
    /// The NVIDIA driver loads and sees at least one GPU.
    fn check_available() -> Result<(), Error> {
        use cudarc::driver::result;
        let unavailable = |why: String| {
            Error::Backend(format!(
                "training on CUDA needs {why}; build without the `cuda` feature to train on the CPU"
            ))
        };
        // SAFETY: only tries to open the driver's shared library, as cudarc does before its
        // first call.
        if !unsafe { cudarc::driver::sys::is_culib_present() } {
            return Err(unavailable("the NVIDIA driver (libcuda), which is not installed".into()));
        }
        result::init().map_err(|e| unavailable(format!("the NVIDIA driver, which failed to start ({e})")))?;
        let gpus =
            result::device::get_count().map_err(|e| unavailable(format!("a GPU, and the driver lists none ({e})")))?;
        if gpus < 1 {
            return Err(unavailable("a GPU, and the driver sees none".into()));
        }
        Ok(())
    }
}
