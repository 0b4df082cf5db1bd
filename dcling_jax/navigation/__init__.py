"""dcling_jax.navigation"""
