"""`python -m dcling_jax.cli ARGS` runs `dcling ARGS`."""

import sys

from dcling_jax.cli import main

sys.exit(main())
