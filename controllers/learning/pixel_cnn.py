"""The image encoder of a pixel policy (``--preprocessing pixels-v1``): a small convolutional network.

:class:`SmallCNN` is NatureCNN (Mnih et al. 2015, the DQN encoder; SB3's ``NatureCNN``) with its third
convolution dropped and half the channels: ``conv 16 8x8 /4 -> conv 32 4x4 /2 -> linear 128``, ReLU after
each, on the (6, 84, 84) input of :func:`controllers.learning.policy_input.pixel_input` (SB3 divides the
uint8 image by 255 first). On one CPU thread its forward and backward pass costs about half of
NatureCNN's (docs/learning.md, "From pixels"), and PPO on one core is bound by it.
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, NatureCNN
from torch import nn

__all__ = ["SmallCNN", "CNNS"]


class SmallCNN(BaseFeaturesExtractor):
    """``conv 16 8x8 /4 -> conv 32 4x4 /2 -> linear features_dim`` (ReLU each) on a channel-first uint8 image."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 128):
        super().__init__(observation_space, features_dim)
        c = observation_space.shape[0]
        self.cnn = nn.Sequential(nn.Conv2d(c, 16, 8, stride=4), nn.ReLU(), nn.Conv2d(16, 32, 4, stride=2), nn.ReLU(),
                                 nn.Flatten())
        with torch.no_grad():  # the flattened size for this image size
            n = self.cnn(torch.zeros((1, *observation_space.shape))).shape[1]
        self.linear = nn.Sequential(nn.Linear(n, features_dim), nn.ReLU())

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.linear(self.cnn(observations))


#: ``--cnn`` name -> the features extractor class.
CNNS = {"small": SmallCNN, "nature": NatureCNN}
