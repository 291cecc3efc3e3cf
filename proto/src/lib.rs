//! # hec-proto: the wire format of hec (package `hec.v1`)
//!
//! `hec.proto` mirrors the columnar in-process types of `hec_core::trajectory` and
//! `hec_core::agent::ParamSet` field for field, so that a transport maps one onto the other
//! without reshaping. The gRPC services and their generated code are built on this file by
//! the distributed mode.

/// The text of `hec.proto`.
pub const PROTO: &str = include_str!("../hec.proto");

#[cfg(test)]
mod tests {
    #[test]
    fn proto_declares_package_and_messages() {
        assert!(super::PROTO.contains("package hec.v1;"));
        for m in ["message Chunk", "message ParamSet", "message NamedParams"] {
            assert!(super::PROTO.contains(m), "{m}");
        }
    }
}
