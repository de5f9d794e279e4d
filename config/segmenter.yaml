# Parameters of the segmenter node (voxpose_ros/segmenter.py), with their defaults.
#   voxpose-segmenter --ros-args --params-file config/segmenter.yaml -p "cameras:=[cam0, cam1]"
# In: /cameras/<cam>/image (mono8, bgr8 or rgb8). Out: /cameras/<cam>/silhouette (mono8, same
# header). Start it with the room empty: the first background_frames images learn the room.
segmenter:
  ros__parameters:
    cameras: []              # empty: every camera of the rig (rig_file, else /rig)
    rig_file: ""             # also fixes the image sizes that are accepted
    background_frames: 30    # images of the empty room per camera
    adaptive: false          # true: follow slow lighting changes
    alpha: 0.05              # adaptive: learning rate on background pixels
    foreground_alpha: 0.002  # adaptive: learning rate on the silhouette
    thresholds: [10.0, 40.0, 45.0]  # hue, saturation, value (OpenCV units)
    k_sigma: 4.0             # per-pixel thresholds: max(thresholds, k_sigma * std)
    min_saturation: 40.0     # hue counts only where this saturated
    open_size: 3             # clean-up: opening, closing kernels (pixels)
    close_size: 7
    min_area: 500            # smallest silhouette component kept (pixels)
    keep_fraction: 0.1       # components below this fraction of the largest are dropped
    queue_depth: 30
    reliability: reliable    # or best_effort
