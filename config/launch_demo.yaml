# voxpose demo: the node suite that `voxpose demo` runs (voxpose_core/demo.py), in the format of
# voxpose launch (voxpose_ros/launch.py). The demo sets the player's `bag` and the recorder's
# `output`, starts carver, estimator and recorder, waits until they are all on the graph, then
# starts the player; it stops the suite once every frame came out as a JointState.
#   voxpose launch --config config/launch_demo.yaml   # the same suite, without that gating
stop_timeout: 10.0
env: {}
nodes:
  - name: player
    module: voxpose_ros.player
    parameters:
      bag: bags/demo_09_12.mcap
      rate: 1.0               # real time: 30 frames/s (the estimator: ~25 ms a frame)
      wait_for_subscribers: 1 # the carver on every camera, the recorder on the ground truth
      wait_topics: ["/cameras/*/silhouette", "/ground_truth/*"]
      wait_timeout: 20.0
      linger: 10.0
    restart: never
    shutdown_on_exit: true

  - name: carver
    module: voxpose_ros.carver
    parameters:
      queue_depth: 60         # covers the first carve (~1 s, lookup tables)
      summary_period: 0.0
    restart: never

  - name: estimator
    module: voxpose_ros.estimator
    parameters:
      queue_depth: 1000       # a replayed bag: estimate every frame (live: 1, the newest)
      summary_period: 0.0
    restart: never

  - name: recorder
    module: voxpose_ros.recorder
    parameters:
      output: voxpose-demo.mcap
      topics: [/voxels, /joint_states, /joints, /ground_truth/joint_states, /ground_truth/joints]
      chunk_size: 4194304
      compression: zstd
    restart: never
