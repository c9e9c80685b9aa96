# Import an ORB-SLAM2 / ORB-SLAM3 TUM trajectory (CameraTrajectory.txt or KeyFrameTrajectory.txt):
# camera-to-world poses, seconds. Monocular runs have an arbitrary scale: score them with Sim(3).
# baseline=orbslam_tum baseline.path=/path/to/CameraTrajectory.txt
name: orbslam_tum
kind: import
format: orbslam_tum
path: ???
options: {}
