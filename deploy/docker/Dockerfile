# syntax=docker/dockerfile:1.7
# The one `spac` binary (league, learner, worker and every other subcommand) in a small non-root
# image. Build context: the repository root (the build needs Cargo.*, crates/, proto/, tests/ for
# the manifest's [[test]] target, README.md and deploy/configs/ for the compiled-in presets):
#
#   docker build -f deploy/docker/Dockerfile -t spac:dev .
#
# BuildKit reads deploy/docker/Dockerfile.dockerignore for this Dockerfile (not a root
# .dockerignore). Protos compile in Rust (protox): no protoc. SQLite is bundled and TLS is rustls
# with ring, so the build needs only the C compiler the rust image ships, and the runtime only glibc.
#
# Runtime: distroless (no shell, no tar) by default. For an image `kubectl cp` and `kubectl exec`
# work with, build the debuggable variant (same uid, same layout):
#   docker build -f deploy/docker/Dockerfile --build-arg RUNTIME_IMAGE=debian:bookworm-slim -t spac:debug .

ARG RUST_VERSION=1.95
ARG RUNTIME_IMAGE=gcr.io/distroless/cc-debian12:nonroot

FROM rust:${RUST_VERSION}-bookworm AS build
WORKDIR /src
COPY . .
# Cache mounts keep the registry and target/ between builds; the binary is copied out of the
# cached target/ because cache mounts are not part of the layer.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/usr/local/cargo/git \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin spac \
 && install -D -m 0755 target/release/spac /out/spac \
 && mkdir -p /out/data \
 && /out/spac --version

FROM ${RUNTIME_IMAGE}
LABEL org.opencontainers.image.title="spac" \
      org.opencontainers.image.description="Self-Play Actor-Critic: league, learner and worker roles" \
      org.opencontainers.image.licenses="MIT"
COPY --from=build /out/spac /usr/local/bin/spac
# /data owned by the runtime user: a fresh Docker named volume mounted there copies this ownership.
COPY --from=build --chown=65532:65532 /out/data /data
# distroless "nonroot" is uid/gid 65532; numeric so Kubernetes' runAsNonRoot can verify it.
USER 65532:65532
WORKDIR /data
ENV SPAC_LOG=info
# league 50050, learner 50051, plaintext gRPC health 8081 (with --health-addr 0.0.0.0:8081),
# Prometheus metrics 9090 (with --metrics-addr 0.0.0.0:9090).
EXPOSE 50050 50051 8081 9090
ENTRYPOINT ["spac"]
CMD ["--help"]
