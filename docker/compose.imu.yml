# The object's IMU host: the CAN bridge. SocketCAN lives in the host's network namespace, so the
# container shares it; a USB-slcan adapter is passed through as a device instead.
#   GROUND_STATION=10.10.0.10 docker-compose -f docker/compose.imu.yml up -d
version: "3.8"

services:
  imu:
    image: rockwalk:0.1.0
    build: {context: .., dockerfile: docker/Dockerfile}
    network_mode: host
    ulimits: {rtprio: 20}  # SCHED_FIFO without root (services/sched.py)
    restart: unless-stopped
    devices:
      - /dev/ttyACM0:/dev/ttyACM0
    environment:
      RW_ROUTER: tcp/${GROUND_STATION:-10.10.0.10}:7447
    command: ["service", "imu", "--config", "/etc/rockwalk/${RW_DEPLOYMENT:-field-dual-arm-cable}.toml"]
