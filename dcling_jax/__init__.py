"""dcling-jax: NoMaD and D-CLING in JAX/Flax."""

__version__ = "0.1.0"
