# 3 vehicles (ego 0, CAVs 1 and 2), each its own container and ROS domain, talking only through
# a Zenoh router. Scans come from bag_replay in each container's domain (see README), e.g.
#   docker compose run --rm ego ros2 run v2vlc_ros bag_replay --ros-args -p bag:=/data/scene.mcap ...
# Not run on the development machines (no Docker engine); mirrors `v2vlc up` (same executables).
services:
  zenoh:
    image: eclipse/zenoh:1.0.0
    command: -l tcp/0.0.0.0:7447
  ego:
    build: {context: .., dockerfile: docker/Dockerfile}
    environment: {ROLE: ego, VEHICLE_ID: "0", CAV_IDS: "['1','2']", ROS_DOMAIN_ID: "10",
                  ZENOH: "tcp/zenoh:7447", CHECKPOINT: /v2vlc/v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt}
    depends_on: [zenoh]
  cav1:
    build: {context: .., dockerfile: docker/Dockerfile}
    environment: {ROLE: cav, VEHICLE_ID: "1", EGO_ID: "0", ROS_DOMAIN_ID: "11",
                  ZENOH: "tcp/zenoh:7447", CHECKPOINT: /v2vlc/v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt}
    depends_on: [zenoh]
  cav2:
    build: {context: .., dockerfile: docker/Dockerfile}
    environment: {ROLE: cav, VEHICLE_ID: "2", EGO_ID: "0", ROS_DOMAIN_ID: "12",
                  ZENOH: "tcp/zenoh:7447", CHECKPOINT: /v2vlc/v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt}
    depends_on: [zenoh]
