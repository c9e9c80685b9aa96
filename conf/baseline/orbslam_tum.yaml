# Import an ORB-SLAM2 / ORB-SLAM3 TUM trajectory (CameraTrajectory.txt or KeyFrameTrajectory.txt):
# camera-to-world poses, seconds. Monocular runs have an arbitrary scale: score them with Sim(3).
# Usage: a method of endovo-evaluate, one file per test sequence at <path>/<pattern> ({sequence}: the
# sequence's name, also in string options), scored with Sim(3) unless `alignment:` says otherwise:
#   endovo-evaluate '+methods.ORB-SLAM2={kind: import, format: orbslam_tum, path: /runs/orbslam2, pattern: "{sequence}/CameraTrajectory.txt"}'
# This file lists the format's options and their defaults; as a whole (path: one file) it is what
# baselines.importers.load_from_config reads.
name: orbslam_tum
kind: import
format: orbslam_tum
path: ???
options: {}
