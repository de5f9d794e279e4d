# Parameters of the estimator node (voxpose_ros/estimator.py), with their defaults.
#   voxpose-estimator --ros-args --params-file config/estimator.yaml
# In: /voxels (voxpose_msgs/msg/VoxelGrid).
# Out: /joint_states (sensor_msgs/JointState, 42 names), /joints (geometry_msgs/PoseArray,
# world), both stamped with the grid's capture stamp; /voxpose/status (std_msgs/String, JSON).
estimator:
  ros__parameters:
    model: ""               # a model file (.npz); empty: the bundled default model
                            # (bundled too: voxpose_core/data/models/accurate.npz, a larger
                            # first stage without a second, 0.9 deg less accurate; kmeans.npz,
                            # the baseline)
    queue_depth: 32         # grids waiting; when full the oldest is skipped (counted): absorbs
                            # the carver's start-up burst (0.3-0.6 s measured) without a loss
    recarve: auto           # auto: grids of a rig with more cameras than the model's training
                            # rig are carved again through that rig (8 cameras: +16 % -> +7-9 %
                            # error against the training rig; 2-4 ms a frame); always; never
    refine: auto            # auto: the model's second stage corrects each pose from the hull
                            # along its estimated bones (the bundled default has one: 7.37 ->
                            # 6.25 deg, +5 ms a frame; docs/RESULTS.md, Refinement); never:
                            # the first stage alone
    reliability: reliable   # or best_effort, for a best-effort carver
    rig_file: ""            # the rig the grids come from (for recarve); empty: the latched /rig
    status_period: 1.0      # seconds between /voxpose/status messages
    summary_period: 10.0    # seconds between summary log lines (0: only at shutdown)
    threads: 1              # threads describing a frame (3DSC blocks); 2 where cores are spare
    turns: 0                # quarter-turn hypotheses per frame (1, 2, 4; 0: the model's, 1):
                            # 2 and 4 are more accurate (docs/RESULTS.md), +7 / +31 ms a frame
