"""v2vlc_ros: ROS 2 node wrappers over the ROS-free core package v2vlc_core."""
