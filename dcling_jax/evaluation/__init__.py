"""dcling_jax.evaluation"""
