# Parameters of the carver node (voxpose_ros/carver.py), with their defaults.
#   voxpose-carver --ros-args --params-file config/carver.yaml
# In: /rig (latched, unless rig_file), /cameras/<cam>/silhouette (mono8) for every rig camera.
# Out: /voxels (voxpose_msgs/msg/VoxelGrid), /voxpose/status (std_msgs/String, JSON).
carver:
  ros__parameters:
    rig_file: ""            # a voxpose-rig/1 file; empty: the rig on /rig
    slop_ms: 1.0            # largest stamp difference within one frame
    timeout_ms: 200.0       # an incomplete frame is closed this long after its first image
    min_views: 0            # k of n: carve frames with >= k cameras; 0: all cameras needed
    outside: carve          # a voxel outside a camera's image: carve or keep
    queue_depth: 60         # per-camera depth: the first carve takes ~1 s (LUTs), 30 Hz goes on
    reliability: reliable   # or best_effort, for best-effort camera drivers
    poll_ms: 20.0           # timer closing timed-out frames
    status_period: 1.0      # seconds between /voxpose/status messages
    summary_period: 10.0    # seconds between summary log lines (0: only at shutdown)
    stale_frames: 5         # a camera missing from this many frames in a row: reported
    carve_on_arrival: true  # carve each image as it arrives; false: whole frames once complete
