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

    ``map_stride=4`` returns the map at stride 4 instead (a feature pyramid's
    next level down): the stride-8 map, nearest-upsampled, plus a 1x1
    convolution of the stride-4 stage's output, normalised. Its cells are
    4 pixels, so a touch map read from it can tell an object pressing a pad
    from one a few pixels off it, which an 8-pixel cell covers both of.
    """

    def __init__(self, channels: tuple[int, ...] = (16, 32, 64, 128), blocks_per_stage: int | tuple[int, ...] = 1, stem_stride: int = 2,
                 spatial_channels: int = 16, grid: tuple[int, int] = (4, 5), map_top_down: bool = False,
                 map_stride: int = 8):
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
        if map_stride not in (4, 8):
            raise ValueError(f"map_stride must be 4 or 8 (pixels per touch-map cell), got {map_stride!r}")
        if map_stride == 4 and len(channels) < 3:
            raise ValueError(f"map_stride 4 needs a stride-8 stage to come down from; channels {tuple(channels)} has {len(channels)} stages")
        # the stride-4 stage (second): its last block's output joins the upsampled stride-8 map
        self.fine_block = sum(blocks[:2]) - 1
        self.lateral = nn.Conv2d(channels[1], self.map_channels, 1, bias=False) if map_stride == 4 else None
        self.fine_norm = nn.Sequential(norm(self.map_channels), nn.ReLU(inplace=True)) if map_stride == 4 else None
        if spatial_channels:
            self.head = nn.Sequential(nn.Conv2d(cin, spatial_channels, 1), nn.ReLU(inplace=True), nn.AdaptiveAvgPool2d(grid), nn.Flatten())
            self.out_dim = spatial_channels * grid[0] * grid[1]
        else:
            self.head = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.out_dim = cin

    def forward(self, x: torch.Tensor, with_map: bool = False):
        """Features (B, out_dim); with ``with_map`` also the touch maps' feature
        map (B, C8, H/s, W/s) at ``map_stride`` s."""
        h = self.stem(x)
        fmap = fine = None
        for i, block in enumerate(self.stages):
            h = block(h)
            if i == self.map_block:
                fmap = h
            if i == self.fine_block:
                fine = h
        out = self.head(h)
        if with_map and self.top_down is not None:
            fmap = fmap + F.interpolate(self.top_down(h), size=fmap.shape[-2:], mode="nearest")
        if with_map and self.lateral is not None:
            fmap = self.fine_norm(self.lateral(fine) + F.interpolate(fmap, size=fine.shape[-2:], mode="nearest"))
        return (out, fmap) if with_map else out
