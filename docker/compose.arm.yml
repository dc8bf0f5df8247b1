# The arm PC: one ur robot service per arm (RTDE, dashboard and script ports to each controller).
#   GROUND_STATION=10.10.0.10 docker-compose -f docker/compose.arm.yml up -d
version: "3.8"

x-arm: &arm
  image: rockwalk:0.1.0
  build: {context: .., dockerfile: docker/Dockerfile}
  network_mode: host
  # SCHED_FIFO for the latency chain without root (services/sched.py, priority = "realtime")
  ulimits: {rtprio: 20}
  restart: unless-stopped
  environment:
    RW_ROUTER: tcp/${GROUND_STATION:-10.10.0.10}:7447

services:
  arm0:
    <<: *arm
    command: ["service", "robot-arm0", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-arm-cable}.toml"]
  arm1:
    <<: *arm
    command: ["service", "robot-arm1", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-arm-cable}.toml"]
