# Import DSO's result.txt (camToWorld per frame, keyframes only by default, arbitrary scale).
# baseline=dso baseline.path=/path/to/result.txt
name: dso
kind: import
format: dso
path: ???
options:
  # when DSO ran without a times.txt it wrote id * 0.1 as the time: give the image times to replace them
  frame_times: null
