"""The embedded default checkpoint (a small model trained on synthetic scenes; see README),
loaded by ``d4rt.load_model()``.

Folder ``default/`` holds ``model.safetensors`` + ``config.json`` (D4RT.save_pretrained),
the training log and the exact command that produced it.
"""

from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parent / "default"


class EmbeddedModelWarning(UserWarning):
    """The embedded default is a small demo model: said once when it runs on a user's video."""


EMBEDDED_MODEL_NOTE = ("the embedded model is a small demo model trained on synthetic scenes, not meant for "
                       "real videos: for real results use released weights, model=\"opend4rt-48\" "
                       "(command line: --model opend4rt-48; see `d4rt weights list`)")
