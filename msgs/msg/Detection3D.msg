# One 3-D bounding box, in the frame named by the enclosing array's header.

# Box centre [x, y, z] in metres.
geometry_msgs/Point center
# Box size: x = length, y = width, z = height, in metres.
geometry_msgs/Vector3 size
# Heading in radians: the box's length axis points along (cos yaw, sin yaw) in the frame's x-y plane.
float64 yaw
# Detection confidence in [0, 1]; 1.0 for ground-truth boxes.
float32 score
# Object class, e.g. "vehicle".
string class_name
# Track / actor id when known (ground truth); -1 for detections.
int64 object_id
