"""The paper's CNN pose regressors: torchvision GoogLeNet and ResNet50 on the 8-channel RGB-D pair.

As in the paper (and PoseNet), the ImageNet classifier is removed and replaced by a fully connected layer and an
affine regressor to the relative translation (3) and quaternion (4, normalised at output). The first convolution
takes the 8-channel pair (RGB + SfS depth of frames k and k+1). There is no recurrence: every pair is regressed
on its own, which is exactly what the comparison with EndoVO's LSTM is about.

The models speak EndoVO's interface (`forward(pairs (B, T, 8, H, W), state) -> (poses (B, T, 7), state)`), so the
same training loop, checkpoints and evaluation serve them; their `state` is always None.

No weights are downloaded. `weights_path` loads a torchvision checkpoint the user already has (an ImageNet
state dict for the same architecture); its first convolution, trained on 3 RGB channels, is adapted to the
8 input channels by `adapt_first_conv` (rule documented there), and its classifier is dropped.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torchvision.models import googlenet, resnet50

from endovo.models.endovo_net import FRAME_CHANNELS
from endovo.models.pose_head import PoseHead

PAIR_CHANNELS = 2 * FRAME_CHANNELS


def adapt_first_conv(rgb_weight: torch.Tensor, in_channels: int = PAIR_CHANNELS) -> torch.Tensor:
    """(out, 3, k, k) ImageNet RGB filters -> (out, 8, k, k) filters for [RGB-D of frame k, RGB-D of frame k+1].

    Rule: each frame's RGB channels get the pretrained RGB filter divided by the number of frames (2), and the
    depth channels start at zero. On a static pair (frame k == frame k+1) the first layer then responds exactly
    as the pretrained network does to that image, so the pretrained statistics (and BatchNorm) stay meaningful;
    the depth and the frame-difference filters are learned from there.
    """
    if rgb_weight.dim() != 4 or rgb_weight.shape[1] != 3:
        raise ValueError(f"expected an RGB first-convolution weight (out, 3, k, k), got {tuple(rgb_weight.shape)}")
    if in_channels % FRAME_CHANNELS != 0:
        raise ValueError(f"in_channels must be a multiple of {FRAME_CHANNELS} (RGB-D frames), got {in_channels}")
    frames = in_channels // FRAME_CHANNELS
    depth = torch.zeros_like(rgb_weight[:, :1])
    per_frame = torch.cat([rgb_weight / frames, depth], dim=1)
    return torch.cat([per_frame] * frames, dim=1)


def _load_local_state(path: str | Path) -> dict[str, torch.Tensor]:
    """A torchvision state dict from disk, loaded without unpickling arbitrary objects."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights_path: {path} does not exist (weights are never downloaded)")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"weights_path: {path} does not hold a state dict")
    return state


class PairPoseRegressor(nn.Module):
    """A backbone over single pairs + FC + affine pose regressor, batched over the window's time steps."""

    def __init__(self, backbone: nn.Module, feature_dim: int, fc_dim: int, dropout: float) -> None:
        super().__init__()
        if fc_dim < 1:
            raise ValueError(f"fc_dim must be positive, got {fc_dim}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.backbone = backbone
        self.fc = nn.Sequential(nn.Linear(feature_dim, fc_dim), nn.ReLU(inplace=True), nn.Dropout(dropout))
        self.regressor = PoseHead(fc_dim)  # EndoVO's regressor: standardised targets, unit quaternion
        self.in_channels = PAIR_CHANNELS

    def set_target_statistics(self, offset: torch.Tensor, scale: torch.Tensor) -> None:
        """The training targets' per-component mean and standard deviation (see endovo.models.pose_head)."""
        self.regressor.set_target_statistics(offset, scale)

    def forward(self, pairs: torch.Tensor, state: None = None) -> tuple[torch.Tensor, None]:
        if pairs.dim() != 5 or pairs.shape[2] != self.in_channels:
            raise ValueError(f"expected pairs of shape (B, T, {self.in_channels}, H, W), got {tuple(pairs.shape)}")
        b, t = pairs.shape[:2]
        features = self.backbone(pairs.reshape(b * t, *pairs.shape[2:]))
        return self.regressor(self.fc(torch.flatten(features, 1))).reshape(b, t, -1), None


def googlenet_pose(fc_dim: int = 1024, dropout: float = 0.5, weights_path: str | None = None) -> PairPoseRegressor:
    """torchvision GoogLeNet (no auxiliary classifiers) with an 8-channel first convolution."""
    net = googlenet(weights=None, aux_logits=False, init_weights=True, transform_input=False)
    if weights_path:
        state = {
            k: v for k, v in _load_local_state(weights_path).items() if not k.startswith(("fc.", "aux1.", "aux2."))
        }
        net.load_state_dict(state, strict=False)
    old = net.conv1.conv
    conv = nn.Conv2d(PAIR_CHANNELS, old.out_channels, old.kernel_size, old.stride, old.padding, bias=False)
    if weights_path:
        conv.weight.data.copy_(adapt_first_conv(old.weight.data))
    net.conv1.conv = conv
    feature_dim = net.fc.in_features
    net.fc = nn.Identity()
    net.dropout = nn.Identity()  # the regressor head has its own dropout
    return PairPoseRegressor(net, feature_dim, fc_dim, dropout)


def resnet50_pose(fc_dim: int = 1024, dropout: float = 0.5, weights_path: str | None = None) -> PairPoseRegressor:
    """torchvision ResNet50 with an 8-channel first convolution."""
    net = resnet50(weights=None)
    if weights_path:
        state = {k: v for k, v in _load_local_state(weights_path).items() if not k.startswith("fc.")}
        net.load_state_dict(state, strict=False)
    old = net.conv1
    conv = nn.Conv2d(PAIR_CHANNELS, old.out_channels, old.kernel_size, old.stride, old.padding, bias=False)
    if weights_path:
        conv.weight.data.copy_(adapt_first_conv(old.weight.data))
    net.conv1 = conv
    feature_dim = net.fc.in_features
    net.fc = nn.Identity()
    return PairPoseRegressor(net, feature_dim, fc_dim, dropout)
