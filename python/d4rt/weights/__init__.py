"""The embedded default checkpoint (a small model trained on synthetic scenes; see README),
loaded by ``d4rt.load_model()``.

Folder ``default/`` holds ``model.safetensors`` + ``config.json`` (D4RT.save_pretrained),
the training log and the exact command that produced it.
"""

from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parent / "default"
