"""int8 copies of a D4RT: the encoder's and decoder's linear layers quantized by torchao (the
``int8`` extra); the heads, the Fourier / patch / aspect embeddings (narrow inputs) and
everything outside a Linear stay float32."""

from __future__ import annotations

import copy
import importlib.util
import warnings

from torch import nn

from d4rt.extras import require

#: int8 schemes: "dynamic" (int8 activations quantized per row at run time, int8 weights
#: per output channel: int8 x int8 matmuls) or "weight_only" (int8 weights, float matmuls)
INT8_MODES = ("dynamic", "weight_only")


def int8_available() -> bool:
    """Whether torchao (the ``int8`` extra) is installed."""
    return importlib.util.find_spec("torchao") is not None


def quantizable(name: str, module: nn.Module) -> bool:
    """A Linear of the encoder or decoder that int8 covers: not the heads, and at least 16
    wide on both sides in multiples of 16 (the int8 matmul's shape rule; the narrow Fourier,
    patch and aspect inputs stay float32)."""
    return (isinstance(module, nn.Linear) and not name.startswith("heads")
            and module.in_features % 16 == 0 and module.out_features % 16 == 0)


def quantize_int8(model: nn.Module, mode: str = "dynamic") -> nn.Module:
    """A copy of ``model`` (a float32 D4RT) whose :func:`quantizable` linear layers hold
    int8 weights (torchao ``quantize_``); ``model`` is left as it is. Run it with
    autocast off."""
    if mode not in INT8_MODES:
        raise ValueError(f"mode must be one of {INT8_MODES}, got {mode!r}")
    with warnings.catch_warnings():  # torchao's notes on torch.compile / registration
        warnings.simplefilter("ignore")
        ao = require("torchao.quantization", "int8", "int8 precision")
        config = ao.Int8DynamicActivationInt8WeightConfig() if mode == "dynamic" else ao.Int8WeightOnlyConfig()
        quantized = copy.deepcopy(model).float()
        ao.quantize_(quantized, config, filter_fn=lambda module, name: quantizable(name, module))
    return quantized.eval()
