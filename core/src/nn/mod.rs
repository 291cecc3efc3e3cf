//! A small MLP on nalgebra (f32) for twin critics and policies, with the optimiser and
//! parameter-vector arithmetic that training and broadcasting need.
//!
//! - [`MlpSpec`]: `Linear -> [LayerNorm] -> ReLU` per hidden layer, then a final `Linear`;
//!   multi-head nets are a final layer of `heads * head_dim` outputs, head-major.
//! - [`Mlp`]: all parameters in one flat `Vec<f32>`; batched [`forward`](Mlp::forward) and
//!   [`backward`](Mlp::backward) (with input gradients) through a reusable [`Workspace`].
//!   First layers skip zero inputs when most of a batch is zero (one-hot observations).
//! - [`Adam`], [`sgd_step`], [`soft_update`], [`clip_grad_norm`]: in place on flat slices.
//! - [`ParamVector`]: a versioned copy of a net's parameters, as broadcast to actors.
//! - [`softmax_in_place`], [`log_softmax`], [`sigmoid`]: stable for large inputs.

mod gemm;
mod kernels;
mod mlp;
mod ops;
mod optim;
mod spec;
mod workspace;

#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};

pub use mlp::Mlp;
pub use ops::{log_softmax, sigmoid, softmax_in_place};
pub use optim::{clip_grad_norm, sgd_step, soft_update, Adam, AdamConfig};
pub use spec::MlpSpec;
pub use workspace::Workspace;

/// A net's flat parameters tagged with the learner's update count, so that receivers can
/// drop stale broadcasts.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ParamVector {
    /// Monotonic version: the learner's update count when the copy was taken.
    pub version: u64,
    /// The parameters, in [`Mlp::params`] layout.
    pub data: Vec<f32>,
}

/// Why a net could not be built or loaded.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// A parameter vector whose length does not match the net's shape.
    #[error("parameter vector has {got} entries, the net needs {expected}")]
    ParamLength {
        /// Length the net's shape requires.
        expected: usize,
        /// Length that was given.
        got: usize,
    },
    /// A spec with a zero-width layer (0 is the input, then hidden layers, then the output).
    #[error("layer {layer} of the spec has width 0")]
    ZeroWidth {
        /// Index among input, hidden layers, output.
        layer: usize,
    },
}
