# syntax=docker/dockerfile:1
#
# uav-env images, built from the repository root:
#
#   docker build -f deploy/Dockerfile -t uav-env-server .                  # the server (default)
#   docker build -f deploy/Dockerfile --target trainer -t uav-env-trainer . # the Python trainer
#   docker run --rm -p 50051:50051 -p 9090:9090 uav-env-server
#
# The server stage is a release build of `uav-env-server` on distroless/cc (glibc and libgcc,
# no shell, no package manager), running as the image's non-root user. Its HEALTHCHECK is the
# binary's own gRPC health probe, so the image needs no grpc_health_probe or shell.

ARG RUST_VERSION=1.95
ARG PYTHON_VERSION=3.11

# ---- build: cargo, with the registry and target dir cached between builds (BuildKit) --------
FROM rust:${RUST_VERSION}-bookworm AS build
WORKDIR /src
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p uav-env-server --bin uav-env-server \
 && install -D -m 0755 target/release/uav-env-server /out/uav-env-server

# ---- trainer: the Python client and the training package (deploy/compose.yaml) --------------
# SB3 and TorchRL (the data-parallel trainer, started by `torchrun`, which torch installs). The
# default torch wheel carries its CUDA libraries (a few GB): the same image trains on a GPU node.
FROM python:${PYTHON_VERSION}-slim-bookworm AS trainer
ARG PYTHON_VERSION
RUN useradd --create-home --uid 10001 trainer \
 && mkdir /runs && chown trainer:trainer /runs
# The third-party packages from the lock (every one pinned with its hashes, the versions CI
# tests), then the two packages on top without dependencies.
COPY requirements/trainer-py${PYTHON_VERSION}.txt /opt/uav-env/requirements.txt
RUN pip install --no-cache-dir --require-hashes -r /opt/uav-env/requirements.txt
COPY clients/python /opt/uav-env/clients/python
COPY clients/python-train /opt/uav-env/clients/python-train
RUN pip install --no-cache-dir --no-deps /opt/uav-env/clients/python \
    /opt/uav-env/clients/python-train
USER 10001:10001
WORKDIR /runs
ENTRYPOINT ["uav-env-train"]
CMD ["--help"]

# ---- server: the runtime image (the default target) -----------------------------------------
FROM gcr.io/distroless/cc-debian12:nonroot AS server
COPY --from=build /out/uav-env-server /usr/local/bin/uav-env-server
# distroless' "nonroot" user; numeric so that Kubernetes' runAsNonRoot can verify it.
USER 65532:65532
# gRPC (API, health, reflection) and Prometheus metrics.
EXPOSE 50051 9090
HEALTHCHECK --interval=10s --timeout=5s --start-period=5s --retries=3 \
  CMD ["/usr/local/bin/uav-env-server", "probe", "--addr", "127.0.0.1:50051", "--timeout", "3"]
ENTRYPOINT ["/usr/local/bin/uav-env-server"]
CMD ["--host", "0.0.0.0", "--port", "50051", "--metrics-port", "9090", "--log-format", "json"]
