# @package _global_
# GoogLeNet pose regressor: the same loss, preprocessing and data as realEndoVO, no recurrence.
defaults:
  - override /model: googlenet
experiment_name: googlenet
method: GoogLeNet
train_data:
  train: [phantom/train, ex_vivo/train]
  val: [ex_vivo/val]
