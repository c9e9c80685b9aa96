# torchvision GoogLeNet pose regressor (the paper's comparison): 8-channel first convolution, classifier
# replaced by a fully connected layer and an affine regressor to translation (3) + quaternion (4).
_target_: baselines.cnn_regressors.googlenet_pose
fc_dim: 1024
dropout: 0.5
weights_path: null   # a local torchvision GoogLeNet state dict (.pth); null = random init. Never downloaded.
