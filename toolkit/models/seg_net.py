"""The functional-area segmentation network: per point, its area class and its 20-bit code.

Area classes are the area names of the training set (a vocabulary stored with the weights;
class 0 is ``none``, the non-functional area). The code head predicts each of the 20 bits
independently, so codes never seen together in training can still be produced. Optionally the
object's category is given as a one-hot (both settings are reported).
"""
from __future__ import annotations

import torch
from torch import nn

from touchgrasp.models.backbones import Decoder, global_pool, make_backbone
from touchgrasp.models.grasp_net import point_features

NUM_CODE_BITS = 20


class SegNet(nn.Module):
    def __init__(
        self,
        num_areas: int,
        num_categories: int = 0,
        backbone: str = "kpconv",
        backbone_args: dict | None = None,
        hidden: int = 128,
        use_normals: bool = True,
    ):
        super().__init__()
        self.num_areas, self.num_categories, self.use_normals = int(num_areas), int(num_categories), bool(use_normals)
        in_ch = 3 + (3 if use_normals else 0)
        self.backbone = make_backbone(backbone, in_ch, **(backbone_args or {}))
        widths = self.backbone.widths
        self.decoder = Decoder(widths, widths[0])
        c = self.decoder.out_channels + 2 * self.backbone.out_channels + self.num_categories
        self.head = nn.Sequential(
            nn.Linear(c, hidden), nn.LayerNorm(hidden), nn.LeakyReLU(0.1),
            nn.Linear(hidden, self.num_areas + NUM_CODE_BITS),
        )

    def forward(self, points, normals, mask=None, category=None) -> dict[str, torch.Tensor]:
        """points/normals [B,N,3], category [B] long (when trained with it) -> logits per point."""
        B, N, _ = points.shape
        if mask is None:
            mask = torch.ones(B, N, dtype=torch.bool, device=points.device)
        feats = point_features(points, normals, None, self.use_normals)
        levels = self.backbone(points, feats, mask)
        x = self.decoder(levels)
        g = global_pool(levels[-1])
        parts = [x, g[:, None, :].expand(B, N, -1).to(x.dtype)]
        if self.num_categories:
            if category is None:
                raise ValueError("this segmentation network was trained with the category as input")
            oh = torch.nn.functional.one_hot(category, self.num_categories).to(x.dtype)
            parts.append(oh[:, None, :].expand(B, N, -1))
        out = self.head(torch.cat(parts, -1)).float()
        return {"area_logits": out[..., : self.num_areas], "code_logits": out[..., self.num_areas :]}
