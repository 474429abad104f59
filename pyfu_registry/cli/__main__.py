"""``python -m pyfu_registry.cli`` runs the ``pyfu`` command (used under ``torchrun``)."""

import sys

from .main import main

sys.exit(main())
