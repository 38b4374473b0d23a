"""Learned position bias of the decoder's cross-attention, folded into extra key/query dims.

Per block and head h, the attention logit of query q on scene token k gains

    b = -α_h·|p_q - p_k|² + Σ_{s ∈ (src, tgt, cam)} β_{h,s}·[slice_k = slice(t_s of q)]

with p the centred normalised image position (token centre, query (u, v)) and α_h > 0,
β learned. Writing -α|p_q - p_k|² = 2α p_q·p_k - α|p_k|² - α|p_q|² and dropping the last
term (constant per query, it cancels in the softmax), b is the dot product of

    query dims [2α_h p_q, -α_h, Σ_s β_{h,s}·onehot(slice_s)]  and
    key dims   [p_k, |p_k|², onehot(slice_k)],

so the fused attention kernel runs unchanged on keys and queries of 3 + S' more
dimensions. The aspect-ratio token sits at the image centre and has no slice. The widths
σ_h = 1/√(2α_h) start spread from 0.1 to 0.5 of the image; β starts at 0. log α and β are
stored divided by ``GAIN``: Adam moves a parameter by about the learning rate per step,
far too slowly for these few O(1) scalars otherwise.
"""

from __future__ import annotations

import math

import torch
from torch import nn

GAIN = 10.0


def memory_codes(grid: tuple[int, int], slices: int, max_slices: int, extra: int, like: torch.Tensor):
    """(N + extra, 3 + max_slices) key dims of the scene tokens (t' slowest, h', w'), then
    ``extra`` position-less tokens (the aspect token); dtype/device of ``like``."""
    gh, gw = grid
    v, u = torch.meshgrid(
        (torch.arange(gh, dtype=like.dtype, device=like.device) + 0.5) / gh - 0.5,
        (torch.arange(gw, dtype=like.dtype, device=like.device) + 0.5) / gw - 0.5,
        indexing="ij",
    )
    p = torch.stack([u, v], -1).reshape(1, gh * gw, 2).expand(slices, -1, -1).reshape(-1, 2)
    onehot = torch.eye(max_slices, dtype=like.dtype, device=like.device)[:slices]
    onehot = onehot.repeat_interleave(gh * gw, dim=0)
    codes = torch.cat([p, p.square().sum(-1, keepdim=True), onehot], -1)
    return torch.cat([codes, codes.new_zeros(extra, codes.shape[1])])


class PositionBias(nn.Module):
    """Per-head α (as log α / GAIN) and β (3 slice roles × heads, as β / GAIN) of one block."""

    def __init__(self, heads: int, max_slices: int):
        super().__init__()
        sigma = torch.logspace(math.log10(0.1), math.log10(0.5), heads)
        self.log_alpha = nn.Parameter(-torch.log(2 * sigma.square()) / GAIN)
        self.slice_weight = nn.Parameter(torch.zeros(3, heads))
        self.max_slices = max_slices

    def query_dims(self, uv: torch.Tensor, slices: torch.Tensor) -> torch.Tensor:
        """uv (B, M, 2) pixel-centre normalised, slices (B, M, 3) slice of t_src, t_tgt,
        t_cam -> (B, heads, M, 3 + max_slices) query dims (float32)."""
        alpha = (GAIN * self.log_alpha.float()).exp()[None, :, None, None]  # (1, h, 1, 1)
        p = (uv.float() - 0.5)[:, None]  # (B, 1, M, 2)
        onehot = torch.nn.functional.one_hot(slices, self.max_slices).float()  # (B, M, 3, S)
        roles = torch.einsum("bmrs,rh->bhms", onehot, GAIN * self.slice_weight.float())
        B, h, M = p.shape[0], alpha.shape[1], p.shape[2]
        return torch.cat([2 * alpha * p, (-alpha).expand(B, h, M, 1), roles], -1)
