"""Every topic and service name of the graph, in one place (the contract: docs/ARCHITECTURE.md).

Nodes take these as defaults and a launch file or ``--ros-args -r`` remaps them; a name is never
written as a literal elsewhere in the code.
"""

from __future__ import annotations

# The phone's sensors (the bridge publishes them; a bag plays them).
PHONE_PREFIX = "/phone/"
IMU_RAW = "/phone/imu/data_raw"
MAG = "/phone/imu/mag"
PHONE_ORIENTATION = "/phone/imu/orientation"
FIX = "/phone/fix"
FIX_SATELLITES = "/phone/fix/satellites"
CAMERA_IMAGE = "/phone/camera/image_raw"
CAMERA_IMAGE_COMPRESSED = "/phone/camera/image_raw/compressed"
CAMERA_INFO = "/phone/camera/camera_info"
# The sensor topics the graph's nodes read (what a bag player or the bridge must feed).
SENSOR_INPUTS = (
    IMU_RAW,
    MAG,
    FIX,
    FIX_SATELLITES,
    CAMERA_IMAGE,
    CAMERA_IMAGE_COMPRESSED,
    CAMERA_INFO,
)

# What the graph computes.
ORIENTATION = "/cityar/imu/data"
POSITION = "/cityar/position"
POSITION_ROOM = "/cityar/position/room"
DOORS = "/cityar/doors"
ABSOLUTE_POSE = "/cityar/absolute_pose"
TRACKED_POSE = "/cityar/tracked_pose"
CAMERA_POSE = "/cityar/camera_pose"
CAMERA_POSE_WITH_COVARIANCE = "/cityar/camera_pose_with_covariance"
OVERLAY_IMAGE = "/cityar/overlay/image_raw"
OVERLAY_IMAGE_COMPRESSED = "/cityar/overlay/image_raw/compressed"
# The selected city model as TRIANGLE_LIST markers (rviz2, Foxglove), latched.
MODEL_MARKERS = "/cityar/model/markers"
TF = "/tf"
# Every node's input counts (diagnostic_msgs/DiagnosticArray, the ROS convention).
DIAGNOSTICS = "/diagnostics"
# The fixed transforms (camera_optical → phone_imu), latched as tf2's static broadcaster does.
TF_STATIC = "/tf_static"
# The topics the graph latches (reliable, transient local): players and bridges keep them so.
LATCHED = (TF_STATIC, MODEL_MARKERS)
# The bag's time while a player plays it with --clock (nodes with use_sim_time follow it).
CLOCK = "/clock"

# Services.
STORE_PREFIX = "/cityar/store"
SELECT_SCENE = "/cityar/store/select_scene"
OBJECT_INFO = "/cityar/store/object_info"
OPENING_CORNERS = "/cityar/store/opening_corners"
TERRAIN_HEIGHT = "/cityar/store/terrain_height"
ESTIMATE_ABSOLUTE_POSE = "/cityar/estimate_absolute_pose"
PICK = "/cityar/pick"

# The simulator's ground truth (simulated bags only).
TRUTH_CAMERA_POSE = "/ground_truth/camera_pose"
TRUTH_IMU_POSE = "/ground_truth/imu_pose"
TRUTH_DOORS = "/ground_truth/doors"
