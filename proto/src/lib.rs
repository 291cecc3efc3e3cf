//! # hec-proto: the wire format and gRPC services of hec (package `hec.v1`)
//!
//! `hec.proto` mirrors the columnar in-process types of `hec_core::trajectory` and
//! `hec_core::agent::ParamSet` field for field, so a transport maps one onto the other
//! without reshaping: the conversions here are moves of whole vectors.
//!
//! ## Layout
//!
//! - [`v1`]: the generated messages, `memory_server`/`memory_client` and
//!   `params_server`/`params_client` (tonic, from `hec.proto` compiled by protox).
//! - [`FILE_DESCRIPTOR_SET`]: the encoded descriptors, for server reflection.
//! - `From`/`Into` conversions between the wire and core types.
//! - [`shm`]: the same-host transport over iceoryx2 shared memory.
//! - [`wire`]: a direct decoder of chunk encodings into the core type (one copy per column).

pub mod accept;
pub mod codec;
pub mod receive;
pub mod security;
#[cfg(feature = "shm")]
pub mod shm;
pub mod wire;

/// Generated from `hec.proto`.
#[allow(missing_docs, unreachable_pub, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("hec.v1");
}

use hec_core::agent::{NamedParams, ParamSet};
use hec_core::trajectory::{Batch, Chunk};

/// The encoded `FileDescriptorSet` of `hec.proto` (for gRPC server reflection).
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/hec_descriptor.bin"));

/// Most of the newest transitions one `SampleStream` reply carries beside its batches
/// (`SampleRequest.recent_max`); the rest wait for the next reply.
pub const RECENT_PER_REPLY: usize = 1024;

/// Largest gRPC message any hec process sends or accepts: batches of thousands of transitions
/// and full parameter sets must fit (gRPC's default is 4 MiB).
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// HTTP/2 flow-control windows of every hec connection. h2's default of 64 KiB lets a stream
/// carry one 30 KB chunk or a 256-transition batch per round trip; these let a stream keep
/// dozens in flight.
pub const STREAM_WINDOW: u32 = 4 << 20;
/// The connection-level window (several streams share it).
pub const CONNECTION_WINDOW: u32 = 16 << 20;

/// A channel to `addr` with hec's windows and TCP_NODELAY.
pub async fn connect(addr: String) -> Result<security::AuthChannel, security::SecurityError> {
    security::ClientSecurity::default().connect(&addr).await
}

/// A server builder with hec's windows.
pub fn server() -> tonic::transport::Server {
    tonic::transport::Server::builder()
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
}

/// Accepted connections with TCP_NODELAY (without it, Nagle's algorithm and delayed
/// acknowledgements hold small replies for tens of milliseconds), capped and closed when
/// silent ([`accept`]).
pub use accept::incoming;

/// The text of `hec.proto`.
pub const PROTO: &str = include_str!("../hec.proto");

/// A wire message that does not map onto the core types.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("{0}")]
pub struct WireError(pub String);

/// Little-endian f32 bytes of `v` (the form of every float tensor in `hec.proto`).
pub fn f32_bytes(v: &[f32]) -> Vec<u8> {
    // Zeroed, then filled four bytes at a time: the loop compiles to a vectorised copy.
    let mut out = vec![0u8; v.len() * 4];
    for (o, x) in out.chunks_exact_mut(4).zip(v) {
        o.copy_from_slice(&x.to_le_bytes());
    }
    out
}

/// `v` as little-endian bfloat16: each the upper 16 bits of the f32, rounded to nearest even
/// (a NaN stays a NaN).
pub fn bf16_bytes(v: &[f32]) -> Vec<u8> {
    let mut out = vec![0u8; v.len() * 2];
    for (o, x) in out.chunks_exact_mut(2).zip(v) {
        let bits = x.to_bits();
        let half = if x.is_nan() {
            (bits >> 16) as u16 | 0x40
        } else {
            ((bits + 0x7fff + ((bits >> 16) & 1)) >> 16) as u16
        };
        o.copy_from_slice(&half.to_le_bytes());
    }
    out
}

/// The floats of a little-endian bfloat16 `bytes` field named `field`.
pub fn bf16s(b: &[u8], field: &str) -> Result<Vec<f32>, WireError> {
    if !b.len().is_multiple_of(2) {
        return Err(WireError(format!(
            "field `{field}` holds {} bytes, not a whole number of little-endian bfloat16s",
            b.len()
        )));
    }
    Ok(b.chunks_exact(2)
        .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
        .collect())
}

/// `p` for actors, each net's parameters rounded to bfloat16 (`params_bf16`): half the
/// bytes of [`v1::ParamSet::from`], a relative error of at most 2⁻⁸ per weight.
pub fn params_bf16(p: &ParamSet) -> v1::ParamSet {
    v1::ParamSet {
        version: p.version,
        nets: p
            .nets
            .iter()
            .map(|n| v1::NamedParams {
                name: n.name.clone(),
                params: Vec::new(),
                params_bf16: bf16_bytes(&n.params),
            })
            .collect(),
    }
}

