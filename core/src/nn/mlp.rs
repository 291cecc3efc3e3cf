//! The MLP itself: initialisation, forward, backward, and (de)serialisation.

use rand::distributions::{Distribution, Uniform};
use rand::Rng;
use serde::{Deserialize, Serialize, Serializer};

use super::kernels::{self, Affine, AffineGrad, Dims};
use super::spec::LayerLayout;
use super::{MlpSpec, NnError, Workspace};

/// A multilayer perceptron whose parameters are one flat `Vec<f32>`, so that optimisers,
/// soft target updates and parameter broadcasts all work on plain slices.
///
/// Layout of [`params`](Self::params), layer by layer from the input: `W` (`fan_out × fan_in`,
/// column-major), `b`, then LayerNorm `γ` and `β` for hidden layers when enabled.
#[derive(Clone, Debug, Deserialize)]
#[serde(try_from = "MlpState")]
pub struct Mlp {
    /// The architecture.
    spec: MlpSpec,
    /// Derived from `spec`; kept to avoid recomputing offsets on every pass.
    pub(super) layers: Vec<LayerLayout>,
    /// Every parameter, in the layout above.
    params: Vec<f32>,
}

/// The serialised form: the derived layout is rebuilt (and the length checked) on load.
#[derive(Deserialize)]
struct MlpState {
    /// The architecture.
    spec: MlpSpec,
    /// Every parameter.
    params: Vec<f32>,
}

/// Borrowed [`MlpState`], so that serialising does not copy the parameters.
#[derive(Serialize)]
struct MlpStateRef<'a> {
    /// The architecture.
    spec: &'a MlpSpec,
    /// Every parameter.
    params: &'a [f32],
}

impl TryFrom<MlpState> for Mlp {
    type Error = NnError;

    fn try_from(state: MlpState) -> Result<Self, NnError> {
        state.spec.validate()?;
        let expected = state.spec.num_params();
        if state.params.len() != expected {
            return Err(NnError::ParamLength {
                expected,
                got: state.params.len(),
            });
        }
        Ok(Self {
            layers: state.spec.layers(),
            spec: state.spec,
            params: state.params,
        })
    }
}

impl Serialize for Mlp {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        MlpStateRef {
            spec: &self.spec,
            params: &self.params,
        }
        .serialize(serializer)
    }
}

impl Mlp {
    /// A freshly initialised net, as PyTorch would: `W, b ~ U(-1/√fan_in, 1/√fan_in)`,
    /// LayerNorm `γ = 1`, `β = 0`.
    ///
    /// # Panics
    /// If a layer of `spec` has width 0 (see [`Mlp::try_new`]).
    pub fn new(spec: MlpSpec, rng: &mut impl Rng) -> Self {
        match Self::try_new(spec, rng) {
            Ok(net) => net,
            Err(e) => panic!("Mlp::new: {e}"),
        }
    }

    /// [`Mlp::new`] that reports a zero-width layer instead of panicking.
    pub fn try_new(spec: MlpSpec, rng: &mut impl Rng) -> Result<Self, NnError> {
        spec.validate()?;
        let layers = spec.layers();
        let mut params = vec![0.0; spec.num_params()];
        for layer in &layers {
            let bound = 1.0 / (layer.fan_in as f32).sqrt();
            let uniform = Uniform::new(-bound, bound);
            for p in &mut params[layer.offset..layer.b().end] {
                *p = uniform.sample(rng);
            }
            if layer.layer_norm {
                params[layer.gamma()].fill(1.0);
                params[layer.beta()].fill(0.0);
            }
        }
        Ok(Self {
            spec,
            layers,
            params,
        })
    }

    /// Adds `delta` to every bias of the output layer (the final `Linear`, which has no
    /// LayerNorm, so its biases are the last `output` parameters).
    pub fn shift_output_bias(&mut self, delta: f32) {
        let n = self.params.len();
        let out = self.spec.output;
        for b in &mut self.params[n - out..] {
            *b += delta;
        }
    }

