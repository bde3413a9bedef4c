"""JAX set-up shared by the numerical kernels.

dspolicy computes in float64: the constrained fit compares eigenvalues with a
small margin, and reproductions run thousands of steps.  Importing this
module turns on JAX's 64-bit mode (``jax_enable_x64``) for the process.
"""

import jax
import jax.flatten_util  # noqa: F401

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp"]
