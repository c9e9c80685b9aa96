# Import DSO's result.txt (camToWorld per frame, keyframes only by default, arbitrary scale).
# Usage: a method of endovo-evaluate, one file per test sequence at <path>/<pattern> ({sequence}: the
# sequence's name, also in string options), scored with Sim(3) unless `alignment:` says otherwise:
#   endovo-evaluate '+methods.DSO={kind: import, format: dso, path: /runs/dso, pattern: "{sequence}/result.txt"}'
# This file lists the format's options and their defaults; as a whole (path: one file) it is what
# baselines.importers.load_from_config reads.
name: dso
kind: import
format: dso
path: ???
options:
  # when DSO ran without a times.txt it wrote id * 0.1 as the time: give the image times to replace them
  frame_times: null
