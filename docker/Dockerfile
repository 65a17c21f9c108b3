# angiomesh compute-node image. Build from the repository root:
#   docker build -f docker/Dockerfile -t angiomesh .
# Stage 1 builds with the same install script as the README and CI; stage 2 carries only the
# binaries and their shared libraries. Where Docker Hub cannot be reached (an air-gapped site, or
# this project's build machines), make the two base images from Debian's mirror first:
#   docker/bootstrap-base        (debootstrap → docker import debian:bookworm, bookworm-slim)
# then build with `--network=host` if the daemon has no bridge network.
FROM debian:bookworm AS build
WORKDIR /src
COPY scripts/install-deps scripts/install-deps
RUN scripts/install-deps && rm -rf /var/lib/apt/lists/*
COPY . .
RUN cmake -S . -B /build -G Ninja -DCMAKE_BUILD_TYPE=Release -DANGIOMESH_BUILD_TESTS=OFF \
 && cmake --build /build --target angiomesh angiomesh-server

FROM debian:bookworm-slim AS runtime
COPY scripts/install-deps /usr/local/lib/angiomesh/install-deps
RUN /usr/local/lib/angiomesh/install-deps --runtime && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/angiomesh --create-home angiomesh
COPY --from=build /build/bin/angiomesh /build/bin/angiomesh-server /usr/local/bin/
RUN mkdir -p /data && chown angiomesh /data
USER angiomesh
VOLUME ["/data"]
EXPOSE 50051
# Healthy while the standard grpc.health.v1 service answers SERVING (no token needed); during a
# SIGTERM drain it answers NOT_SERVING.
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s \
  CMD ["angiomesh", "health", "--server", "127.0.0.1:50051", "--timeout", "4"]
# docker stop sends SIGTERM: the server drains (running jobs re-queued durably) and exits; give it
# at least --drain-timeout (default 10 s) with `docker stop -t` / stop_grace_period.
STOPSIGNAL SIGTERM
# Listening on 0.0.0.0 requires --tokens or TLS (see deploy/compose.yaml and docs/service.md).
CMD ["angiomesh-server", "--listen", "0.0.0.0:50051", "--data-dir", "/data", \
     "--tokens", "/run/secrets/angiomesh_tokens"]
