//! The shape of an MLP and where each layer's parameters sit in the flat parameter vector.

use serde::{Deserialize, Serialize};

use super::NnError;

/// The architecture of an MLP: `Linear -> [LayerNorm] -> ReLU` per hidden layer, then a final
/// `Linear` with no activation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MlpSpec {
    /// Features per input sample.
    pub input: usize,
    /// Width of each hidden layer, first to last (empty: a single linear map).
    pub hidden: Vec<usize>,
    /// Features per output sample.
    pub output: usize,
    /// Whether each hidden layer has a LayerNorm between its linear map and its ReLU.
    pub layer_norm: bool,
}

impl MlpSpec {
    /// A net with one head of `head_dim` outputs per option, laid out head-major: output
    /// `h * head_dim + k` of a sample is entry `k` of head `h`.
    pub fn multi_head(
        input: usize,
        hidden: &[usize],
        heads: usize,
        head_dim: usize,
        layer_norm: bool,
    ) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            output: heads * head_dim,
            layer_norm,
        }
    }

    /// Number of scalars in the flat parameter vector of a net with this shape.
    pub fn num_params(&self) -> usize {
        self.layers().iter().map(LayerLayout::len).sum()
    }

    /// Rejects shapes with a zero-width layer: they have no PyTorch initialisation (fan-in 0)
    /// and LayerNorm over zero features is undefined.
    pub fn validate(&self) -> Result<(), NnError> {
        match self.widths().iter().position(|&w| w == 0) {
            Some(layer) => Err(NnError::ZeroWidth { layer }),
            None => Ok(()),
        }
    }

    /// Widths of every activation: input, each hidden layer, output.
    pub(super) fn widths(&self) -> Vec<usize> {
        let mut w = Vec::with_capacity(self.hidden.len() + 2);
        w.push(self.input);
        w.extend_from_slice(&self.hidden);
        w.push(self.output);
        w
    }

    /// Parameter layout of each linear layer, in forward order.
    pub(super) fn layers(&self) -> Vec<LayerLayout> {
        let widths = self.widths();
        let last = widths.len() - 2;
        let mut offset = 0;
        (0..=last)
            .map(|l| {
                let layer = LayerLayout {
                    fan_in: widths[l],
                    fan_out: widths[l + 1],
                    offset,
                    layer_norm: self.layer_norm && l < last,
                };
                offset += layer.len();
                layer
            })
            .collect()
    }
}

/// Where one layer's parameters live: `W` (fan_out × fan_in, column-major, so the weights of
/// one input feature are contiguous), then `b`, then LayerNorm `gamma` and `beta` if present.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct LayerLayout {
    /// Width of the layer's input.
    pub(super) fan_in: usize,
    /// Width of the layer's output.
    pub(super) fan_out: usize,
    /// Index of the first weight in the flat vector.
    pub(super) offset: usize,
    /// Whether a LayerNorm (with its ReLU) follows the linear map.
    pub(super) layer_norm: bool,
}

impl LayerLayout {
    /// Scalars this layer owns.
    pub(super) fn len(&self) -> usize {
        let ln = if self.layer_norm { 2 * self.fan_out } else { 0 };
        self.fan_out * self.fan_in + self.fan_out + ln
    }

    /// Range of `W` in the flat vector.
    pub(super) fn w(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.fan_out * self.fan_in
    }

    /// Range of `b` in the flat vector.
    pub(super) fn b(&self) -> std::ops::Range<usize> {
        let start = self.w().end;
        start..start + self.fan_out
    }

    /// Range of LayerNorm `gamma` (meaningful only when `layer_norm`).
    pub(super) fn gamma(&self) -> std::ops::Range<usize> {
        let start = self.b().end;
        start..start + self.fan_out
    }

    /// Range of LayerNorm `beta` (meaningful only when `layer_norm`).
    pub(super) fn beta(&self) -> std::ops::Range<usize> {
        let start = self.gamma().end;
        start..start + self.fan_out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_contiguous_and_counts_layer_norm() {
        let spec = MlpSpec {
            input: 3,
            hidden: vec![4, 5],
            output: 2,
            layer_norm: true,
        };
        let layers = spec.layers();
        assert_eq!(layers.len(), 3);
        assert_eq!(layers[0].len(), 4 * 3 + 4 + 8);
        assert_eq!(layers[1].offset, layers[0].len());
        assert!(!layers[2].layer_norm, "the output layer has no LayerNorm");
        assert_eq!(layers[2].len(), 2 * 5 + 2);
        assert_eq!(spec.num_params(), 24 + 35 + 12);
    }

    #[test]
    fn multi_head_is_head_major_output() {
        let spec = MlpSpec::multi_head(104, &[100], 4, 4, false);
        assert_eq!(spec.output, 16);
        assert_eq!(spec.hidden, vec![100]);
    }

    #[test]
    fn zero_width_is_rejected() {
        let spec = MlpSpec {
            input: 3,
            hidden: vec![0],
            output: 2,
            layer_norm: false,
        };
        assert!(matches!(
            spec.validate(),
            Err(NnError::ZeroWidth { layer: 1 })
        ));
    }
}
