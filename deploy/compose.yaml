# One node: angiomesh-server with a persistent data volume (SQLite job store + blobs).
# Start: docker compose -f deploy/compose.yaml up -d
# Use:   angiomesh submit phantom:tree --watch -o mesh.obj --server 127.0.0.1:50051 --token "$TOKEN"
# Tokens: put "<tenant> <token>" lines into deploy/tokens.txt (at least 16 characters a token).
# The server listens on 0.0.0.0 inside the container, so it requires tokens (or TLS): it refuses
# to start on a non-loopback address without them unless --insecure is given.
services:
  angiomesh:
    image: angiomesh:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command:
      - angiomesh-server
      - --listen=0.0.0.0:50051
      - --data-dir=/data
      - --workers=2
      - --tokens=/run/secrets/angiomesh_tokens
      - --log-format=json
      - --drain-timeout=20
    ports:
      - "127.0.0.1:50051:50051"
    volumes:
      - angiomesh-data:/data
    secrets:
      - angiomesh_tokens
    # SIGTERM drains: health NOT_SERVING, running jobs re-queued durably, then exit.
    stop_signal: SIGTERM
    stop_grace_period: 30s
    restart: unless-stopped
    healthcheck:
      # grpc.health.v1 answers SERVING (see docker/Dockerfile's HEALTHCHECK).
      test: ["CMD", "angiomesh", "health", "--server", "127.0.0.1:50051", "--timeout", "4"]
      interval: 15s
      timeout: 5s
      retries: 3
    deploy:
      resources:
        limits:
          memory: 4g

volumes:
  angiomesh-data: {}

secrets:
  angiomesh_tokens:
    file: ./tokens.txt
