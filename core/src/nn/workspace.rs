//! Scratch buffers for one net's forward and backward passes.

use super::MlpSpec;

/// Activations cached by [`Mlp::forward`](super::Mlp::forward) for
/// [`Mlp::backward`](super::Mlp::backward), plus backward scratch. Buffers grow to the largest
/// batch seen and are never shrunk, so a steady-state training loop does not allocate.
#[derive(Clone, Debug)]
pub struct Workspace {
    /// Widths of every activation (input, hidden..., output) this workspace was made for.
    pub(super) widths: Vec<usize>,
    /// Whether hidden layers carry LayerNorm state.
    pub(super) layer_norm: bool,
    /// Largest batch the buffers can hold.
    pub(super) capacity: usize,
    /// Batch size of the last forward, `None` before the first.
    pub(super) batch: Option<usize>,
    /// Whether the last forward took the sparse first-layer path.
    pub(super) sparse_input: bool,
    /// `acts[0]` is a copy of the input, `acts[l + 1]` the output of layer `l` (post-ReLU for
    /// hidden layers); each column-major `width × batch`, i.e. sample-major.
    pub(super) acts: Vec<Vec<f32>>,
    /// Per hidden layer: LayerNorm's normalised pre-activations `x̂` (`width × batch`).
    pub(super) xhat: Vec<Vec<f32>>,
    /// Per hidden layer: LayerNorm's `1 / sqrt(var + eps)`, one per sample.
    pub(super) inv_std: Vec<Vec<f32>>,
    /// Two backward buffers of the widest hidden layer × batch, used in turn.
    pub(super) grad: [Vec<f32>; 2],
}

impl Workspace {
    /// An empty workspace for nets of this shape; buffers are allocated by the first forward.
    pub fn new(spec: &MlpSpec) -> Self {
        let widths = spec.widths();
        let hidden = spec.hidden.len();
        let ln_layers = if spec.layer_norm { hidden } else { 0 };
        Self {
            widths,
            layer_norm: spec.layer_norm,
            capacity: 0,
            batch: None,
            sparse_input: false,
            acts: vec![Vec::new(); hidden + 2],
            xhat: vec![Vec::new(); ln_layers],
            inv_std: vec![Vec::new(); ln_layers],
            grad: [Vec::new(), Vec::new()],
        }
    }

    /// Whether this workspace was made for nets of `spec`'s shape.
    pub(super) fn fits(&self, spec: &MlpSpec) -> bool {
        self.layer_norm == spec.layer_norm
            && self.widths.len() == spec.hidden.len() + 2
            && self.widths[0] == spec.input
            && self.widths[1..self.widths.len() - 1] == spec.hidden[..]
            && self.widths[self.widths.len() - 1] == spec.output
    }

    /// Grows every buffer to hold `batch` samples; a no-op once a batch this large was seen.
    pub(super) fn reserve(&mut self, batch: usize) {
        if batch <= self.capacity {
            return;
        }
        for (buf, &w) in self.acts.iter_mut().zip(&self.widths) {
            buf.resize(w * batch, 0.0);
        }
        let hidden = &self.widths[1..self.widths.len() - 1];
        for (buf, &w) in self.xhat.iter_mut().zip(hidden) {
            buf.resize(w * batch, 0.0);
        }
        for buf in &mut self.inv_std {
            buf.resize(batch, 0.0);
        }
        let widest = hidden.iter().copied().max().unwrap_or(0);
        for buf in &mut self.grad {
            buf.resize(widest * batch, 0.0);
        }
        self.capacity = batch;
    }
}
