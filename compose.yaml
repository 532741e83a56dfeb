# The langcost service stack.
#   docker compose up --build      containers, the router published on 127.0.0.1:7447
#   langcost up                    the same services as local processes (endpoints rewritten to loopback)
#   http://127.0.0.1:8700/         the viewer: every env live, and a box to say a correction
# Every LC_* variable maps onto a field of a typed config (docs/protocol.md has the table).
# Camera, observation and state streams keep only the latest message per env (*_QUEUE: "1");
# language costs are queued (LC_CONTROL_LCOST_QUEUE) because each one is a distinct correction.
name: langcost

x-image: &image
  build: .
  image: langcost:latest
  # a service that exits non-zero or is killed is started again; `langcost up` does the same with a
  # back-off and stops the stack on a crash loop (LC_RESTART_*: docs/stack.md#faults)
  restart: on-failure

services:
  router:
    <<: *image
    command: ["langcost", "router"]
    environment:
      LC_ZENOH_LISTEN: "tcp/0.0.0.0:7447"
      # LC_ZENOH_DICTIONARY_FILE: /run/secrets/zenoh-users   # user:password lines, for auth across machines
    ports:
      - "127.0.0.1:7447:7447"
    healthcheck:
      test: ["CMD", "lc-client", "--connect", "tcp/127.0.0.1:7447", "alive", "router"]
      interval: 2s
      timeout: 5s
      retries: 30

  sim:
    <<: *image
    command: ["langcost", "sim"]
    environment:
      LC_ZENOH_CONNECT: "tcp/router:7447"
      LC_SIM_WORLD: "2d"
      LC_SIM_ENVS: "4"
      LC_SIM_SEED: "0"
      LC_SIM_RATE_HZ: "0"
      LC_SIM_CAMERA_EVERY: "0"  # frames on a reset or a capture only: a scene's objects do not move
      LC_SIM_REST_STATE_EVERY: "10"
      LC_SIM_WATCHDOG_TICKS: "5"
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "lc-client", "alive", "sim"]
      interval: 2s
      timeout: 5s
      retries: 60

  perception:
    <<: *image
    command: ["langcost", "perception"]
    environment:
      LC_ZENOH_CONNECT: "tcp/router:7447"
      LC_PERCEPTION_HEIGHT_THRESHOLD_M: "0.02"
      LC_PERCEPTION_ARM: "point"  # "franka" when the sim runs LC_SIM_WORLD "franka" (langcost up --world sets both)
      LC_PERCEPTION_CAMERA_QUEUE: "1"
    depends_on:
      router: {condition: service_healthy}
      sim: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "lc-client", "alive", "perception"]
      interval: 2s
      timeout: 5s
      retries: 60

  inference:
    <<: *image
    command: ["langcost", "inference"]
    environment:
      LC_ZENOH_CONNECT: "tcp/router:7447"
      LC_INFERENCE_WORLD: "2d"  # "franka" when the sim runs LC_SIM_WORLD "franka": the model shipped for its camera
      LC_INFERENCE_THREADS: "1"  # 2 threads oversubscribe a 2-core machine shared with control and sim
      LC_INFERENCE_COST_PX: "128"
      LC_INFERENCE_BATCH_WINDOW_MS: "3"
      LC_INFERENCE_OBSERVATION_QUEUE: "1"
    depends_on:
      router: {condition: service_healthy}
      perception: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "lc-client", "alive", "inference"]
      interval: 2s
      timeout: 5s
      retries: 60

  control:
    <<: *image
    command: ["langcost", "control"]
    environment:
      LC_ZENOH_CONNECT: "tcp/router:7447"
      LC_CONTROL_MAP_PX: "128"
      LC_CONTROL_THREADS: "1"
      LC_CONTROL_OBSERVATION_QUEUE: "1"
      LC_CONTROL_LCOST_QUEUE: "16"
      LC_PLANNER_PARTICLES: "500"
      LC_PLANNER_FUSED: "1"  # rollout and cost in one compiled pass (planner/fused.py); 0: the tensor reference
      LC_CONTROL_STATE_DIR: /var/lib/langcost/control  # corrections and task goals survive a restart
    volumes:
      - control-state:/var/lib/langcost/control
    depends_on:
      router: {condition: service_healthy}
      sim: {condition: service_healthy}
      perception: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "lc-client", "alive", "control"]
      interval: 2s
      timeout: 5s
      retries: 60

  viewer:
    <<: *image
    command: ["langcost", "viewer"]
    environment:
      LC_ZENOH_CONNECT: "tcp/router:7447"
      LC_VIEWER_HOST: "0.0.0.0"  # inside the container; published on the host's loopback only (langcost up: 127.0.0.1)
      LC_VIEWER_PORT: "8700"
    ports:
      - "127.0.0.1:8700:8700"
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "lc-client", "alive", "viewer"]
      interval: 2s
      timeout: 5s
      retries: 30

volumes:
  control-state: {}
