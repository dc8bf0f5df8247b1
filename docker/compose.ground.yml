# Ground station: the site's zenoh router, estimator, planner, logger and the mocap bridge.
#   RW_DEPLOYMENT=field-dual-quad-cable docker-compose -f docker/compose.ground.yml up -d
# Host networking: the mocap vendor protocols use multicast, and the router listens on 7447.
version: "3.8"

x-rockwalk: &rockwalk
  image: rockwalk:0.1.0
  build: {context: .., dockerfile: docker/Dockerfile}
  network_mode: host
  # SCHED_FIFO for the latency chain without root (services/sched.py, priority = "realtime")
  ulimits: {rtprio: 20}
  restart: unless-stopped
  environment:
    RW_ROUTER: tcp/127.0.0.1:7447
    RW_RUN_DIR: /var/lib/rockwalk/runs
  volumes:
    - ./runs:/var/lib/rockwalk/runs
  depends_on: [zenohd]

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    network_mode: host
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./zenoh/zenohd.json5:/etc/zenoh/zenohd.json5:ro
      - ./zenoh/users.txt:/etc/zenoh/users.txt:ro
  estimator:
    <<: *rockwalk
    command: ["service", "estimator", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-quad-cable}.toml"]
  planner:
    <<: *rockwalk
    command: ["service", "planner", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-quad-cable}.toml"]
  logger:
    <<: *rockwalk
    command: ["service", "logger", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-quad-cable}.toml"]
  mocap:
    <<: *rockwalk
    command: ["service", "mocap", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-quad-cable}.toml"]
