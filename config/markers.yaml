# Parameters of the markers node (voxpose_ros/markers.py), with their defaults.
#   voxpose-markers --ros-args --params-file config/markers.yaml
# In: /joints, /ground_truth/joints (PoseArray), /voxels (VoxelGrid).
# Out: /voxpose/markers (visualization_msgs/MarkerArray): namespaces joints (green),
# ground_truth (orange): LINE_LIST bones + SPHERE_LIST joints; voxels: CUBE_LIST.
# The robot model for robot_state_publisher + /joint_states: urdf/voxpose_human.urdf.
markers:
  ros__parameters:
    line_width: 0.02       # metres
    joint_diameter: 0.06   # metres
    max_voxels: 20000      # most cubes drawn (every k-th surface voxel beyond)
    surface_only: true     # only voxels with an empty 6-neighbour
    voxel_alpha: 0.6
    lifetime: 0.0          # seconds; 0: until replaced
    queue_depth: 10
