# Import a KITTI pose file (3x4 row-major camera-to-world, one line per frame) with its times file.
# Usage: a method of endovo-evaluate, one file per test sequence at <path>/<pattern> ({sequence}: the
# sequence's name, also in string options), scored with Sim(3) unless `alignment:` says otherwise:
#   endovo-evaluate '+methods.KITTI={kind: import, format: kitti, path: /runs/kitti, pattern: "{sequence}/poses.txt", options: {times_file: "/runs/kitti/{sequence}/times.txt"}}'
# This file lists the format's options and their defaults; as a whole (path: one file) it is what
# baselines.importers.load_from_config reads.
name: kitti
kind: import
format: kitti
path: ???
options:
  times_file: ???   # one time in seconds per line, line k for pose line k (KITTI's times.txt)
