# A SITL walk in a container, for those who have Docker: the setting's field deployment with
# the world standing in for its hardware (`rockwalk sitl`: the same file the field runs, its
# endpoints swapped for the world's emulators on the container's loopback):
#   RW_SETTING=dual-quad-cable docker-compose -f docker/compose.sitl.yml up
# The run directory (log, report, plots) lands in docker/runs/.
version: "3.8"

services:
  sitl:
    image: rockwalk:0.1.0
    build: {context: .., dockerfile: docker/Dockerfile}
    # SCHED_FIFO for the latency chain without root (services/sched.py, priority = "realtime")
    ulimits: {rtprio: 20}
    volumes:
      - ./runs:/var/lib/rockwalk/runs
    command: ["sitl", "--setting", "${RW_SETTING:-dual-quad-cable}", "--duration", "${RW_DURATION:-90}", "--out", "/var/lib/rockwalk/runs/sitl"]
