"""A small ResNet of BasicBlocks (He et al. 2016), written out because
torchvision does not import beside this project's CPU torch build."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def norm(channels: int) -> nn.GroupNorm:
    """GroupNorm, not BatchNorm: training batches are runs of consecutive
    frames from a handful of scenes, whose batch statistics are far from the
    data's; BatchNorm then behaves differently in training and inference (and
    differs between DDP processes). GroupNorm is the same in both."""
    return nn.GroupNorm(min(8, channels // 4) or 1, channels)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = norm(cout)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut = (
            nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), norm(cout))
            if stride != 1 or cin != cout
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


class ResNetEncoder(nn.Module):
    """(B, 3, H, W) float images -> (B, channels[-1]) features.

    A stride-2 stem, then BasicBlocks in stages (``blocks_per_stage``: one
    count for all, or one per stage; the first block of each stage after the
    first halves the resolution; the first stage may have none, which skips
    the costly full-resolution blocks), then a spatial head: a 1x1
    convolution to ``spatial_channels``, average pooling to a ``grid`` of
    cells, flattened. Which finger is touched is a matter of *where* the
    object is in the image, and global average pooling would throw the layout
    away; ``spatial_channels=0`` gives the classic global pooling.

    ``map_top_down`` adds the last stage's output, through a 1x1 convolution
    and nearest upsampling, to the stride-8 map (a feature pyramid's top-down
    path): that map's cells then see the whole frame's context for a few
    MFLOP, where each extra stride-8 block widens their view by ~32 pixels.
    """

    def __init__(self, channels: tuple[int, ...] = (16, 32, 64, 128), blocks_per_stage: int | tuple[int, ...] = 1, stem_stride: int = 2,
                 spatial_channels: int = 16, grid: tuple[int, int] = (4, 5), map_top_down: bool = False):
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, channels[0], 5, stem_stride, 2, bias=False),
            norm(channels[0]),
            nn.ReLU(inplace=True),
        )
        # the block count of each stage, whichever way it was given
        self.blocks = blocks = (blocks_per_stage,) * len(channels) if isinstance(blocks_per_stage, int) else tuple(blocks_per_stage)
        if len(blocks) != len(channels) or min(blocks) < 0 or min(blocks[1:], default=1) < 1:
            raise ValueError(f"blocks_per_stage {blocks_per_stage!r}: one count per stage of {len(channels)}, "
                             "at least 1 in every stage after the first (each halves the resolution)")
        stages = []
        cin = channels[0]
        for i, cout in enumerate(channels):
            for b in range(blocks[i]):
                stages.append(BasicBlock(cin, cout, stride=2 if (i > 0 and b == 0) else 1))
                cin = cout
        self.stages = nn.Sequential(*stages)
        # the stride-8 stage (third), whose map the touch-map head reads
        self.map_block = sum(blocks[: min(3, len(channels))]) - 1
        self.map_channels = channels[min(3, len(channels)) - 1]
        if map_top_down and len(channels) < 4:
            raise ValueError(f"map_top_down needs a stage after the stride-8 one to come down from; channels {tuple(channels)} has {len(channels)} stages")
        self.top_down = nn.Conv2d(cin, self.map_channels, 1) if map_top_down else None
        if spatial_channels:
            self.head = nn.Sequential(nn.Conv2d(cin, spatial_channels, 1), nn.ReLU(inplace=True), nn.AdaptiveAvgPool2d(grid), nn.Flatten())
            self.out_dim = spatial_channels * grid[0] * grid[1]
        else:
            self.head = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.out_dim = cin

    def forward(self, x: torch.Tensor, with_map: bool = False):
        """Features (B, out_dim); with ``with_map`` also the stride-8 map (B, C8, H/8, W/8)."""
        h = self.stem(x)
        fmap = None
        for i, block in enumerate(self.stages):
            h = block(h)
            if i == self.map_block:
                fmap = h
        out = self.head(h)
        if with_map and self.top_down is not None:
            fmap = fmap + F.interpolate(self.top_down(h), size=fmap.shape[-2:], mode="nearest")
        return (out, fmap) if with_map else out
