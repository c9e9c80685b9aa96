# Import LSD-SLAM's poses from a ROS 1 bag recording of /lsd_slam/pose (geometry_msgs/PoseStamped).
# Usage: a method of endovo-evaluate, one file per test sequence at <path>/<pattern> ({sequence}: the
# sequence's name, also in string options), scored with Sim(3) unless `alignment:` says otherwise:
#   endovo-evaluate '+methods.LSD-SLAM={kind: import, format: lsd_slam_bag, path: /runs/lsd, pattern: "{sequence}.bag"}'
# This file lists the format's options and their defaults; as a whole (path: one file) it is what
# baselines.importers.load_from_config reads.
name: lsd_slam_bag
kind: import
format: lsd_slam_bag
path: ???
options:
  topic: /lsd_slam/pose
  stamps: header              # header (the image times) or record (bag receive times, for unset headers)
  scaled_quaternions: false   # true for the older publishPose, whose quaternion norm is the Sim(3) scale
