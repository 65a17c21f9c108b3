# angiomesh compute-node image. Build from the repository root:
#   docker build -f docker/Dockerfile -t angiomesh .
# Stage 1 builds with the same install script as the README and CI; stage 2 carries only the
# binaries and their shared libraries.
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
# The port accepts connections (the image ships no gRPC health probe; load balancers can use the
# standard grpc.health.v1 service the server exposes).
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s \
  CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/50051"]
# Listening on 0.0.0.0 requires --tokens or TLS (see deploy/compose.yaml and docs/service.md).
CMD ["angiomesh-server", "--listen", "0.0.0.0:50051", "--data-dir", "/data", \
     "--tokens", "/run/secrets/angiomesh_tokens"]
