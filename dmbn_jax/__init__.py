"""Deep Modality Blending Networks in JAX."""
