# Multi-process training on one host: the memory server, the learner, actors over iceoryx2
# shared memory and actors over gRPC. From the repository root:
#   deploy/make-image.sh              # the image hec:local, built here without any registry
#   docker compose up                 # or docker-compose up; .env points both at this file
#   docker compose up --scale actor-grpc=4 --scale actor-shm=2
# Watch it: `docker compose logs -f`, `hec query stats` (the memory on 127.0.0.1:50051),
# metrics on 127.0.0.1:9101 (memory) and 127.0.0.1:9102 (learner); each actor serves its own
# on port 9103 inside the compose network.
# Configuration: HEC_CONFIG names a TOML file of hec settings (default k8s/base/hec.toml, the
# file Kubernetes' ConfigMap is made of; relative paths are from this directory), mounted
# read-only at /etc/hec/hec.toml in every container.
# No tokens and no TLS here: the ports are published on 127.0.0.1 only. For a network you do
# not trust, see docs/deploy.md.

x-hec: &hec
  image: ${HEC_IMAGE:-hec:local}
  restart: unless-stopped
  environment:
    RUST_LOG: ${RUST_LOG:-info}
  volumes:
    - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
    # iceoryx2's shared memory and its management files, shared by the memory server, the
    # learner and the shm actors (a tmpfs volume: memory, not disk).
    - iox-shm:/dev/shm
    - iox-tmp:/tmp/iceoryx2

