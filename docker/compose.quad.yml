# One quadrotor's companion computer: its px4 robot service, MAVLink to the flight controller
# on the serial port (or udp, per the deployment file).
#   ROBOT=quad0 GROUND_STATION=10.10.0.10 docker-compose -f docker/compose.quad.yml up -d
version: "3.8"

services:
  robot:
    image: rockwalk:0.1.0
    build: {context: .., dockerfile: docker/Dockerfile}
    network_mode: host
    ulimits: {rtprio: 20}  # SCHED_FIFO without root (services/sched.py)
    restart: unless-stopped
    devices:
      - /dev/ttyAMA0:/dev/ttyAMA0
    environment:
      RW_ROUTER: tcp/${GROUND_STATION:-10.10.0.10}:7447
    command: ["service", "robot-${ROBOT:-quad0}", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-quad-cable}.toml"]
