# @package _global_
# ResNet50 pose regressor: the same loss, preprocessing and data as realEndoVO, no recurrence.
defaults:
  - override /model: resnet50
experiment_name: resnet50
method: ResNet50
train_data:
  train: [phantom/train, ex_vivo/train]
  val: [ex_vivo/val]