services:
  memory:
    <<: *hec
    # Snapshots and the log of acknowledged chunks in the `data` volume: a restarted memory
    # server (crash included) has every acknowledged chunk back.
    # --shm-clients: iceoryx2 clients that may connect, one per environment of every shm
    # actor: `--scale actor-shm=S` with `--envs E` needs S × E <= 64 (raise both this and
    # the learner's to go further).
    command: ["memory-server", "--config", "/etc/hec/hec.toml", "--listen", "0.0.0.0:50051",
              "--metrics", "0.0.0.0:9101", "--shm", "--shm-clients", "64",
              "--data-dir", "/data/memory"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
      - iox-shm:/dev/shm
      - iox-tmp:/tmp/iceoryx2
      - data:/data
    ports: ["127.0.0.1:${HEC_MEMORY_PORT:-50051}:50051", "127.0.0.1:${HEC_MEMORY_METRICS_PORT:-9101}:9101"]
    # start_period: recovery (snapshot load and log replay) before failures count;
    # stop_grace_period: the final snapshot at a clean stop. Both sized from
    # `hec config --config k8s/base/hec.toml --resources` (docs/deploy.md).
    healthcheck:
      test: ["CMD", "/usr/local/bin/hec", "health", "--addr", "http://127.0.0.1:50051"]
      interval: 2s
      timeout: 3s
      retries: 30
      start_period: 120s
    stop_grace_period: 60s

  learner:
    <<: *hec
    # It publishes parameters over shared memory too (--shm): --shm-clients bounds the shm
    # actors' environments subscribing, as the memory's does.
    command: ["learner", "--config", "/etc/hec/hec.toml", "--memory", "http://memory:50051",
              "--listen", "0.0.0.0:50052", "--metrics", "0.0.0.0:9102", "--shm",
              "--shm-clients", "64",
              "--out", "/data/learner", "--checkpoint-dir", "/data/learner-checkpoints"]
    ports: ["127.0.0.1:${HEC_LEARNER_PORT:-50052}:50052", "127.0.0.1:${HEC_LEARNER_METRICS_PORT:-9102}:9102"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
      - iox-shm:/dev/shm
      - iox-tmp:/tmp/iceoryx2
      - data:/data
    depends_on:
      memory:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/usr/local/bin/hec", "health", "--addr", "http://127.0.0.1:50052"]
      interval: 2s
      timeout: 3s
      retries: 30
    stop_grace_period: 60s

  actor-shm:
    <<: *hec
    # Chunks and parameters over shared memory; the actor id from the memory over gRPC.
    command: ["actor", "--config", "/etc/hec/hec.toml", "--transport", "shm", "--params", "shm",
              "--memory", "http://memory:50051", "--envs", "2", "--metrics", "0.0.0.0:9103"]
    expose: ["9103"]
    depends_on:
      memory:
        condition: service_healthy
      learner:
        condition: service_healthy

  actor-grpc:
    <<: *hec
    command: ["actor", "--config", "/etc/hec/hec.toml", "--transport", "grpc",
              "--memory", "http://memory:50051", "--params", "http://learner:50052", "--envs", "2",
              "--metrics", "0.0.0.0:9103"]
    expose: ["9103"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
    depends_on:
      memory:
        condition: service_healthy
      learner:
        condition: service_healthy

  # --- the gym profile: Gymnasium environments through the Python actors -------------------
  # `docker compose --profile gym up` also starts a memory server and a learner of their own
  # for HEC_GYM_ENV (default CartPole-v1; any Gymnasium id the image can make) and Python
  # actors for it, beside the Four Rooms stack above. Build its image first:
  #   deploy/make-gym-image.sh          # hec-gym:local, without any registry
  # gym-config writes the resolved configuration (hec.toml with the environment's [env]
  # section, from `hec-gym configure`) into the gym volume, which the other three read.
  # Scale the Python actors with --scale actor-gym=N. The gym memory's gRPC port is published
  # on 127.0.0.1:${HEC_GYM_MEMORY_PORT:-50061}, its metrics and dashboard on
  # 127.0.0.1:${HEC_GYM_METRICS_PORT:-9111}.
  gym-config:
    image: ${HEC_GYM_IMAGE:-hec-gym:local}
    profiles: [gym]
    restart: "no"
    command: ["configure", "${HEC_GYM_ENV:-CartPole-v1}", "--config", "/etc/hec/hec.toml",
              "--out", "/gym/hec.toml"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
      - gym:/gym

  memory-gym:
    <<: *hec
    profiles: [gym]
    command: ["memory-server", "--config", "/gym/hec.toml", "--listen", "0.0.0.0:50051",
              "--metrics", "0.0.0.0:9101"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
      - gym:/gym:ro
    ports: ["127.0.0.1:${HEC_GYM_MEMORY_PORT:-50061}:50051", "127.0.0.1:${HEC_GYM_METRICS_PORT:-9111}:9101"]
    depends_on:
      gym-config:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "/usr/local/bin/hec", "health", "--addr", "http://127.0.0.1:50051"]
      interval: 2s
      timeout: 3s
      retries: 30

  learner-gym:
    <<: *hec
    profiles: [gym]
    command: ["learner", "--config", "/gym/hec.toml", "--memory", "http://memory-gym:50051",
              "--listen", "0.0.0.0:50052", "--metrics", "0.0.0.0:9102"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
      - gym:/gym:ro
    ports: ["127.0.0.1:${HEC_GYM_LEARNER_METRICS_PORT:-9112}:9102"]
    depends_on:
      memory-gym:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/usr/local/bin/hec", "health", "--addr", "http://127.0.0.1:50052"]
      interval: 2s
      timeout: 3s
      retries: 30

  actor-gym:
    image: ${HEC_GYM_IMAGE:-hec-gym:local}
    profiles: [gym]
    restart: unless-stopped
    # The actor id comes from the memory server; episodes: until stopped (a finished actor
    # is restarted).
    command: ["actor", "--env", "${HEC_GYM_ENV:-CartPole-v1}", "--config", "/gym/hec.toml",
              "--memory", "memory-gym:50051", "--params", "learner-gym:50052",
              "--episodes", "1000000000", "--wait-params-s", "60"]
    volumes:
      - ${HEC_CONFIG:-./k8s/base/hec.toml}:/etc/hec/hec.toml:ro
      - gym:/gym:ro
    depends_on:
      memory-gym:
        condition: service_healthy
      learner-gym:
        condition: service_healthy

volumes:
  gym: {}
  iox-shm:
    driver_opts: {type: tmpfs, device: tmpfs, o: "size=1g,mode=1777"}
  iox-tmp:
    driver_opts: {type: tmpfs, device: tmpfs, o: "size=64m,mode=1777"}
  data: {}
