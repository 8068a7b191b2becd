# The detections of one cooperative frame, published by the ego node (also used for ground truth
# in scene bags).

# stamp: the ego scan stamp these boxes are for; frame_id: the ego LiDAR frame (coordinates as in
# the scene files' point clouds, see README).
std_msgs/Header header
# The boxes.
Detection3D[] detections
# Id of the ego vehicle.
string ego_id
# Ids of the vehicles whose features were fused into this result, ego first.
string[] fused_vehicle_ids
# Ids of the CAVs that were expected but missing or late at the deadline.
string[] missing_vehicle_ids
