# voxpose launch: the live node suite as separate processes (voxpose_ros/launch.py).
#   voxpose launch [--config this.yaml]
# Relative paths are relative to the directory voxpose launch runs in.
stop_timeout: 10.0            # seconds each node gets to exit after SIGINT, then SIGKILL
env:                          # for every node (FASTDDS_DEFAULT_PROFILES_FILE is set for you)
  OPENBLAS_NUM_THREADS: "1"   # on 2 cores a BLAS thread pool per node is 3x slower
nodes:
  # Replays a bag: silhouettes, camera info, ground truth, and the rig on the latched /rig.
  - name: player
    module: voxpose_ros.player
    parameters:
      bag: bags/demo_09_12.mcap
      rate: 1.0
      loop: false
      wait_for_subscribers: 1 # start once the carver listens to every camera
      wait_topics: ["/cameras/*/silhouette"]
      wait_timeout: 15.0
      start_delay: 1.0        # let the other nodes finish starting
    restart: never
    shutdown_on_exit: true    # bag done: stop the suite (upstream first, so it drains)

  # Shape from silhouette: /cameras/*/silhouette + /rig -> /voxels.
  - name: carver
    module: voxpose_ros.carver
    restart: on-failure
    max_restarts: 3

  # 3DSC -> MPPCA -> MVRVM: /voxels -> /joint_states, /joints.
  - name: estimator
    module: voxpose_ros.estimator
    restart: on-failure
    max_restarts: 3

  # Records the output topics (and what else is listed) to MCAP.
  - name: recorder
    module: voxpose_ros.recorder
    parameters:
      output: voxpose-launch.mcap
      topics: [/voxels, /joint_states, /joints, /ground_truth/joint_states, /ground_truth/joints]
      chunk_size: 4194304
      compression: zstd
    restart: never
