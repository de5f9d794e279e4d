# Parameters of the recorder node (voxpose_ros/recorder.py), with their defaults.
#   voxpose-recorder --ros-args --params-file config/recorder.yaml
recorder:
  ros__parameters:
    output: voxpose-recording.mcap   # overwritten
    topics: []                       # empty: every contract topic (cameras as they appear)
    chunk_size: 4194304              # uncompressed bytes per chunk; a SIGKILL loses at most one
    compression: zstd                # zstd, lz4 or none
    reliability: reliable            # best_effort to record best-effort publishers
    qos_depth: 100
    discovery_period: 0.5            # seconds between looks at the graph
    rig_file: ""                     # a rig file to attach; else the latched /rig topic's
