# V2V metadata sharing: a vehicle's LiDAR pose at a scan stamp, broadcast so that every CAV can
# project its points into the ego frame before feature extraction (the paper's Eq. 1).

# stamp: the scan stamp this pose belongs to; frame_id: "world".
std_msgs/Header header
# Id of the vehicle this pose belongs to (the OPV2V CAV id as a string).
string vehicle_id
# True when this vehicle is the ego (the one whose frame the cooperative grid uses).
bool is_ego
# LiDAR pose as stored in OPV2V: [x, y, z, roll, yaw, pitch], metres and DEGREES, CARLA world
# frame (left-handed: x forward, y right, z up). This is the exact value the core uses.
float64[6] lidar_pose
# The same pose converted to ROS (right-handed, y mirrored) for viewers such as Foxglove.
geometry_msgs/Pose pose
# The vehicle's own pose as stored in OPV2V (`true_ego_pos`, the same convention as lidar_pose):
# the origin of its `cav_<id>_base_link` frame, the parent of its LiDAR frame on /tf (the
# LiDAR pose where a scene has no true_ego_pos).
float64[6] true_ego_pos
