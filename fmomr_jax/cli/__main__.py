"""``python -m fmomr_jax.cli``: the ``fmomr`` command."""

import sys

from .main import main

sys.exit(main())
