"""dcling_jax.data"""
