# Parameters of the player node (voxpose_ros/player.py), with their defaults.
#   voxpose-player --ros-args --params-file config/player.yaml -p bag:=B.mcap
player:
  ros__parameters:
    bag: ""                  # required: the MCAP bag to play
    rate: 1.0                # factor on the recorded timing; 0: as fast as possible
    loop: false
    topics: []               # empty: every topic of the bag
    start_delay: 0.0         # seconds
    wait_for_subscribers: 0  # wait for this many subscribers on every topic before playing
    wait_timeout: 10.0       # seconds, then play anyway
    wait_topics: []          # glob patterns of the topics to wait for; empty: all
    qos_depth: 100
    linger: 5.0              # at the end, longest wait for acknowledgements, seconds
