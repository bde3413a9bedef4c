"""A field for control loops: ``f(x)`` for one state in NumPy, without JAX; docs/method.md, section 2.8.

:class:`FieldRuntime` (``model.runtime()``) evaluates the field of a fitted
:class:`~dspolicy.learn.mixture.MixtureDS` at one state ``x`` (d,) in a few
microseconds, for a 1 kHz Cartesian controller.  ``predict`` goes through
JAX dispatch (hundreds of microseconds per call, whatever the number of
points); this class uses only NumPy, on buffers allocated once, in its
constructor, and allocates no array per call.

It is a **second implementation of the field on purpose**.  The reference is
:func:`dspolicy.learn.field.field`, which ``predict``, ``simulate`` and the
rollouts trace; this one restates the same formulas, written for one state
with preallocated buffers (``out=`` everywhere), and computes::

    z_k   = P_k x - P_k mu_k                           (one product with [x; 1])
    l_k   = log pi_k + log |P_k| - 1/2 |z_k|^2          (the log densities, up to -d/2 log 2 pi)
    w_k   = exp(l_k - max_i l_i) / sum_i exp(l_i - max_i l_i)           (6), log-sum-exp
    f(x)  = sum_k w_k (A_k x + b_k)                                     (5)

with the speed law of section 3.10 where the model has ``speed_A_``
(``|f_s(x)| f(x) / |f(x)|``, ``f_s(x) = sum_{k < K_s} w'_k S_k (x - x_g)``,
``w'`` the weights of the first ``K_s`` components alone), and, with
``max_speed``, the cap ``f(x) min(1, max_speed / |f(x)|)``.  The tests check
it against ``predict`` to ``1e-12`` on random models and points, far from the
data too (tests/learn/test_runtime.py); ``benchmarks/bench_runtime.py``
times it against ``predict``.  The weight parameters come from
:func:`dspolicy.learn.field.weight_params`, the reference's own.
"""

from __future__ import annotations

import math

import numpy as np

from ..exceptions import DataError
from . import field

__all__ = ["FieldRuntime"]


