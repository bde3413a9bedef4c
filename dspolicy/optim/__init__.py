"""Black-box optimizers with a common ask/tell interface: xNES, CMA-ES, PI^BB.

Used to improve a fitted DS policy from rollout costs (the paper's Section
IV).  All optimizers minimise, run on NumPy only, and share the contract of
:class:`Optimizer`:

>>> import numpy as np
>>> from dspolicy.optim import make_optimizer
>>> def cost(x):
...     return float(np.sum((x - 1.0) ** 2))
>>> opt = make_optimizer("xnes", np.zeros(4), 0.5, seed=0, max_evals=3000)
>>> while not opt.stop():
...     X = opt.ask()                        # (popsize, m)
...     opt.tell(X, [cost(x) for x in X])
>>> bool(np.allclose(opt.result.xbest, 1.0, atol=1e-3)), opt.result.evals <= 3000
(True, True)

Notation
--------
``m``            dimension of the search space (policy parameters ``theta``)
``l``            population size ``popsize``; default ``4 + floor(3 ln m)``
``mu``           mean of the search distribution (``opt.mean``)
``sigma``        global step size (``opt.sigma``)
``B``            xNES's normalised factor, ``det B = 1``; the covariance is
                 ``sigma^2 B B^T``
``s_i``          standard normal noise, ``x_i = mu + sigma B s_i``
``u_i``          rank-based utilities (rank 1 = lowest cost)
``Sigma``        PI^BB's covariance; its ``sigma`` is ``sqrt(lambda_max)``
``eta_mu, eta_sigma, eta_B``  xNES learning rates

=====================  ===============================================
``base``               the ask / tell / stop / result contract
``state``              the state dataclasses, results, state files
:class:`XNES`          exponential NES, Algorithm 1 (``xnes.py``);
                       docs/method.md, section 3.5
:class:`CMAES`         pycma's CMA-ES behind the same interface
:class:`PIBB`          PI^BB, Stulp & Sigaud (2012)
``purexnes``           a 60-line reference xNES for the tests
=====================  ===============================================

Every optimizer's complete state is one dataclass (:attr:`Optimizer.state`;
:meth:`Optimizer.get_state`, :meth:`Optimizer.set_state`) and a JSON or NPZ
file (:meth:`Optimizer.save`, :meth:`Optimizer.load`); a resumed run is
bit-identical to an uninterrupted one.  CMAES imports pycma (and with it
matplotlib) when a CMAES is created.
"""

from .base import Optimizer, default_popsize, load_optimizer, memory_estimate
from .cmaes import CMAES, CMAESState
from .pibb import PIBB, PIBBState, pibb_weights
from .state import (
    FORMAT_VERSION,
    OptimizerState,
    OptimizerStateError,
    OptimResult,
    load_state,
    save_state,
    state_from_dict,
    state_to_dict,
)
from .xnes import XNES, XNESState, xnes_utilities

OPTIMIZERS = {"xnes": XNES, "cmaes": CMAES, "pibb": PIBB}


def make_optimizer(name, x0, sigma0, *, max_memory=None, **kw):
    """Create an optimizer by name.

    Parameters
    ----------
    name : {"xnes", "cmaes", "pibb"}
        Case-insensitive.
    x0 : array_like of shape (m,)
        Initial mean.
    sigma0 : float
        Initial step size.
    max_memory : float, optional
        Limit in bytes on the optimizer's estimated memory
        (:func:`~dspolicy.optim.base.memory_estimate`); default
        ``dspolicy.limits.MEMORY_BYTES`` (4 GiB).  Not part of the state.
    **kw
        ``popsize``, ``seed`` and options of the optimizer.

    Returns
    -------
    Optimizer

    Raises
    ------
    ValueError
        For an unknown name.
    dspolicy.limits.LimitError
        If the population and the ``(m, m)`` matrices would need more than
        ``max_memory`` (nothing is allocated then).
    """
    key = str(name).lower()
    if key not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {name!r}; valid names: {sorted(OPTIMIZERS)}")
    return OPTIMIZERS[key](x0, sigma0, max_memory=max_memory, **kw)


__all__ = [
    "Optimizer",
    "OptimizerState",
    "OptimizerStateError",
    "OptimResult",
    "XNES",
    "XNESState",
    "CMAES",
    "CMAESState",
    "PIBB",
    "PIBBState",
    "OPTIMIZERS",
    "FORMAT_VERSION",
    "make_optimizer",
    "default_popsize",
    "memory_estimate",
    "xnes_utilities",
    "pibb_weights",
    "save_state",
    "load_state",
    "load_optimizer",
    "state_to_dict",
    "state_from_dict",
]
