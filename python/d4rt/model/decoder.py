"""Decoder: cross-attention-only blocks from independent query tokens into the scene memory."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .encoder import Mlp, merge_heads, split_heads
from .position_bias import PositionBias

KV = tuple[torch.Tensor, torch.Tensor]
QueryPosition = tuple[torch.Tensor, torch.Tensor]  # uv (B, M, 2), slices (B, M, 3)


class CrossBlock(nn.Module):
    """x + CrossAttn(q = LN_q(x), k = v = LN_kv(memory)), then x + MLP(LN_ff(x)).

    Keys/values depend on the memory only, so ``memory_kv`` is computed once per scene.
    With ``max_slices`` set, the attention gets a learned position bias (``PositionBias``):
    keys carry the memory's position codes as extra dims, queries their matching dims,
    values zeros there (dropped from the output).
    """

    def __init__(self, dim: int, heads: int, mlp_dim: int, eps: float, max_slices: int | None = None):
        super().__init__()
        self.heads = heads
        self.norm_q = nn.LayerNorm(dim, eps=eps)
        self.q = nn.Linear(dim, dim)
        self.norm_kv = nn.LayerNorm(dim, eps=eps)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm_ff = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, mlp_dim)
        self.position = PositionBias(heads, max_slices) if max_slices else None

    def memory_kv(self, memory: torch.Tensor, codes: torch.Tensor | None = None) -> KV:
        """memory (B, N, C), codes (N, E) position key dims (with ``position``) ->
        keys (B, heads, N, C/heads [+ E]), values (B, heads, N, C/heads)."""
        k, v = self.kv(self.norm_kv(memory)).chunk(2, dim=-1)
        k, v = split_heads(k, self.heads), split_heads(v, self.heads)
        if self.position is not None:
            codes = codes.to(k.dtype).expand(*k.shape[:2], -1, -1)
            k = F.pad(torch.cat([k, codes], -1), (0, self._padding(codes.shape[-1])))
            v = F.pad(v, (0, k.shape[-1] - v.shape[-1]))
        return k, v

    def _padding(self, extra: int) -> int:
        """Zero dims that round the head width plus ``extra`` up to a multiple of 16: the
        fused CPU attention kernel wants keys and values of one width, a multiple of 16."""
        width = self.q.out_features // self.heads + extra
        return -width % 16

    def forward(self, x: torch.Tensor, kv: KV, position: QueryPosition | None = None) -> torch.Tensor:
        """x (B, M, C) queries; no attention among queries."""
        k, v = kv
        q = split_heads(self.q(self.norm_q(x)), self.heads)
        width = q.shape[-1]
        scale = width**-0.5
        if self.position is not None:
            extra = self.position.query_dims(*position) / scale  # SDPA multiplies by scale
            q = F.pad(torch.cat([q, extra.to(q.dtype)], -1), (0, self._padding(extra.shape[-1])))
        if k.dtype != q.dtype:
            k, v = k.to(q.dtype), v.to(q.dtype)
        out = F.scaled_dot_product_attention(q, k, v, scale=scale)[..., :width]
        x = x + self.proj(merge_heads(out))
        return x + self.mlp(self.norm_ff(x))


class Decoder(nn.Module):
    """Stack of ``CrossBlock`` followed by a LayerNorm."""

    def __init__(
        self, dim: int, depth: int, heads: int, mlp_dim: int, eps: float, max_slices: int | None = None
    ):
        super().__init__()
        self.blocks = nn.ModuleList(
            CrossBlock(dim, heads, mlp_dim, eps, max_slices) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(dim, eps=eps)

    def memory_kv(self, memory: torch.Tensor, codes: torch.Tensor | None = None) -> list[KV]:
        return [block.memory_kv(memory, codes) for block in self.blocks]

    def forward(
        self, x: torch.Tensor, kv: list[KV], position: QueryPosition | None = None
    ) -> torch.Tensor:
        for block, block_kv in zip(self.blocks, kv, strict=True):
            x = block(x, block_kv, position)
        return self.norm(x)
