# endovo-generate: build the simulated datasets of a profile, or convert an external sequence (data=...).
defaults:
  - profile: cpu
  - data: sim
  - _self_

seed: 0
# Relative paths resolve from the project root, not from where the command runs.
data_root: ${oc.env:ENDOVO_DATA,data}
path: null           # source folder for data=endoslam_unity / tum_rgbd (same as data.path=)
workers: null        # processes; null = one per CPU core
progress: true
verify: false        # true: also check every sequence against the content digest in its meta.json and
                     # regenerate those that do not match (a PNG cut short, an edited ground truth)

hydra:
  run:
    dir: ${project_root:}/outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
