"""bnjax: batched JAX simulation of Boolean-network-controlled foot-bots adapting online."""

__version__ = "0.1.0"
