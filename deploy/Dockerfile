# The hec image for users: an ordinary multi-stage build (a Rust builder, a slim runtime, one
# binary, a non-root user). Build from the repository root:
#   docker build -f deploy/Dockerfile -t hec:latest .
# Where no registry is reachable, deploy/make-image.sh packages a binary built on the host
# instead (deploy/Dockerfile.runtime, FROM scratch).
FROM rust:1.89-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin hec

FROM debian:bookworm-slim
RUN useradd --uid 10001 --user-group --home-dir /data --create-home hec
COPY --from=build /src/target/release/hec /usr/local/bin/hec
USER 10001
WORKDIR /data
ENV RUST_LOG=info
EXPOSE 50051 50052 9101 9102 9103
ENTRYPOINT ["/usr/local/bin/hec"]
CMD ["--help"]
