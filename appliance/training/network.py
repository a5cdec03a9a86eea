"""The two-branch landmark network (colour and depth branches, fused), in two heads.

``head="heatmap"`` (shipped): a small encoder-decoder that fuses the branches at 1/4 of the
input, goes down to 1/8 and back up to 1/2, and gives one heatmap per landmark; soft-argmax
(integral regression) turns each into sub-pixel crop coordinates and the probability mass
near that point is the landmark's confidence.

``head="regression"`` (the study's network, kept for an honest comparison): conv + max-pool
branches with growing filter counts, flattened, concatenated and fully connected layers that
regress the 8 coordinates. It has no confidence of its own; it reports 1.0.

``use_colour`` / ``use_depth`` switch a branch off for the fusion ablation; the model keeps
all three inputs so every variant has the same ONNX interface.

Inputs: colour (B, 3, H, W), depth (B, 2, H, W), geometry (B, 2) (appliance.landmarks.preprocessing).
Outputs: points (B, 4, 2) in crop pixels (pixel centres at integers), confidence (B, 4).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

HEADS = ("heatmap", "regression")
CONFIDENCE_SIGMA_BINS = 1.5  # radius (heatmap bins) of the mass counted as a landmark's confidence


def _cbr(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _HeatmapNet(nn.Module):
    def __init__(self, width: int, height: int, use_colour: bool, use_depth: bool, channels: int) -> None:
        super().__init__()
        c = channels
        self.use_colour, self.use_depth = use_colour, use_depth
        self.stride = 2
        self.hw = (height // 2, width // 2)
        fused = 0
        if use_colour:
            self.colour_half = _cbr(3, c, 2)                                   # 1/2
            self.colour_quarter = nn.Sequential(_cbr(c, 2 * c, 2), _cbr(2 * c, 2 * c))  # 1/4
            fused += 2 * c
        if use_depth:
            self.depth_half = _cbr(2, c // 2, 2)
            self.depth_quarter = nn.Sequential(_cbr(c // 2, c, 2), _cbr(c, c))
            fused += c
        self.fuse = _cbr(fused + 2, 3 * c, 1, 1)                                 # 1/4, + geometry planes
        self.down = nn.Sequential(_cbr(3 * c, 4 * c, 2), _cbr(4 * c, 4 * c), _cbr(4 * c, 4 * c))  # 1/8
        # decoder: 1x1 convolutions narrow the concatenations before the 3x3 ones (CPU training cost)
        self.narrow_eighth = _cbr(4 * c, 2 * c, 1, 1)
        self.up_quarter = nn.Sequential(_cbr(2 * c + 3 * c, 2 * c, 1, 1), _cbr(2 * c, 2 * c))
        self.narrow_quarter = _cbr(2 * c, c, 1, 1)
        skip_half = (c if use_colour else 0) + (c // 2 if use_depth else 0)
        self.up_half = nn.Sequential(_cbr(c + skip_half, c, 1, 1), _cbr(c, c), nn.Conv2d(c, 4, 1))
        h2, w2 = self.hw
        xs = (torch.arange(w2, dtype=torch.float32) + 0.5) * self.stride - 0.5
        ys = (torch.arange(h2, dtype=torch.float32) + 0.5) * self.stride - 0.5
        self.register_buffer("grid_x", xs.view(1, 1, 1, w2), persistent=False)
        self.register_buffer("grid_y", ys.view(1, 1, h2, 1), persistent=False)

    def forward(self, colour: torch.Tensor, depth: torch.Tensor, geometry: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        halves, quarters = [], []
        if self.use_colour:
            h = self.colour_half(colour)
            halves.append(h)
            quarters.append(self.colour_quarter(h))
        if self.use_depth:
            h = self.depth_half(depth)
            halves.append(h)
            quarters.append(self.depth_quarter(h))
        q = quarters[0]
        planes = geometry.view(-1, 2, 1, 1) * torch.ones_like(q[:, :2])
        f = self.fuse(torch.cat(quarters + [planes], dim=1))
        e = self.narrow_eighth(self.down(f))
        u = F.interpolate(e, scale_factor=2.0, mode="nearest")
        u = self.narrow_quarter(self.up_quarter(torch.cat([u, f], dim=1)))
        u = F.interpolate(u, scale_factor=2.0, mode="nearest")
        logits = self.up_half(torch.cat([u] + halves, dim=1))             # (B, 4, H/2, W/2)
        b, k, hh, ww = logits.shape
        prob = torch.softmax(logits.reshape(b, k, hh * ww), dim=-1).reshape(b, k, hh, ww)
        px = (prob.sum(dim=2, keepdim=True) * self.grid_x).sum(dim=(2, 3))   # (B, 4)
        py = (prob.sum(dim=3, keepdim=True) * self.grid_y).sum(dim=(2, 3))
        s2 = 2.0 * (CONFIDENCE_SIGMA_BINS * self.stride) ** 2
        near = torch.exp(-((self.grid_x - px.view(b, k, 1, 1)) ** 2 + (self.grid_y - py.view(b, k, 1, 1)) ** 2) / s2)
        confidence = (prob * near).sum(dim=(2, 3))
        return torch.stack([px, py], dim=-1), confidence, logits


class _RegressionNet(nn.Module):
    """The study's network: conv + max-pool branches, flatten, concatenate, fully connected."""

    def __init__(self, width: int, height: int, use_colour: bool, use_depth: bool, channels: int) -> None:
        super().__init__()
        self.use_colour, self.use_depth = use_colour, use_depth
        self.size = (width, height)
        c = channels

        def branch(cin: int, widths: list[int]) -> nn.Sequential:
            layers: list[nn.Module] = []
            for w in widths:
                layers += [_cbr(cin, w), nn.MaxPool2d(2)]
                cin = w
            return nn.Sequential(*layers)

        flat = 0
        cells = (width // 16) * (height // 16)
        if use_colour:
            self.colour = branch(3, [c, 2 * c, 4 * c, 4 * c])
            flat += 4 * c * cells
        if use_depth:
            self.depth = branch(2, [c // 2, c, 2 * c, 2 * c])
            flat += 2 * c * cells
        self.fc = nn.Sequential(nn.Linear(flat + 2, 256), nn.ReLU(inplace=True), nn.Dropout(0.1),
                                nn.Linear(256, 128), nn.ReLU(inplace=True), nn.Linear(128, 8))

    def forward(self, colour: torch.Tensor, depth: torch.Tensor, geometry: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, None]:
        parts = []
        if self.use_colour:
            parts.append(torch.flatten(self.colour(colour), 1))
        if self.use_depth:
            parts.append(torch.flatten(self.depth(depth), 1))
        out = self.fc(torch.cat(parts + [geometry], dim=1)).view(-1, 4, 2)
        w, h = self.size
        # normalised (0..1 of the crop) -> crop pixels
        scale = torch.tensor([w, h], dtype=out.dtype, device=out.device)
        points = (out + 0.5) * scale - 0.5
        return points, torch.ones_like(points[..., 0]), None


class LandmarkNet(nn.Module):
    """Wrapper with the shared interface; ``forward`` gives (points, confidence) for export."""

    def __init__(self, head: str = "heatmap", width: int = 128, height: int = 128,
                 use_colour: bool = True, use_depth: bool = True, channels: int = 12) -> None:
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        if not (use_colour or use_depth):
            raise ValueError("at least one of the colour and depth branches must be on")
        if width % 16 or height % 16:
            raise ValueError(f"input size must be a multiple of 16, got {width}x{height}")
        self.config = {"head": head, "width": width, "height": height, "use_colour": use_colour,
                       "use_depth": use_depth, "channels": channels}
        klass = _HeatmapNet if head == "heatmap" else _RegressionNet
        self.net = klass(width, height, use_colour, use_depth, channels)

    def forward_train(self, colour: torch.Tensor, depth: torch.Tensor, geometry: torch.Tensor):
        return self.net(colour, depth, geometry)

    def forward(self, colour: torch.Tensor, depth: torch.Tensor, geometry: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        points, confidence, _ = self.net(colour, depth, geometry)
        # unused inputs (ablation variants) still take part so the exported interface stays the same
        zero = (colour.flatten(1)[:, :1].sum() + depth.flatten(1)[:, :1].sum()) * 0.0
        return points + zero, confidence
