# One shared intermediate feature tensor, sent by a CAV to the ego vehicle over the V2V link.
# The tensor is the PointPillars shared feature (after the shrink header) computed from the
# CAV's points already projected into the ego LiDAR frame, so it lies on the ego's BEV grid.

# stamp: the LiDAR scan stamp the feature was computed from (the ego matches on it);
# frame_id: the ego LiDAR frame the feature grid is expressed in, e.g. "ego_lidar".
std_msgs/Header header
# Id of the vehicle that computed and sent this feature (the OPV2V CAV id as a string).
string sender_id
# Id of the ego vehicle whose pose and grid the feature was computed for.
string ego_id
# Per-sender message counter, +1 per published feature; lets the receiver spot gaps and replays.
uint32 seq
# The sender's epoch / session id: random per node start (never 0 from a node), so a restarted
# sender (seq from 0 again) is a new session, not a replay. The receiver's seq history is per epoch.
uint32 epoch
# Element type of the decoded tensor: "float32", "float16" or "uint8".
string dtype
# Shape of the decoded tensor, channels first: [C, H, W] (e.g. [256, 50, 176] at paper scale).
uint32[] shape
# Name of the payload encoding: "raw" (little-endian dtype bytes), "fp16", "int8" or "zlib+<codec>".
string codec
# The codec's parameters as a JSON object (e.g. {"scale": 0.12, "offset": 0.0} for int8).
string codec_params
# The encoded tensor bytes.
uint8[] data
# Byte ranges of `data` lost on the link, as flattened [start, end) pairs; empty when complete.
# Set by the packet-level channel when it delivers a message with missing fragments.
uint32[] missing_ranges
# Sender's LiDAR pose in the world at the scan stamp (ROS right-handed convention, see README).
geometry_msgs/Pose sender_pose
# Authentication (v2vlc_core.security.auth; empty when the sender does not sign):
# BLAKE2b-128 digest of each 512-byte chunk of `data` as sent (16 bytes per chunk); a chunk lost
# or changed on the way no longer matches its digest and is erased by the receiver.
uint8[] chunk_digests
# Ed25519 signature (64 bytes) of the canonical bytes of the header stamp and frame, ids, seq,
# epoch, dtype, shape, codec, codec_params, the size of `data` and `chunk_digests`.
uint8[] signature
