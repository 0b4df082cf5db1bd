"""`python -m dcling_jax.cli ARGS` runs `dcling ARGS`."""

from dcling_jax.cli import run

run()
