"""dcling_jax.training"""
