"""One thread budget for the Rust core (rayon) and torch."""

from __future__ import annotations


def set_num_threads(n: int) -> None:
    """Use ``n`` threads in torch and in the Rust geometric core.

    ``1 <= n <= d4rt.geometry.max_threads()`` (4 × the CPUs); otherwise ValueError and
    neither thread count changes.
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    import torch

    from d4rt import geometry

    geometry.set_num_threads(n)  # checks the bound before torch sees n
    torch.set_num_threads(n)