class FieldRuntime:
    """The field ``f(x)`` of a fitted model for one state, in NumPy, without allocation per call.

    Parameters
    ----------
    model : MixtureDS
        A fitted model (``StableDS``, ``GMRDS``, an improved policy's model,
        with or without ``speed_A_`` and local components).  Its arrays are
        copied: later changes to the model do not reach the runtime.
    max_speed : float or None
        If given (> 0), the field is capped at that speed:
        ``f(x) min(1, max_speed / |f(x)|)``.

    Attributes
    ----------
    n_dims : int
        ``d``.
    n_components : int
        ``K``.
    max_speed : float or None

    Notes
    -----
    A second implementation of :func:`dspolicy.learn.field.field` (see the
    module docstring), checked against ``predict``.  Not thread-safe: one
    runtime per thread (they are cheap).

    Examples
    --------
    >>> import numpy as np
    >>> from dspolicy.learn import StableDS
    >>> model = StableDS.from_arrays(np.ones(1), np.zeros((1, 2)), np.eye(2)[None], -np.eye(2)[None], np.zeros(2))
    >>> rt = model.runtime()
    >>> rt(np.array([1.0, 2.0]))
    array([-1., -2.])
    """

    def __init__(self, model, max_speed=None):
        model._check_fitted()
        if max_speed is not None:
            max_speed = float(max_speed)
            if not (math.isfinite(max_speed) and max_speed > 0):
                raise ValueError(f"max_speed must be a positive finite number or None, got {max_speed}")
        self.max_speed = max_speed
        wp = field.weight_params(model.priors_, model.means_x_, model.covariances_x_)
        K, d = np.shape(model.means_x_)
        self.n_dims, self.n_components = int(d), int(K)
        self._shape = (self.n_dims,)
        # [P_k | -P_k mu_k] and [A_k | b_k], stacked over k: (K d, d + 1), one product each with [x; 1]
        self._P1 = np.ascontiguousarray(np.concatenate([wp.prec.reshape(K * d, d), -wp.prec_mu.reshape(K * d, 1)],
                                                       axis=1))
        # [A_k | b_k] with a last row [0 .. 0 | 1]: the rows of V = [A_k x + b_k; 1], (K (d + 1), d + 1), so that
        # one product e @ V gives the unnormalised field and the weights' sum together
        AB = np.zeros((K, d + 1, d + 1))
        AB[:, :d, :d] = model.A_
        AB[:, :d, d] = model.b_
        AB[:, d, d] = 1.0
        self._AB = AB.reshape(K * (d + 1), d + 1)
        self._half = np.full(d, -0.5)
        self._c = np.array(wp.c, float)  # log pi_k + log |P_k|
        self._x1 = np.ones(d + 1)
        self._x = self._x1[:d]
        self._z = np.empty(K * d)
        self._z2 = self._z.reshape(K, d)
        self._logp = np.empty(K)
        self._e = np.empty(K)
        self._V = np.empty(K * (d + 1))
        self._V2 = self._V.reshape(K, d + 1)
        self._f1 = np.empty(d + 1)
        self._f = self._f1[:d]
        self._view = self._f.view()
        self._view.flags.writeable = False
        speed_A = getattr(model, "speed_A_", None)
        if speed_A is None:
            self._S = None
        else:
            S = np.asarray(speed_A, float)
            self._Ks = int(S.shape[0])
            self._S = np.ascontiguousarray(S.reshape(self._Ks * d, d))
            self._goal = np.array(model.attractor_, float)
            self._y = np.empty(d)
            self._Sy = np.empty(self._Ks * d)
            self._Sy2 = self._Sy.reshape(self._Ks, d)
            self._es = self._e[: self._Ks]
            self._ls = self._logp[: self._Ks]
            self._es_own = np.empty(self._Ks)
            self._fs = np.empty(d)

    def _as_state(self, x):
        x = np.asarray(x, dtype=float)
        if x.shape != self._shape:
            raise DataError(f"x must be one state of shape ({self.n_dims},), got shape {x.shape}")
        return x

    def velocity(self, x, out=None):
        """``f(x)`` for one state.

        Parameters
        ----------
        x : array (d,)
        out : ndarray (d,) or None
            Where to write the velocity.  None: the runtime's own buffer is
            returned, read-only, and overwritten by the next call (copy it to
            keep it).

        Returns
        -------
        ndarray (d,)

        Raises
        ------
        DataError
            If ``x`` has another shape, or gives no finite weights (NaN, inf,
            or so large that the squared distances overflow).
        """
        if getattr(x, "shape", None) != self._shape:
            x = self._as_state(x)
        self._x[...] = x
        z, logp, e = self._z, self._logp, self._e
        np.dot(self._P1, self._x1, out=z)  # P_k x - P_k mu_k
        np.multiply(z, z, out=z)
        np.dot(self._z2, self._half, out=logp)  # -1/2 |z_k|^2
        np.add(logp, self._c, out=logp)
        np.subtract(logp, max(logp.tolist()), out=e)
        np.exp(e, out=e)
        np.dot(self._AB, self._x1, out=self._V)  # [A_k x + b_k; 1]
        f1, f = self._f1, self._f
        np.dot(e, self._V2, out=f1)  # [sum_k e_k (A_k x + b_k); sum_k e_k]
        s = float(f1[-1])
        if not math.isfinite(s):
            raise DataError(f"x gives no finite weights (NaN, inf or too far out): {self._x.tolist()}")
        np.divide(f, s, out=f)
        if self._S is not None:
            self._keep_speed(s)
        if self.max_speed is not None:
            n = math.hypot(*f.tolist())
            if n > self.max_speed:
                np.multiply(f, self.max_speed / n, out=f)
        if out is None:
            return self._view
        out[...] = f
        return out

    __call__ = velocity

    def _keep_speed(self, s):
        """``f <- |f_s| f / |f|`` (docs/method.md, section 3.10), with the weights of ``velocity``."""
        f, fs = self._f, self._fs
        np.subtract(self._x, self._goal, out=self._y)
        np.dot(self._S, self._y, out=self._Sy)  # S_k (x - x_g)
        if self._Ks == self.n_components:
            np.dot(self._e, self._Sy2, out=fs)
        else:  # the first K_s components alone, normalised by their own largest log density
            es = self._es_own
            np.subtract(self._ls, max(self._ls.tolist()), out=es)
            np.exp(es, out=es)
            s = float(es.sum())
            np.dot(es, self._Sy2, out=fs)
        n = math.hypot(*f.tolist())
        if n > 0:
            np.multiply(f, math.hypot(*fs.tolist()) / (s * n), out=f)
        else:
            f[...] = 0.0

    def __repr__(self):
        return (f"FieldRuntime(d={self.n_dims}, K={self.n_components}, "
                f"speed_law={self._S is not None}, max_speed={self.max_speed})")
