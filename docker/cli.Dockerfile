# syntax=docker/dockerfile:1
# Image of the `rayfarm` command-line tool (prepare, render, inspect), with the
# repository's example scenes at /examples, so that a scene can be prepared into S3
# from inside a cluster:
#   rayfarm prepare /examples/subdiv-gallery/scene.pbrt --out s3://scenes/gallery
# Build from the repository root (BuildKit is needed for the cache mounts):
#   docker build -f docker/cli.Dockerfile -t rayfarm/cli:dev .

# ---- build -----------------------------------------------------------------------
FROM rust:1.95-bookworm AS build
# zstd-sys and aws-lc-sys compile C code: gcc comes with the image, cmake does not.
# protobuf needs nothing (protox compiles the .proto files in Rust).
RUN apt-get update \
 && apt-get install -y --no-install-recommends cmake \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
# The registry and target dir are BuildKit caches shared by the three images, so a
# rebuild only compiles what changed. target/ is a cache mount and not part of the
# layer, hence the copy of the binary to /out in the same step.
RUN --mount=type=cache,id=rayfarm-cargo-registry,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,id=rayfarm-cargo-git,target=/usr/local/cargo/git,sharing=locked \
    --mount=type=cache,id=rayfarm-target,target=/src/target,sharing=locked \
    cargo build --release --locked -p rayfarm --features full --bin rayfarm \
 && mkdir -p /out \
 && cp target/release/rayfarm /out/

# ---- runtime ---------------------------------------------------------------------
# glibc and libgcc, no shell.
FROM gcr.io/distroless/cc-debian12:nonroot
COPY --from=build /out/rayfarm /usr/local/bin/rayfarm
# The example scenes (a few KiB of text), read-only for the nonroot user.
COPY --chown=root:root examples/ /examples/
# distroless's "nonroot" user, given numerically: the kubelet can only check
# runAsNonRoot against a numeric USER (worker pods set runAsNonRoot without runAsUser).
USER 65532:65532
WORKDIR /home/nonroot
ENTRYPOINT ["/usr/local/bin/rayfarm"]
