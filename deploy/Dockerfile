# The hec image for users: an ordinary multi-stage build (a Rust builder, a slim runtime, one
# binary, a non-root user). Build from the repository root:
#   docker build -f deploy/Dockerfile -t hec:latest .
# Where no registry is reachable, deploy/make-image.sh packages a binary built on the host
# instead (deploy/Dockerfile.runtime, FROM scratch).
# The builder's toolchain must be at least the workspace's rust-version, which must be at
# least every locked dependency's: deploy/check_toolchain.py checks both (CI runs it).
FROM rust:1.89-slim-bookworm AS build
# iceoryx2's POSIX layer generates its bindings with bindgen, which loads libclang.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libclang-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src

# 1. The dependencies alone, in a layer of their own that stays cached until a manifest or
#    the lock file changes: every workspace member's Cargo.toml, the proto crate's build
#    script with its .proto (the build runs it), and empty crates in place of the sources.
COPY Cargo.toml Cargo.lock ./
COPY core/Cargo.toml core/
COPY proto/Cargo.toml proto/build.rs proto/hec.proto proto/
COPY memory-server/Cargo.toml memory-server/
COPY learner/Cargo.toml learner/
COPY actor/Cargo.toml actor/
RUN for crate in . core proto memory-server learner actor; do \
      mkdir -p "$crate/src" && : > "$crate/src/lib.rs"; \
    done \
 && echo 'fn main() {}' > src/main.rs \
 && cargo build --release --locked --bin hec

# 2. The sources. Touched, so that cargo sees them newer than the empty crates it built
#    above (COPY keeps the build context's modification times).
COPY . .
RUN find src core/src proto/src memory-server/src learner/src actor/src -name '*.rs' \
      -exec touch {} + \
 && cargo build --release --locked --bin hec

FROM debian:bookworm-slim
RUN useradd --uid 10001 --user-group --home-dir /data --create-home hec
COPY --from=build /src/target/release/hec /usr/local/bin/hec
USER 10001
WORKDIR /data
ENV RUST_LOG=info
EXPOSE 50051 50052 9101 9102 9103
ENTRYPOINT ["/usr/local/bin/hec"]
CMD ["--help"]
