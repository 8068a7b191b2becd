#!/usr/bin/env bash
# One vehicle: its v2v_link (Zenoh client of the router at $ZENOH) and its cav_node or ego_node.
set -e
. /opt/ros/jazzy/setup.sh && . /v2vlc/install/setup.sh
# the shipped Fast DDS profile (big SHM segment, 50 ms heartbeat), as v2vlc_core.rosenv sets it here
export FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-/v2vlc/install/v2vlc_ros/share/v2vlc_ros/config/fastdds_profiles.xml}
FEAT=v2vlc_msgs/msg/FeatureMap; META=v2vlc_msgs/msg/VehicleMeta
if [ "$ROLE" = ego ]; then
  RECV=$(python3 -c "import ast,os;print('['+','.join(f\"'/cav_{c}/feature=$FEAT'\" for c in ast.literal_eval(os.environ['CAV_IDS']))+']')")
  ros2 run v2vlc_ros v2v_link --ros-args -p vehicle_id:="'$VEHICLE_ID'" -p "forward:=['/cav_$VEHICLE_ID/pose=$META']" \
    -p "receive:=$RECV" -p "connect:=['$ZENOH']" -p channel:=${CHANNEL:-ideal} &
  exec ros2 run v2vlc_ros ego_node --ros-args -p vehicle_id:="'$VEHICLE_ID'" -p "cav_ids:=$CAV_IDS" \
    -p checkpoint:=$CHECKPOINT -p deadline_s:=${DEADLINE:-0.1}
else
  ros2 run v2vlc_ros v2v_link --ros-args -p vehicle_id:="'$VEHICLE_ID'" -p "forward:=['/cav_$VEHICLE_ID/feature=$FEAT']" \
    -p "receive:=['/cav_$EGO_ID/pose=$META']" -p "connect:=['$ZENOH']" &
  exec ros2 run v2vlc_ros cav_node --ros-args -p vehicle_id:="'$VEHICLE_ID'" -p ego_id:="'$EGO_ID'" -p checkpoint:=$CHECKPOINT
fi
