"""The ROS message types of the graph by name (``pkg/msg/Type``), the one place they are written:
topic specs ("topic=pkg/msg/Type"), the scene bag's schemas, the link's channel types. Plain
strings, so that importing them loads nothing (``v2vlc --help`` stays fast)."""

FEATURE_MAP = "v2vlc_msgs/msg/FeatureMap"
VEHICLE_META = "v2vlc_msgs/msg/VehicleMeta"
DETECTIONS = "v2vlc_msgs/msg/Detection3DArray"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
MARKERS = "visualization_msgs/msg/MarkerArray"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
CLOCK = "rosgraph_msgs/msg/Clock"
