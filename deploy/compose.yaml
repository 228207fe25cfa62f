# Several uav-env servers and one trainer that spreads its arenas over all of them.
#
#   docker compose -f deploy/compose.yaml up --build                # 3 servers + the trainer
#   docker compose -f deploy/compose.yaml up --build --scale server=5
#
# The trainer reaches the servers through Compose's DNS: the service name `server` resolves to
# every replica's address, and the client's `dns:///server:50051` target opens one connection
# per address and pins one session to each (session state lives on the server that created it,
# so the calls of one session must never be balanced across replicas). Repeating
# `--server host:port` works the same way with explicit addresses.
name: uav-env

services:
  server:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      target: server
    image: uav-env-server:local
    command:
      - --host
      - 0.0.0.0
      - --port
      - "50051"
      - --metrics-port
      - "9090"
      - --log-format
      - json
      - --threads
      - "2"
    expose:
      - "50051"
      - "9090"
    deploy:
      replicas: 3
      resources:
        limits:
          cpus: "2"
          memory: 2g
    healthcheck:
      test: ["CMD", "/usr/local/bin/uav-env-server", "probe", "--addr", "127.0.0.1:50051"]
      interval: 5s
      timeout: 4s
      retries: 5
      start_period: 5s
    # SIGTERM: health turns NOT_SERVING, in-flight steps finish, streams end with UNAVAILABLE.
    stop_grace_period: 30s
    restart: unless-stopped

  trainer:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      target: trainer
    image: uav-env-trainer:local
    depends_on:
      server:
        condition: service_healthy
    command:
      - --server
      - dns:///server:50051
      - --arenas
      - "96"
      - --out
      - /runs/compose
      - --no-progress
    volumes:
      - runs:/runs

volumes:
  runs: {}
