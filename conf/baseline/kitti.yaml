# Import a KITTI pose file (3x4 row-major camera-to-world, one line per frame) with its times file.
# baseline=kitti baseline.path=/path/to/CameraTrajectory.txt baseline.options.times_file=/path/to/times.txt
name: kitti
kind: import
format: kitti
path: ???
options:
  times_file: ???   # one time in seconds per line, line k for pose line k (KITTI's times.txt)
