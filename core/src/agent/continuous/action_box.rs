//! The action box, and the Gaussian draws of exploration and target smoothing.

use crate::agent::AgentError;
use crate::env::ActionSpace;
use rand::Rng;

/// A standard normal draw (Box–Muller; rand 0.8 without rand_distr).
pub(crate) fn gaussian(rng: &mut (impl Rng + ?Sized)) -> f32 {
    let u1: f32 = rng.gen_range(f32::EPSILON..1.0);
    let u2: f32 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
}

/// The action box, to map between the environment's units and `[−1, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionBox {
    mid: Vec<f32>,
    half: Vec<f32>,
}

impl ActionBox {
    /// The box of a continuous action space.
    pub fn new(space: &ActionSpace) -> Result<Self, AgentError> {
        match space {
            ActionSpace::Continuous { low, high }
                if !low.is_empty()
                    && low.len() == high.len()
                    && low
                        .iter()
                        .zip(high)
                        .all(|(l, h)| l.is_finite() && h.is_finite() && h > l) =>
            {
                Ok(Self {
                    mid: low.iter().zip(high).map(|(l, h)| (l + h) / 2.0).collect(),
                    half: low.iter().zip(high).map(|(l, h)| (h - l) / 2.0).collect(),
                })
            }
            other => Err(AgentError::Unsupported {
                algo: "continuous control",
                space: format!("{other:?}"),
            }),
        }
    }

    /// Dimensions.
    pub fn dim(&self) -> usize {
        self.mid.len()
    }

    /// Environment units → `[−1, 1]` (clamped).
    pub fn to_unit(&self, a: &[f32], out: &mut [f32]) {
        for d in 0..self.dim() {
            out[d] = ((a[d] - self.mid[d]) / self.half[d]).clamp(-1.0, 1.0);
        }
    }

    /// `[−1, 1]` → environment units.
    pub fn from_unit(&self, u: &[f32], out: &mut [f32]) {
        for d in 0..self.dim() {
            out[d] = self.mid[d] + self.half[d] * u[d].clamp(-1.0, 1.0);
        }
    }
}
