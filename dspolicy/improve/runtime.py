"""A variable-impedance policy for control loops: ``f(x_d)`` and the stiffness (60) for one state, in NumPy.

:class:`ImpedanceRuntime` evaluates, for one desired position ``x_d`` (d,),
what the impedance rollouts (:mod:`dspolicy.improve.impedance`; docs/method.md,
section 4) evaluate at every step: the motion ``f(x_d)`` and the diagonal
stiffness and damping

    raw_j(x_d) = sum_k w_k(x_d) [x_d; 1]^T theta_k^{K_P,j}                 (60)
    K_P,j      = K_min + (K_max - K_min) (1 + tanh(raw_j / 2)) / 2
    K_D,j      = 2 sqrt(K_P,j)  ("unit" damping)  or  2 sqrt(m K_P,j)  ("mass")

with the motion's weights.  The motion and ``raw`` come from one
:class:`~dspolicy.learn.runtime.FieldRuntime` (its ``mix``), a second
implementation of the field on purpose (docs/method.md, section 2.9); the
sigmoid is the same formula as :func:`~dspolicy.improve.impedance.stiffness_map`,
written with ``out=`` buffers.  tests/improve/test_runtime_impedance.py checks it
against the stiffness profiles of :class:`~dspolicy.improve.impedance.ImpedanceRollouts`.
No array is allocated per call.
"""

from __future__ import annotations

import numpy as np

from ..learn.runtime import FieldRuntime
from .impedance import DEFAULT_MASS, check_damping, check_k_bounds

__all__ = ["ImpedanceRuntime"]


class ImpedanceRuntime:
    """``(f(x_d), K_P(x_d), K_D(x_d))`` of a variable-impedance policy for one state, without allocation per call.

    Parameters
    ----------
    model : MixtureDS
        The motion model (an improved policy's model; its weights are those
        of the stiffness policy).
    stiffness : array (K d (d+1),) or (K, d, d+1)
        The stiffness parameters (60): the policy's extra entries
        ``theta[policy.n_motion:]``, laid out (component, axis, [coefficients
        of ``x_d``, bias]).
    k_bounds : (K_min, K_max)
    damping : {"unit", "mass"}
    mass : float
        ``m`` of ``damping = "mass"``.

    Examples
    --------
    >>> import numpy as np
    >>> from dspolicy.learn import StableDS
    >>> model = StableDS.from_arrays(np.ones(1), np.zeros((1, 2)), np.eye(2)[None], -np.eye(2)[None], np.zeros(2))
    >>> rt = ImpedanceRuntime(model, np.zeros(6), (100.0, 900.0))
    >>> v, k, kd = rt(np.array([1.0, 0.0]))
    >>> k
    array([500., 500.])
    """

    def __init__(self, model, stiffness, k_bounds, *, damping="unit", mass=DEFAULT_MASS):
        K, d = np.shape(model.means_x_)
        th = np.asarray(stiffness, float)
        if th.size != K * d * (d + 1) or th.ndim not in (1, 3) or not np.all(np.isfinite(th)):
            raise ValueError(f"stiffness must be K d (d+1) = {K * d * (d + 1)} finite numbers, (K, d, d+1) = "
                             f"({K}, {d}, {d + 1}), got shape {th.shape}")
        self.damping, mass = check_damping(damping, mass)
        self.k_bounds = check_k_bounds(k_bounds)
        self.mass = mass
        self.field = FieldRuntime(model, mix=th.reshape(K, d, d + 1))
        kmin, kmax = self.k_bounds
        self._half_range = 0.5 * (kmax - kmin)
        self._kmid = kmin + self._half_range
        self._kd_factor = 4.0 * (mass if damping == "mass" else 1.0)  # K_D = sqrt(4 m K_P)
        self._v = np.empty(d)
        self._k = np.empty(d)
        self._kd = np.empty(d)
        self._views = tuple(a.view() for a in (self._v, self._k, self._kd))
        for a in self._views:
            a.flags.writeable = False

    def __call__(self, x_d):
        """``(f(x_d), K_P, K_D)``, each (d,): the runtime's own read-only buffers, overwritten by the next call.

        Raises
        ------
        DataError
            As :meth:`FieldRuntime.velocity`.
        """
        self.field.velocity(x_d, out=self._v)
        k = self._k
        np.multiply(self.field.mixed, 0.5, out=k)
        np.tanh(k, out=k)
        np.multiply(k, self._half_range, out=k)
        np.add(k, self._kmid, out=k)  # K_min + (K_max - K_min) (1 + tanh(raw / 2)) / 2
        np.multiply(k, self._kd_factor, out=self._kd)
        np.sqrt(self._kd, out=self._kd)
        return self._views

    def __repr__(self):
        return (f"ImpedanceRuntime(d={self.field.n_dims}, K={self.field.n_components}, k_bounds={self.k_bounds}, "
                f"damping={self.damping!r}, mass={self.mass})")