/// The floats of a little-endian f32 `bytes` field named `field`.
pub fn f32s(b: &[u8], field: &str) -> Result<Vec<f32>, WireError> {
    if !b.len().is_multiple_of(4) {
        return Err(WireError(format!(
            "field `{field}` holds {} bytes, not a whole number of little-endian f32s",
            b.len()
        )));
    }
    Ok(b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

impl From<Chunk> for v1::Chunk {
    fn from(c: Chunk) -> Self {
        Self {
            trajectory: c.trajectory,
            first_step: c.first_step,
            obs_dim: c.obs_dim as u32,
            action_dim: c.action_dim as u32,
            obs: f32_bytes(&c.obs).into(),
            actions: f32_bytes(&c.actions).into(),
            rewards: f32_bytes(&c.rewards).into(),
            next_obs: f32_bytes(&c.next_obs).into(),
            options: c.options,
            next_options: c.next_options,
            next_masks: c.next_masks,
            flags: c.flags,
            versions: c.versions,
        }
    }
}

impl TryFrom<v1::Chunk> for Chunk {
    type Error = WireError;
    fn try_from(c: v1::Chunk) -> Result<Self, WireError> {
        Ok(Self {
            trajectory: c.trajectory,
            first_step: c.first_step,
            obs_dim: c.obs_dim as usize,
            action_dim: c.action_dim as usize,
            obs: f32s(&c.obs, "obs")?,
            actions: f32s(&c.actions, "actions")?,
            rewards: f32s(&c.rewards, "rewards")?,
            next_obs: f32s(&c.next_obs, "next_obs")?,
            options: c.options,
            next_options: c.next_options,
            next_masks: c.next_masks,
            flags: c.flags,
            versions: c.versions,
        })
    }
}

impl From<Batch> for v1::Batch {
    fn from(b: Batch) -> Self {
        Self {
            obs_dim: b.obs_dim as u32,
            action_dim: b.action_dim as u32,
            obs: f32_bytes(&b.obs),
            actions: f32_bytes(&b.actions),
            rewards: f32_bytes(&b.rewards),
            next_obs: f32_bytes(&b.next_obs),
            options: b.options,
            next_options: b.next_options,
            next_masks: b.next_masks,
            flags: b.flags,
            r1: f32_bytes(&b.r1),
            r2: f32_bytes(&b.r2),
            planned_with: b.planned_with,
        }
    }
}

impl TryFrom<v1::Batch> for Batch {
    type Error = WireError;
    fn try_from(b: v1::Batch) -> Result<Self, WireError> {
        Ok(Self {
            obs_dim: b.obs_dim as usize,
            action_dim: b.action_dim as usize,
            obs: f32s(&b.obs, "obs")?,
            actions: f32s(&b.actions, "actions")?,
            rewards: f32s(&b.rewards, "rewards")?,
            next_obs: f32s(&b.next_obs, "next_obs")?,
            options: b.options,
            next_options: b.next_options,
            next_masks: b.next_masks,
            flags: b.flags,
            r1: f32s(&b.r1, "r1")?,
            r2: f32s(&b.r2, "r2")?,
            planned_with: b.planned_with,
        })
    }
}

impl From<ParamSet> for v1::ParamSet {
    fn from(p: ParamSet) -> Self {
        Self {
            version: p.version,
            nets: p
                .nets
                .into_iter()
                .map(|n| v1::NamedParams {
                    name: n.name,
                    params: f32_bytes(&n.params),
                    params_bf16: Vec::new(),
                })
                .collect(),
        }
    }
}

impl TryFrom<v1::ParamSet> for ParamSet {
    type Error = WireError;
    fn try_from(p: v1::ParamSet) -> Result<Self, WireError> {
        Ok(Self {
            version: p.version,
            nets: p
                .nets
                .into_iter()
                .map(|n| {
                    let params = match (n.params.is_empty(), n.params_bf16.is_empty()) {
                        (_, true) => f32s(&n.params, &format!("nets[{}].params", n.name))?,
                        (true, false) => {
                            bf16s(&n.params_bf16, &format!("nets[{}].params_bf16", n.name))?
                        }
                        (false, false) => {
                            return Err(WireError(format!(
                                "nets[{}]: both params and params_bf16 are set (one of them must be empty)",
                                n.name
                            )))
                        }
                    };
                    Ok(NamedParams {
                        name: n.name,
                        params,
                    })
                })
                .collect::<Result<_, WireError>>()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use prost::Message;

    proptest! {
        /// bfloat16 on the wire: within 2⁻⁸ of the f32 (round to nearest), exact where the
        /// f32 has a bfloat16 value, and read back by the same conversion as f32 bytes are.
        #[test]
        fn bf16_parameters_round_to_nearest_within_half_an_ulp(
            xs in proptest::collection::vec(-1.0e6f32..1.0e6, 0..64),
        ) {
            let p = ParamSet { version: 3, nets: vec![NamedParams { name: "q".into(), params: xs.clone() }] };
            let wire = params_bf16(&p);
            prop_assert_eq!(wire.nets[0].params_bf16.len(), 2 * xs.len());
            prop_assert!(wire.nets[0].params.is_empty());
            let back = ParamSet::try_from(wire).unwrap();
            prop_assert_eq!(back.version, 3);
            for (x, y) in xs.iter().zip(&back.nets[0].params) {
                prop_assert!((x - y).abs() <= x.abs() / 256.0, "{} -> {}", x, y);
                let exact = f32::from_bits(y.to_bits());
                prop_assert_eq!(bf16s(&bf16_bytes(&[exact]), "x").unwrap()[0], exact);
            }
        }
    }

    #[test]
    fn bf16_keeps_signs_infinities_and_nans_and_refuses_ragged_or_doubled_fields() {
        let xs = [
            0.0,
            -0.0,
            1.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            1.0e-40,
        ];
        let back = bf16s(&bf16_bytes(&xs), "x").unwrap();
        assert_eq!(back[..5], xs[..5]);
        assert!(back[1].is_sign_negative());
        assert_eq!(
            back[5],
            f32::INFINITY,
            "MAX rounds up past bfloat16's largest"
        );
        assert!(bf16s(&bf16_bytes(&[f32::NAN]), "x").unwrap()[0].is_nan());
        assert!(bf16s(&[0; 3], "nets[q].params_bf16")
            .unwrap_err()
            .0
            .contains("params_bf16"));
        let both = v1::ParamSet {
            version: 1,
            nets: vec![v1::NamedParams {
                name: "q".into(),
                params: vec![0; 4],
                params_bf16: vec![0; 2],
            }],
        };
        assert!(ParamSet::try_from(both).unwrap_err().0.contains("both"));
    }

    #[test]
    fn a_ragged_float_field_is_refused_by_name() {
        let mut wire: v1::Chunk = Chunk::new(1, 0, 2, 1).into();
        wire.next_obs = vec![0; 7].into();
        let e = Chunk::try_from(wire).unwrap_err();
        assert!(e.0.contains("next_obs") && e.0.contains("7 bytes"), "{e}");
        let p = v1::ParamSet {
            version: 1,
            nets: vec![v1::NamedParams {
                name: "q".into(),
                params: vec![0; 5],
                params_bf16: Vec::new(),
            }],
        };
        assert!(ParamSet::try_from(p)
            .unwrap_err()
            .0
            .contains("nets[q].params"));
    }

    #[test]
    fn proto_declares_package_and_services() {
        assert!(PROTO.contains("package hec.v1;"));
        for m in [
            "service Memory",
            "service Params",
            "message Chunk",
            "message ParamSet",
        ] {
            assert!(PROTO.contains(m), "{m}");
        }
        assert!(!FILE_DESCRIPTOR_SET.is_empty());
    }

    proptest! {
        /// A chunk survives core → wire → bytes → wire → core unchanged.
        #[test]
        fn chunk_round_trips(n in 0usize..20, d in 1usize..6, seed in any::<u64>()) {
            let mut c = Chunk::new(seed, (seed % 1000) as u32, d, 1);
            for i in 0..n {
                let x = (seed.wrapping_add(i as u64) % 97) as f32 / 7.0;
                c.push(&vec![x; d], i as u32 % 4, &[1.0], x, &vec![-x; d], 3, 0b1111, (i % 16) as u8, i as u64);
            }
            let wire: v1::Chunk = c.clone().into();
            let bytes = wire.encode_to_vec();
            let back = Chunk::try_from(v1::Chunk::decode(bytes.as_slice()).unwrap()).unwrap();
            prop_assert_eq!(back, c);
        }
    }

    #[test]
    fn batch_and_params_round_trip() {
        let b = Batch {
            obs_dim: 2,
            action_dim: 1,
            obs: vec![1.0, 2.0],
            actions: vec![3.0],
            rewards: vec![0.5],
            next_obs: vec![2.0, 3.0],
            options: vec![1],
            next_options: vec![2],
            next_masks: vec![7],
            flags: vec![4],
            r1: vec![0.9],
            r2: vec![0.8],
            planned_with: vec![12],
        };
        let wire: v1::Batch = b.clone().into();
        assert_eq!(
            Batch::try_from(v1::Batch::decode(wire.encode_to_vec().as_slice()).unwrap()).unwrap(),
            b
        );
        let p = ParamSet {
            version: 9,
            nets: vec![NamedParams {
                name: "policy".into(),
                params: vec![0.25, -1.5],
            }],
        };
        let wire: v1::ParamSet = p.clone().into();
        assert_eq!(
            ParamSet::try_from(v1::ParamSet::decode(wire.encode_to_vec().as_slice()).unwrap())
                .unwrap(),
            p
        );
    }
}
