# Tiny: seconds. For tests and CI.
name: smoke
frame_rate: null          # frames per second for every camera; null = each camera's own (conf/camera/)
render_width: 48          # pixels across; null = native resolution. Height follows the camera's aspect.
texture_width: 256        # lat-long texture width of each organ
val_fraction: 0.17        # of the training organs' (camera, class) sequences, held out for validation
ex_vivo:
  train_organs: 1
  test_organs: 1
  frames_per_pair: 24     # per (organ, camera) pair, split evenly over the trajectory classes
phantom:
  organs: 1
  frames_per_pair: 24
train:                    # endovo-train at this profile
  image_size: [32, 32]    # network input (H, W); every camera is resized to it
  window: 3               # frames per BPTT window (T); T-1 relative poses
  stride: 2
  batch_size: 8
  epochs: 2
  learning_rate: 3.0e-4   # as the cpu profile
  windows_per_epoch: 24   # a fresh random subset of the training windows each epoch; null = all
  val_windows: 16
  patience: 5
  sfs_iterations: 5
evaluation:               # endovo-evaluate at this profile
  lengths_mm: [1, 2, 4]   # RPE path lengths (whole mm): the paper's error-vs-length curves
  orbslam3_repeats: 2     # ORB-SLAM3 runs per test sequence (conf/baseline/orbslam3.yaml repeats): two keep tests fast
  robustness:             # make robustness at this profile (tests): one 8-frame test sequence
    sequences: [stomach01_naneye_slow]
    seeds: [0]
    frame_strides: [1, 2, 3]
    out_dir: results/robustness-smoke
reproduce:                # make reproduce (and the evaluation's seed list)
  seeds: [0]              # CI: one seed (tests override the list)
  budgets: {}              # per-experiment training overrides on top of `train`
converge:                 # make converge at this profile (tests): two methods, a low ceiling
  seed: 0
  max_epochs: 3
  experiments: [real_endovo, googlenet]
  epoch_ceilings: {}       # experiment: a lower maximum of epochs (bench/studies/converge.py)
ablation:                 # make ablation at this profile (tests): one evaluation-only and one trained change
  seed: 0
  run: null
  changes:
    no_time_symmetric: {about: "one pass per pair at inference, as the paper (same model)", evaluate: {time_symmetric: false}}
    no_mirror: {about: "no mirroring augmentation", train: [augment.mirror=0]}
