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
#
#   docker compose -f deploy/compose.yaml --profile ddp up --build  # + a two-rank DD-PPO trainer
#
# The `ddp` profile adds a data-parallel run of two trainer containers (two torchrun nodes of
# one rank each, as two machines would run it): they meet at `ddp-rank0:29400` (c10d
# rendezvous hosted by rank 0's container) and split the servers and the arenas between them.
name: uav-env

x-ddp-rank: &ddp-rank
  build:
    context: ..
    dockerfile: deploy/Dockerfile
    target: trainer
  image: uav-env-trainer:local
  profiles: ["ddp"]
  depends_on:
    server:
      condition: service_healthy
  entrypoint: ["torchrun"]
  # A fresh store for each restarted group (pytorch/pytorch#135712).
  environment:
    TORCH_DISABLE_SHARE_RDZV_TCP_STORE: "1"
  command:
    - --nnodes=2
    - --nproc-per-node=1
    - --rdzv-backend=c10d
    - --rdzv-endpoint=ddp-rank0:29400
    - --rdzv-id=compose
    - --max-restarts=2
    - -m
    - uav_env_train.cli
    - --framework
    - torchrl
    - --distributed
    - --server
    - dns:///server:50051
    - --arenas
    - "96"
    - --checkpoint-every
    - "200000"
    - --out
    - /runs/compose-ddp
    - --no-progress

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

  ddp-rank0:
    <<: *ddp-rank
    expose:
      - "29400"
    # Rank 0 writes the run (checkpoints, TensorBoard, summary); the other rank writes nothing.
    volumes:
      - runs:/runs

  ddp-rank1:
    <<: *ddp-rank

volumes:
  runs: {}
