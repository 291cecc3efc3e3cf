//! Compiles `hec.proto` with protox (no protoc needed) and generates the tonic services; the
//! encoded descriptor set is kept for gRPC server reflection.

use prost::Message;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=hec.proto");
    let fds = protox::compile(["hec.proto"], ["."])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("hec_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        // Malformed request bytes are the caller's error (INVALID_ARGUMENT), not INTERNAL.
        .codec_path("crate::codec::StrictCodec")
        // A chunk's float columns as `Bytes`: over gRPC they are slices of the received
        // buffer, so converting them to floats is their only copy (the shared-memory path has
        // its own single-copy decoder, `wire::decode_chunk`).
        .bytes(".hec.v1.Chunk.obs")
        .bytes(".hec.v1.Chunk.actions")
        .bytes(".hec.v1.Chunk.rewards")
        .bytes(".hec.v1.Chunk.next_obs")
        .compile_fds(fds)?;
    Ok(())
}
