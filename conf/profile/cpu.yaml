# The default: `make reproduce` on a 2-core laptop-class machine (generation takes about a minute or two).
name: cpu
render_width: 128
frame_rate: 10            # frames per second for every camera (null = the camera's own, 30-44 fps). Capsule
                          # endoscopes record at 2-35 fps; at 10 fps a frame step moves about 0.7 mm, a pixel at
                          # 64 px, where at 30 fps it is a third of a pixel (docs/data.md "Generating data")
texture_width: 1024
val_fraction: 0.17
ex_vivo:
  train_organs: 6
  test_organs: 2
  frames_per_pair: 900
phantom:
  organs: 1
  frames_per_pair: 1200
endovo:                   # EndoVO's own size at this profile (conf/model/endovo.yaml reads it; omitted: the paper's)
  lstm_hidden: 256        # not the paper's 2 x 1000: 256 units train 2.0-2.5x the pairs/s here, so 32 epochs cost
                          # about what 16 of the paper's width did, and meet every verdict on 3 seeds
                          # (docs/results.md "Training budget: what closed the gap")
train:
  image_size: [64, 64]
  window: 6
  stride: 5
  batch_size: 16
  epochs: 32              # with make reproduce's three seeds inside 90 minutes on 2 cores
                          # (docs/results.md "Training budget: what closed the gap")
  learning_rate: 3.0e-4   # Adam's initial rate; the paper's 1e-3 learned less here (docs/method.md "Training")
  windows_per_epoch: 800
  val_windows: 160
  patience: 6
  sfs_iterations: 5
evaluation:               # endovo-evaluate at this profile
  lengths_mm: [5, 10, 20, 40, 80]   # RPE path lengths (whole mm): the paper's error-vs-length curves
  orbslam3_repeats: 5     # ORB-SLAM3 runs per test sequence (conf/baseline/orbslam3.yaml repeats): median and spread
  robustness:             # make robustness (conf/robustness.yaml; under `evaluation`: no training key reads it).
                          # Sized for 30 minutes on 2 cores (docs/results.md "Robustness on the cpu profile"):
                          # 2 of the 24 test sequences, 300 frames each:
                          # a slow path ORB-SLAM3 tracks (99 % coverage as generated) and a scan path with loops
    sequences: [stomach06_misumi_v5506_slow, stomach07_naneye_scan]
    seeds: [0]            # one training seed per learned method
    frame_strides: [1, 2, 3, 5]   # 10 fps -> 5, 3.3 and 2 fps
    out_dir: results/robustness
reproduce:                # make reproduce (and the evaluation's seed list)
  seeds: [0, 1, 2]        # every learned method is trained and evaluated once per seed
  budgets:                # per-experiment training overrides on top of `train` (logged as overrides): every
                          # method gets about the same training wall-clock as realEndoVO's 32 epochs here
    googlenet: [profile.train.epochs=6]    # ~2.5x EndoVO's cost per pair on this CPU
    resnet50: [profile.train.epochs=3]     # ~5x EndoVO's cost per pair
converge:                 # make converge: every learned method trained until validation stops improving
                          # (docs/studies.md "make converge")
  seed: 0
  max_epochs: 96          # the ceiling; early stopping on the beta-free score after train.patience epochs
  experiments: [real_endovo, sim_endovo, googlenet, googlenet_grid4, resnet50]  # googlenet_grid4: the pooling hypothesis
                          # (resnet50_grid4 is the same test on ResNet50: python -m bench.studies.converge
                          # 'profile.converge.experiments=[resnet50_grid4]' '+profile.converge.epoch_ceilings.resnet50_grid4=8';
                          # left out of the cpu study for its 35 minutes, docs/results.md "make converge on the cpu profile")
  epoch_ceilings:         # lower maxima where 96 epochs would not fit a session on 2 cores (idle: GoogLeNet about
                          # 110 s an epoch, 40 pairs/s, against realEndoVO's 20 s): the table marks a method that
                          # reaches its ceiling. 16 epochs: where realEndoVO had left mean motion (score 1.69)
    googlenet: 16
    googlenet_grid4: 16
    resnet50: 8
ablation:                 # make ablation: each departure of this recipe from the paper, on its own
                          # (docs/studies.md "make ablation")
  seed: 0                 # make reproduce's seed-0 final-recipe run (same store) is reused, not trained again
  run: null               # a subset of the changes by name; null = all
  changes:                # name: {about, train: [endovo-train overrides], evaluate: {options of the method}}
    no_time_symmetric: {about: "one pass per pair at inference, as the paper (same model)", evaluate: {time_symmetric: false}}
    no_reverse: {about: "no time-reversal augmentation", train: [augment.reverse=0]}
    no_mirror: {about: "no mirroring augmentation", train: [augment.mirror=0]}
    no_window_loss: {about: "the paper's per-pair loss only, no chained-window loss", train: [loss.window_weight=0]}
    no_target_standardisation: {about: "a plain linear regressor on raw targets", train: [loss.standardize_targets=false]}
    paper_lstm_width: {about: "the paper's 2 x 1000 LSTM (about twice the training time)", train: [profile.endovo.lstm_hidden=1000]}
    paper_learning_rate: {about: "the paper's learning rate, 1e-3", train: [profile.train.learning_rate=1.0e-3]}
