# Import a TUM file exported from a /lsd_slam/pose recording (evo_traj bag rec.bag /lsd_slam/pose --save_as_tum).
# Usage: a method of endovo-evaluate, one file per test sequence at <path>/<pattern> ({sequence}: the
# sequence's name, also in string options), scored with Sim(3) unless `alignment:` says otherwise:
#   endovo-evaluate '+methods.LSD-SLAM={kind: import, format: lsd_slam_tum, path: /runs/lsd, pattern: "{sequence}.tum"}'
# This file lists the format's options and their defaults; as a whole (path: one file) it is what
# baselines.importers.load_from_config reads.
name: lsd_slam_tum
kind: import
format: lsd_slam_tum
path: ???
options: {}
