"""JAX set-up shared by the numerical kernels.

dspolicy computes in float64: the constrained fit compares eigenvalues with a
small margin, and reproductions run thousands of steps.  Importing this
module turns on JAX's 64-bit mode (``jax_enable_x64``) for the process.

It also turns on JAX's persistent compilation cache, so that a process does
not compile again what an earlier one compiled (a fit's objective, the
rollouts; 2-3 s each on a CPU): the compiled programs are kept in
``$DSPOLICY_JAX_CACHE`` if set, else ``$XDG_CACHE_HOME/dspolicy/jax``
(``~/.cache/dspolicy/jax``), a directory private to the user (JAX runs what
it finds there, so a directory that others may write to is not used).  Only
programs that took at least ``CACHE_MIN_COMPILE_SECONDS`` to compile are
kept (a few tens of kB each; the directory may be deleted at any time).
A ``$DSPOLICY_JAX_CACHE`` that is not such a directory (one that others may
write to, a file) is refused with a warning.  ``DSPOLICY_JAX_CACHE=off``
turns it off; a ``JAX_COMPILATION_CACHE_DIR`` of the user's own is left as
it is.  The cache changes no result: a program read back is the program JAX
compiled.

:func:`to_device` puts NumPy arrays on the device without compiling anything.
"""

import logging
import os
import stat

import jax
import jax.flatten_util  # noqa: F401
import numpy as np

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp", "CACHE_ENV", "CACHE_DIR", "cache_dir", "to_device"]

logger = logging.getLogger(__name__)

#: the environment variable naming the cache directory ("off", "0", "no" or "" turn the cache off)
CACHE_ENV = "DSPOLICY_JAX_CACHE"
CACHE_MIN_COMPILE_SECONDS = 0.2


def cache_dir(environ=os.environ):
    """The persistent cache's directory that ``environ`` asks for, or None (off, or JAX's own setting)."""
    value = environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "0", "off", "no", "false") else os.path.expanduser(value)
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "dspolicy", "jax")


def _private_dir(path):
    """Create ``path`` (mode 700) if needed; whether it is a directory of this user that no one else may write."""
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.stat(path)
    except OSError:
        return False
    own = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return stat.S_ISDIR(st.st_mode) and own and not st.st_mode & 0o022 and os.access(path, os.W_OK)


def _enable_cache():
    path = cache_dir()
    if path is None or jax.config.jax_compilation_cache_dir:
        return None
    if not _private_dir(path):
        # asked for by name: say so (at import, before any handler: Python's last resort prints it on stderr)
        log = logger.warning if os.environ.get(CACHE_ENV) is not None else logger.debug
        log("%s=%s: not used, the JAX compilation cache is off: not a directory of this user that only this "
            "user may write (JAX runs the programs it finds there)", CACHE_ENV, path)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)
    return path


#: the directory of the persistent compilation cache in use, or None
CACHE_DIR = _enable_cache()


def to_device(a):
    """An array (NumPy, or anything ``np.asarray`` takes) as a JAX array: the same shape, dtype and values.

    A JAX array is returned as it is.  ``jnp.asarray`` of a NumPy array runs
    a compiled identity program (``lax.stage`` in recent JAX), which every new
    process traces, lowers and compiles once per shape and dtype (about 25 ms
    each on a CPU, too quick for the persistent cache to keep; eight of them
    in a ``StableDS`` fit); ``jax.device_put`` compiles nothing, but on a CPU
    it may keep a large NumPy array's own buffer (no copy), so that changing
    the array in place afterwards would change the JAX array.  So it is given
    a copy, which nothing else holds.
    """
    if isinstance(a, jax.Array):
        return a
    return jax.device_put(np.array(a, copy=True))
