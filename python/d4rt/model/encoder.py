"""Video encoder: tubelet embedding, positions, aspect-ratio token, local/global ViT blocks."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import D4RTConfig
from .embeddings import FactorisedPosEmbed, sincos_flat, table_dtype


class Mlp(nn.Module):
    """Linear -> exact GELU -> Linear."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, L, H·D) -> (B, H, L, D)."""
    B, L, C = x.shape
    return x.view(B, L, heads, C // heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    """(B, H, L, D) -> (B, L, H·D)."""
    B, H, L, D = x.shape
    return x.transpose(1, 2).reshape(B, L, H * D)


class SelfAttention(nn.Module):
    """Multi-head self-attention; packed q|k|v projection: rows [0,C) q, [C,2C) k, [2C,3C) v."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        q, k, v = self.qkv(x).chunk(3, dim=-1)
        h = self.heads
        out = F.scaled_dot_product_attention(
            split_heads(q, h), split_heads(k, h), split_heads(v, h)
        )
        return self.proj(merge_heads(out))


class Block(nn.Module):
    """Pre-norm ViT block: x + Attn(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_dim: int, eps: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = SelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, mlp_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class ConvStem(nn.Module):
    """Early convolutions, per frame: a (p/4)×(p/4) patchify conv to C/4 channels, then two
    stride-2 3×3 convs (C/2, C), GELU between (p = tubelet height = width, a multiple of
    4); the kt frames of a tubelet are concatenated and projected by a Linear.

    (B, T, 3, S, S) -> (B, N, C), tokens in the encoder's order (t' slowest, h', w').
    """

    def __init__(self, dim: int, tubelet: tuple[int, int, int]):
        super().__init__()
        kt, kh, kw = tubelet
        if kh != kw or kh % 4:
            raise ValueError(f"conv_stem needs square tubelets of a multiple of 4 pixels, got {tubelet}")
        self.convs = nn.Sequential(
            nn.Conv2d(3, dim // 4, kh // 4, stride=kh // 4),
            nn.GELU(),
            nn.Conv2d(dim // 4, dim // 2, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(dim // 2, dim, 3, stride=2, padding=1),
        )
        self.kt = kt
        self.merge = nn.Linear(kt * dim, dim)

    def forward(self, video: torch.Tensor) -> torch.Tensor:
        B, T = video.shape[:2]
        y = self.convs(video.flatten(0, 1))  # (B·T, C, h', w')
        C, h, w = y.shape[1:]
        y = y.view(B, T // self.kt, self.kt, C, h, w).permute(0, 1, 4, 5, 2, 3)
        return self.merge(y.reshape(B, -1, self.kt * C))


class Encoder(nn.Module):
    """Video (B, T, 3, S, S) in [0, 1] + aspect ratio (B,) -> F (B, N[+1], C).

    N = (T/t)·(S/h)·(S/w) video tokens ordered t' slowest, then h', then w'; the aspect
    token, when enabled, is the last token of F.
    """

    def __init__(self, cfg: D4RTConfig):
        super().__init__()
        self.cfg = cfg
        C = cfg.enc_dim
        self.patch_embed = nn.Conv3d(3, C, kernel_size=cfg.tubelet, stride=cfg.tubelet)
        self.stem = ConvStem(C, cfg.tubelet) if cfg.conv_stem else None
        self.pos = (
            FactorisedPosEmbed(cfg.grid, cfg.max_slices, C)
            if cfg.pos_embed == "learned_factorised"
            else None
        )
        self.aspect = (
            nn.Sequential(nn.Linear(1, C), nn.GELU(), nn.Linear(C, C)) if cfg.aspect_token else None
        )
        eps = cfg.layer_norm_eps
        self.blocks = nn.ModuleList(
            Block(C, cfg.enc_heads, cfg.enc_mlp_dim, eps) for _ in range(cfg.enc_depth)
        )
        self.norm = nn.LayerNorm(C, eps=eps)

    def tokens(self, video: torch.Tensor) -> torch.Tensor:
        """Tubelet tokens plus position embedding, (B, N, C).

        The Conv3d (kernel = stride) is computed as one matmul over flattened tubelets
        (c, kt, kh, kw order, as the Conv3d weight), which is much faster on CPUs in bf16.
        """
        B, T, _, S, _ = video.shape
        kt, kh, kw = self.cfg.tubelet
        x = video.reshape(B, T // kt, kt, 3, S // kh, kh, S // kw, kw)
        x = x.permute(0, 1, 4, 6, 3, 2, 5, 7).reshape(B, -1, 3 * kt * kh * kw)
        w = self.patch_embed.weight
        x = F.linear(x, w.reshape(w.shape[0], -1), self.patch_embed.bias)
        if self.stem is not None:
            x = x + self.stem(video)
        if self.pos is not None:
            return x + self.pos(T // kt)
        pe = sincos_flat(x.shape[1], x.shape[2], table_dtype(x), x.device)
        return x + pe.to(x.dtype)

    def forward(self, video: torch.Tensor, aspect_ratio: torch.Tensor) -> torch.Tensor:
        B, T = video.shape[:2]
        x = self.tokens(video)
        N, C = x.shape[1:]
        slices = T // self.cfg.tubelet[0]
        a = self.aspect(aspect_ratio.to(x.dtype).view(B, 1, 1)) if self.aspect is not None else None
        for i, block in enumerate(self.blocks):
            if self.cfg.block_is_local(i):
                x = block(x.reshape(B * slices, N // slices, C)).reshape(B, N, C)
            elif a is None:
                x = block(x)
            else:
                y = block(torch.cat([x, a], dim=1))
                x, a = y[:, :N], y[:, N:]
        if a is not None:
            x = torch.cat([x, a], dim=1)
        return self.norm(x)
