"""dcling_jax.models"""