    /// The architecture.
    pub fn spec(&self) -> &MlpSpec {
        &self.spec
    }

    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Every parameter, in the layout documented on [`Mlp`].
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Every parameter, for in-place optimiser steps and soft updates.
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Replaces every parameter (e.g. from a broadcast); `p` must have [`num_params`] entries.
    ///
    /// [`num_params`]: Self::num_params
    pub fn set_params(&mut self, p: &[f32]) -> Result<(), NnError> {
        if p.len() != self.params.len() {
            return Err(NnError::ParamLength {
                expected: self.params.len(),
                got: p.len(),
            });
        }
        self.params.copy_from_slice(p);
        Ok(())
    }

    /// Forward for `batch` samples; input is sample-major (batch*input), output sample-major
    /// (batch*output). Caches activations in `ws` for [`backward`](Self::backward); `ws`'s
    /// buffers are not reallocated once it has seen a batch this large (the `matrixmultiply`
    /// backend still takes one short-lived packing buffer per large product).
    ///
    /// # Panics
    /// If `ws` was made for another shape or `input.len() != batch * spec.input`.
    pub fn forward<'w>(&self, input: &[f32], batch: usize, ws: &'w mut Workspace) -> &'w [f32] {
        self.forward_with(input, batch, ws, None)
    }

    /// [`forward`](Self::forward) with the first layer's sparse path forced on or off
    /// (`None`: chosen from the input), so tests can compare the two paths.
    pub(super) fn forward_with<'w>(
        &self,
        input: &[f32],
        batch: usize,
        ws: &'w mut Workspace,
        sparse: Option<bool>,
    ) -> &'w [f32] {
        assert!(
            ws.fits(&self.spec),
            "Mlp::forward: workspace was made for widths {:?}, net has {:?}",
            ws.widths,
            self.spec.widths()
        );
        assert_eq!(
            input.len(),
            batch * self.spec.input,
            "Mlp::forward: input has {} values, expected batch {batch} × input {}",
            input.len(),
            self.spec.input
        );
        ws.reserve(batch);
        ws.batch = Some(batch);
        ws.sparse_input = sparse.unwrap_or_else(|| kernels::mostly_zeros(input));
        ws.acts[0][..input.len()].copy_from_slice(input);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let d = Dims {
                fan_in: layer.fan_in,
                fan_out: layer.fan_out,
                batch,
            };
            let (below, above) = ws.acts.split_at_mut(l + 1);
            let x = &below[l][..batch * d.fan_in];
            let z = &mut above[0][..batch * d.fan_out];
            let w = &self.params[layer.w()];
            let b = &self.params[layer.b()];
            if l == 0 && ws.sparse_input {
                kernels::linear_sparse(w, b, x, z, d);
            } else {
                kernels::linear_dense(w, b, x, z, d);
            }
            if l == last {
                break;
            }
            if layer.layer_norm {
                let affine = Affine {
                    gamma: &self.params[layer.gamma()],
                    beta: &self.params[layer.beta()],
                };
                let xhat = &mut ws.xhat[l][..batch * d.fan_out];
                let inv_std = &mut ws.inv_std[l][..batch];
                kernels::layer_norm_relu(z, xhat, inv_std, affine, d.fan_out);
            } else {
                kernels::relu(z);
            }
        }
        &ws.acts[last + 1][..batch * self.spec.output]
    }

    /// Backward of the last forward on `ws` (with these parameters): `grad_out` is
    /// dL/d(output) (batch*output, sample-major). ADDS parameter gradients into
    /// `grad_params` (same layout as [`params`](Self::params)), and if `grad_input` is `Some`
    /// writes dL/d(input) (batch*input) into it.
    ///
    /// # Panics
    /// If `ws` has seen no forward of this shape, or a slice has the wrong length.
    pub fn backward(
        &self,
        ws: &mut Workspace,
        grad_out: &[f32],
        grad_params: &mut [f32],
        grad_input: Option<&mut [f32]>,
    ) {
        self.backward_impl(ws, grad_out, grad_params, grad_input, true);
    }

    /// [`backward`](Self::backward) for the input gradient alone (a critic differentiated in
    /// its action, as the deterministic policy gradient does): skips the weight and bias
    /// gradients, about a third of the work. `scratch` (the parameters' length) receives only
    /// partial LayerNorm gradients, to be thrown away.
    pub fn backward_input(
        &self,
        ws: &mut Workspace,
        grad_out: &[f32],
        scratch: &mut [f32],
        grad_input: &mut [f32],
    ) {
        self.backward_impl(ws, grad_out, scratch, Some(grad_input), false);
    }

    fn backward_impl(
        &self,
        ws: &mut Workspace,
        grad_out: &[f32],
        grad_params: &mut [f32],
        mut grad_input: Option<&mut [f32]>,
        weights: bool,
    ) {
        let batch = ws
            .batch
            .expect("Mlp::backward: run forward on this workspace first");
        assert!(
            ws.fits(&self.spec),
            "Mlp::backward: workspace was made for widths {:?}, net has {:?}",
            ws.widths,
            self.spec.widths()
        );
        assert_eq!(
            grad_out.len(),
            batch * self.spec.output,
            "Mlp::backward: grad_out has {} values, expected batch {batch} × output {}",
            grad_out.len(),
            self.spec.output
        );
        assert_eq!(
            grad_params.len(),
            self.params.len(),
            "Mlp::backward: grad_params has {} values, net has {} parameters",
            grad_params.len(),
            self.params.len()
        );
        if let Some(gi) = grad_input.as_deref() {
            assert_eq!(
                gi.len(),
                batch * self.spec.input,
                "Mlp::backward: grad_input has {} values, expected batch {batch} × input {}",
                gi.len(),
                self.spec.input
            );
        }
        let Workspace {
            acts,
            xhat,
            inv_std,
            grad,
            sparse_input,
            ..
        } = ws;
        let [first, second] = grad;
        // δ of the layer being processed lives in `cur`; the one below is written to `next`.
        let (mut cur, mut next) = (first, second);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let d = Dims {
                fan_in: layer.fan_in,
                fan_out: layer.fan_out,
                batch,
            };
            let delta: &[f32] = if l == last {
                grad_out
            } else {
                &cur[..batch * d.fan_out]
            };
            let x = &acts[l][..batch * d.fan_in];
            if weights {
                let (dw, rest) = grad_params[layer.offset..].split_at_mut(d.fan_out * d.fan_in);
                if l == 0 && *sparse_input {
                    kernels::weight_grad_sparse(dw, delta, x, d);
                } else {
                    kernels::weight_grad_dense(dw, delta, x, d);
                }
                kernels::bias_grad(&mut rest[..d.fan_out], delta, d.fan_out);
            }
            let w = &self.params[layer.w()];
            if l == 0 {
                if let Some(gi) = grad_input.as_deref_mut() {
                    kernels::input_grad(w, delta, gi, d);
                }
                break;
            }
            // Through the hidden layer below: its output is acts[l].
            let dx = &mut next[..batch * d.fan_in];
            kernels::input_grad(w, delta, dx, d);
            let below = self.layers[l - 1];
            let act = &acts[l][..batch * d.fan_in];
            if below.layer_norm {
                let (dgamma, dbeta) =
                    grad_params[below.gamma().start..below.beta().end].split_at_mut(below.fan_out);
                kernels::layer_norm_relu_backward(
                    dx,
                    act,
                    &xhat[l - 1][..batch * d.fan_in],
                    &inv_std[l - 1][..batch],
                    &self.params[below.gamma()],
                    AffineGrad {
                        gamma: dgamma,
                        beta: dbeta,
                    },
                    d.fan_in,
                );
            } else {
                kernels::relu_backward(dx, act);
            }
            std::mem::swap(&mut cur, &mut next);
        }
    }
}
