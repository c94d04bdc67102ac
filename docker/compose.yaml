# AR3L stack: the reward server and a labeler pulling its queries (the scripted RingWorld teacher
# by default, or a VLM). From the repository root:
#
#   docker compose -f docker/compose.yaml up -d                # or: podman-compose -f ...
#   docker compose -f docker/compose.yaml --profile demo up    # + the demo trainer
#   podman-compose -f docker/compose.yaml up -d demo-trainer   # podman-compose 1.0.x has no
#                                                              # profiles: name the service
#
# Configuration comes from the environment (or docker/.env, gitignored), see docker/README.md:
#   AR3L_LABEL_BACKEND=scripted|gemini|openai|anthropic   AR3L_LABEL_MODEL=...
#   GEMINI_API_KEY / OPENAI_API_KEY / ANTHROPIC_API_KEY, or AR3L_VLM_API_KEY_FILE=path (a secret)
#   AR3L_SCRIPTED_CYCLIC_PERIOD=12   AR3L_REWARD_PORT=50051   AR3L_LABELER_PORT=50061 ...
# The images carry no keys; a key reaches the labeler only through these at `up` time.

services:
  reward-server:
    image: ar3l-reward-server:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: reward-server
    command: ["--listen", "0.0.0.0:50051", "--db", "/data/ar3l.db",
              "--metrics-listen", "0.0.0.0:9464"]
    environment:
      # A bearer token required on every RPC but health (unset: none). Pass-through.
      - AR3L_AUTH_TOKEN
    ports:
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_REWARD_PORT:-50051}:50051"
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_REWARD_METRICS_PORT:-9464}:9464"
    volumes:
      - reward-data:/data
    restart: unless-stopped
    stop_grace_period: 30s   # SIGTERM: drain, checkpoint every session
    healthcheck:
      test: ["CMD-SHELL", "ar3l-health-probe 127.0.0.1:50051 ar3l.v1.RewardService -q"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

  labeler:
    image: ar3l-labeler:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: labeler
    depends_on:
      reward-server:
        condition: service_healthy
    environment:
      # Everything docker/labeler-entrypoint.sh reads; the optional ones pass through.
      AR3L_REWARD_SERVER: reward-server:50051
      AR3L_LABELER_LISTEN: 0.0.0.0:50061
      AR3L_LABELER_METRICS_LISTEN: 0.0.0.0:9465
      AR3L_LABEL_BACKEND: ${AR3L_LABEL_BACKEND:-scripted}
      AR3L_SCRIPTED_CYCLIC_PERIOD: ${AR3L_SCRIPTED_CYCLIC_PERIOD:-12}
      AR3L_VLM_API_KEY_FILE: /run/secrets/vlm_api_key
      AR3L_LABEL_MODEL:
      AR3L_LABEL_BASE_URL:
      AR3L_LABEL_PROMPT:
      AR3L_LABELER_ARGS:
      AR3L_AUTH_TOKEN:
      GEMINI_API_KEY:
      OPENAI_API_KEY:
      ANTHROPIC_API_KEY:
    secrets:
      - vlm_api_key
    ports:
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_LABELER_PORT:-50061}:50061"
      - "${AR3L_BIND:-127.0.0.1}:${AR3L_LABELER_METRICS_PORT:-9465}:9465"
    volumes:
      - labeler-data:/data
    restart: unless-stopped
    stop_grace_period: 30s   # SIGTERM: stop leasing, give leased queries back
    healthcheck:
      test: ["CMD-SHELL", "ar3l-health-probe 127.0.0.1:50061 ar3l.v1.LabelerService -q"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

  # RingWorld demo trainer (profile demo): the C++ ar3l-cpp-trainer steps RingWorld envs through
  # a RewardStream and labels the queries itself (the scripted teacher); the labeler above
  # labels the same session's queries too. examples/ringworld/run_demo.py starts its own
  # server and labeler and takes no external address yet, so it is not used here.
  demo-trainer:
    image: ar3l-cpp-trainer:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: cpp-trainer
    profiles: [demo]
    depends_on:
      reward-server:
        condition: service_healthy
    command: ["reward-server:50051", "--steps", "${AR3L_DEMO_STEPS:-2000}",
              "--envs", "${AR3L_DEMO_ENVS:-4}"]
    environment:
      - AR3L_AUTH_TOKEN
    restart: "no"

volumes:
  reward-data:
  labeler-data:

secrets:
  vlm_api_key:
    # A file whose first line is the key (readable by uid 10001 in the container); the default
    # /dev/null means "none": the key then comes from GEMINI_API_KEY / OPENAI_API_KEY / ...
    file: ${AR3L_VLM_API_KEY_FILE:-/dev/null}
