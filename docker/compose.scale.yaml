# The scaled AR3L stack (docs/scaling.md): three reward-server replicas, each with its own
# volume and database, behind nginx routing every call about a session to the replica that
# owns it (split_clients on the ar3l-session-id metadata, docker/scale/nginx.conf.in), and one
# labeler pulling queries from all three replicas directly. From the repository root, with the
# images of docker/Dockerfile (scripts/container-test builds reward-server and labeler; the
# target proxy is the nginx image):
#
#   podman-compose -f docker/compose.scale.yaml up -d     # or: docker compose -f ...
#
# Trainers connect to the proxy (AR3L_BIND:AR3L_SCALE_PORT, default 127.0.0.1:50051) and must
# name their sessions in the client (the Python and C++ clients do when given no id). The
# replicas' own ports (AR3L_SCALE_PORT_0..2, default 50052-50054; metrics AR3L_SCALE_METRICS_PORT_0..2,
# default 9470-9472) are published for the per-replica view of ListSessions and GetStats, and
# for `make scale-test` (scripts/scale-test), which runs this stack.
#
# docker/scale/nginx-compose.conf is docker/scale/render-proxy-config's output for the names
# below (tests/python/test_scale_config.py keeps it so). Adding a replica means a new service
# here, a new name there, a new --reward-server for the labeler, and remapping sessions
# (docs/scaling.md, "Changing the replica count").

x-reward-server: &reward-server
  image: ar3l-reward-server:latest
  command: ["--listen", "0.0.0.0:50051", "--db", "/data/ar3l.db",
            "--metrics-listen", "0.0.0.0:9464"]
  environment:
    - AR3L_AUTH_TOKEN
  restart: unless-stopped
  stop_grace_period: 30s
  healthcheck:
    test: ["CMD-SHELL", "ar3l-health-probe 127.0.0.1:50051 ar3l.v1.RewardService -q"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 30s

services:
  reward-0:
    <<: *reward-server
    ports:
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_PORT_0:-50052}:50051"
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_METRICS_PORT_0:-9470}:9464"
    volumes:
      - reward-data-0:/data
  reward-1:
    <<: *reward-server
    ports:
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_PORT_1:-50053}:50051"
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_METRICS_PORT_1:-9471}:9464"
    volumes:
      - reward-data-1:/data
  reward-2:
    <<: *reward-server
    ports:
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_PORT_2:-50054}:50051"
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_METRICS_PORT_2:-9472}:9464"
    volumes:
      - reward-data-2:/data

  proxy:
    image: ar3l-proxy:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: proxy
    ports:
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_SCALE_PORT:-50051}:50051"
    restart: unless-stopped

  labeler:
    image: ar3l-labeler:latest
    depends_on: [reward-0, reward-1, reward-2]
    # Direct to each replica: a lease and its label go to the database that holds the query.
    command: ["serve", "--reward-server", "reward-0:50051", "--reward-server", "reward-1:50051",
              "--reward-server", "reward-2:50051", "--backend", "scripted",
              "--scripted-cyclic-period", "${AR3L_SCRIPTED_CYCLIC_PERIOD:-12}",
              "--listen", "0.0.0.0:50061", "--metrics-listen", "0.0.0.0:9465",
              "--db", "/data/ar3l-labeler.db", "--lease-wait-ms", "500"]
    environment:
      - AR3L_AUTH_TOKEN
    volumes:
      - labeler-data:/data
    restart: unless-stopped
    stop_grace_period: 30s

volumes:
  reward-data-0:
  reward-data-1:
  reward-data-2:
  labeler-data:
