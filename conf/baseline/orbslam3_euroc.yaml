# Import an ORB-SLAM3 EuRoC-style trajectory (f_<name>.txt / kf_<name>.txt, nanosecond timestamps).
# Usage: a method of endovo-evaluate, one file per test sequence at <path>/<pattern> ({sequence}: the
# sequence's name, also in string options), scored with Sim(3) unless `alignment:` says otherwise:
#   endovo-evaluate '+methods.ORB-SLAM3-EuRoC={kind: import, format: orbslam3_euroc, path: /runs/orbslam3, pattern: "f_{sequence}.txt"}'
# This file lists the format's options and their defaults; as a whole (path: one file) it is what
# baselines.importers.load_from_config reads.
name: orbslam3_euroc
kind: import
format: orbslam3_euroc
path: ???
options:
  # inertial runs (IMU_MONOCULAR, IMU_STEREO, IMU_RGBD) write the IMU body pose: give T_bc (4x4, the
  # camera pose in the body frame, as in EuRoC's cam0/sensor.yaml) to get camera poses; null = camera poses
  body_to_camera: null
  # kf_*.txt of non-inertial runs from ORB-SLAM3 before v1.0 hold R_cw with the camera centre: set true
  legacy_keyframe_rotation: false
