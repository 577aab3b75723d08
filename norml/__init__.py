"""norml: No-Reward Meta Learning (Yang et al., AAMAS 2019) in JAX."""

__version__ = "0.1.0"
