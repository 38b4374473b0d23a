"""``python -m d4rt COMMAND ...`` = the ``d4rt`` command (also under torchrun:
``torchrun --nproc_per_node=N -m d4rt reconstruct VIDEO... -o DIR``)."""

import sys

from d4rt.cli import main

sys.exit(main())
