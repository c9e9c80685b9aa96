# The paper's scale: 5 + 5 pig stomachs x 4 cameras x 2000 frames, 10000 phantom frames per camera, native size.
name: paper
frame_rate: null          # frames per second for every camera; null = each camera's own (conf/camera/)
render_width: null
texture_width: 4096
val_fraction: 0.1
ex_vivo:
  train_organs: 5
  test_organs: 5
  frames_per_pair: 2000
phantom:
  organs: 1
  frames_per_pair: 10000
train:
  image_size: [128, 128]
  window: 11
  stride: 10
  batch_size: 32
  epochs: 200             # the paper's
  learning_rate: 1.0e-3   # the paper's initial learning rate
  windows_per_epoch: null
  val_windows: null
  patience: 20
  sfs_iterations: 5
evaluation:               # endovo-evaluate at this profile
  lengths_mm: [10, 20, 50, 100, 200, 400]   # RPE path lengths (whole mm): the paper's error-vs-length curves
  orbslam3_repeats: 5     # ORB-SLAM3 runs per test sequence (conf/baseline/orbslam3.yaml repeats): median and spread
  robustness:             # make robustness at this profile: every test sequence, every seed
    sequences: null       # null = all
    seeds: ${profile.reproduce.seeds}
    frame_strides: [1, 3, 6, 15]  # the cameras' 30 fps -> 10, 5 and 2 fps (NanEye's 44 -> 14.7, 7.3, 2.9)
    out_dir: results/robustness-paper
reproduce:                # make reproduce (and the evaluation's seed list)
  seeds: [0, 1, 2]
  budgets: {}              # per-experiment training overrides on top of `train`
converge:                 # make converge: every learned method trained until validation stops improving
                          # (docs/studies.md "make converge")
  seed: 0
  max_epochs: 96
  experiments: [real_endovo, sim_endovo, googlenet, resnet50]
  epoch_ceilings: {}       # experiment: a lower maximum of epochs (bench/studies/converge.py)
ablation:                 # make ablation: the suite-wide departures from the paper, each on its own
                          # (docs/studies.md "make ablation")
  seed: 0
  run: null
  changes:
    no_time_symmetric: {about: "one pass per pair at inference, as the paper (same model)", evaluate: {time_symmetric: false}}
    no_reverse: {about: "no time-reversal augmentation", train: [augment.reverse=0]}
    no_mirror: {about: "no mirroring augmentation", train: [augment.mirror=0]}
    no_window_loss: {about: "the paper's per-pair loss only, no chained-window loss", train: [loss.window_weight=0]}
    no_target_standardisation: {about: "a plain linear regressor on raw targets", train: [loss.standardize_targets=false]}
