# Import LSD-SLAM's poses from a ROS 1 bag recording of /lsd_slam/pose (geometry_msgs/PoseStamped).
# baseline=lsd_slam_bag baseline.path=/path/to/recording.bag
name: lsd_slam_bag
kind: import
format: lsd_slam_bag
path: ???
options:
  topic: /lsd_slam/pose
  stamps: header              # header (the image times) or record (bag receive times, for unset headers)
  scaled_quaternions: false   # true for the older publishPose, whose quaternion norm is the Sim(3) scale
