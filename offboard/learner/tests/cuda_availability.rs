//! A CUDA build on a machine without the NVIDIA driver or a GPU: making an agent is refused
//! with [`learner::Error::Backend`], where burn's CUDA backend would panic at the first tensor.
//! Runs only in a `cuda` build: `cargo test -p learner --features cuda --test cuda_availability`.
#![cfg(feature = "cuda")]

use learner::backend::{Available, CudaTrain};
use learner::{Agent, Dims, Error, LearnerConfig};

#[test]
fn an_agent_on_cuda_is_made_where_the_driver_sees_a_gpu_and_refused_elsewhere() {
    let dims = Dims { observation: 4, action: 2 };
    let made = Agent::<CudaTrain>::new(LearnerConfig::mpo(), dims, 1);
    match CudaTrain::check_available() {
        Ok(()) => assert!(made.is_ok(), "the driver sees a GPU, and the agent failed: {:?}", made.err()),
        Err(why) => {
            let message = why.to_string();
            assert!(message.contains("CUDA") && message.contains("`cuda` feature"), "{message}");
            assert!(matches!(made, Err(Error::Backend(_))), "{:?}", made.err());
        }
    }
}
