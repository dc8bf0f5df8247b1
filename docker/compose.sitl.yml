# The whole SITL in containers, one container per service, for those who have Docker:
#   RW_SETTING=single-arm-caging docker-compose -f docker/compose.sitl.yml up
# then `docker-compose -f docker/compose.sitl.yml exec planner rockwalk ctl start`.
# Same services and deployment files as `rockwalk sitl` (services/configs/); only the router
# endpoint differs (the router container listens on all of its interfaces).
version: "3.8"

x-svc: &svc
  image: rockwalk:0.1.0
  build: {context: .., dockerfile: docker/Dockerfile}
  restart: unless-stopped
  # SCHED_FIFO for the latency chain without root (services/sched.py, priority = "realtime")
  ulimits: {rtprio: 20}
  environment:
    RW_ROUTER: tcp/router:7447
    RW_RUN_DIR: /var/lib/rockwalk/runs
  volumes:
    - ./runs:/var/lib/rockwalk/runs
  depends_on: [router]

services:
  router:
    <<: *svc
    environment:
      RW_ROUTER: tcp/0.0.0.0:7447
    depends_on: []
    command: ["service", "router", "--config", "/etc/rockwalk/sitl/${RW_SETTING:-single-arm-caging}.toml"]
  sim:
    <<: *svc
    command: ["service", "sim", "--config", "/etc/rockwalk/sitl/${RW_SETTING:-single-arm-caging}.toml"]
  estimator:
    <<: *svc
    command: ["service", "estimator", "--config", "/etc/rockwalk/sitl/${RW_SETTING:-single-arm-caging}.toml"]
  planner:
    <<: *svc
    command: ["service", "planner", "--config", "/etc/rockwalk/sitl/${RW_SETTING:-single-arm-caging}.toml"]
  robot-arm0:
    <<: *svc
    command: ["service", "robot-arm0", "--config", "/etc/rockwalk/sitl/${RW_SETTING:-single-arm-caging}.toml"]
  logger:
    <<: *svc
    command: ["service", "logger", "--config", "/etc/rockwalk/sitl/${RW_SETTING:-single-arm-caging}.toml"]
