"""A field for control loops: ``f(x)`` for one state in NumPy, without JAX; docs/method.md, section 2.9.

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

    z_k   = [P_k x - P_k mu_k; sqrt(c_k - min_i c_i)]      (one product with [x; 1])
    l_k   = [-1/2 .. -1/2, 1] (z_k * z_k)                   = c_k - 1/2 |P_k (x - mu_k)|^2 - min_i c_i
            with c_k = log pi_k + log |P_k|                 (the log densities, up to a constant)
    w_k   = exp(l_k - max_i l_i) / sum_i exp(l_i - max_i l_i)           (6), log-sum-exp
    f(x)  = sum_k w_k (A_k x + b_k)                                     (5)

(a component with prior 0, weight 0 everywhere, is left out), with the
speed law of section 3.10 where the model has ``speed_A_``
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
    mix : array (K, n, d + 1) or None
        ``[M_k | c_k]``: another map of the field's form, evaluated with the
        same weights at every call, ``sum_k w_k(x) (M_k x + c_k)`` (n,), in
        :attr:`mixed` (the stiffness policy (60) of a variable-impedance
        policy, :mod:`dspolicy.improve.runtime`).  It costs no extra product:
        its rows join those of ``[A_k | b_k]``.

    Attributes
    ----------
    n_dims : int
        ``d``.
    n_components : int
        ``K``.
    max_speed : float or None
    mixed : ndarray (n,) or None
        With ``mix``: ``sum_k w_k(x) (M_k x + c_k)`` at the state of the last
        call (read-only, overwritten by the next call).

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

    def __init__(self, model, mix=None):
        model._check_fitted()
        #: the model's speed cap (docs/method.md, section 2.8), ``f(x) min(1, max_speed / |f(x)|)``; None: none
        self.max_speed = field.check_max_speed(model.max_speed)
        K, d = np.shape(model.means_x_)
        self.n_dims, self.n_components = int(d), int(K)
        self._shape = (self.n_dims,)
        n = 0
        if mix is not None:
            mix = np.asarray(mix, float)
            if mix.ndim != 3 or mix.shape[0] != K or mix.shape[2] != d + 1 or not np.all(np.isfinite(mix)):
                raise ValueError(f"mix must be finite, of shape ({K}, n, {d + 1}), got shape {mix.shape}")
            n = mix.shape[1]
        # a component with prior 0 has weight 0 everywhere (log pi_k = -inf): it is left out
        keep = np.asarray(model.priors_) > 0
        wp = field.weight_params(model.priors_[keep], model.means_x_[keep], model.covariances_x_[keep])
        Kr = int(keep.sum())
        # rows [P_k | -P_k mu_k], then [0 .. 0 | sqrt(c_k - min c)], c_k = log pi_k + log |P_k|: after squaring,
        # one product with [-1/2 .. -1/2, 1] gives l_k - min c = c_k - min c - 1/2 |P_k x - P_k mu_k|^2
        P1 = np.zeros((Kr, d + 1, d + 1))
        P1[:, :d, :d] = wp.prec
        P1[:, :d, d] = -wp.prec_mu
        P1[:, d, d] = np.sqrt(wp.c - wp.c.min())
        self._P1 = P1.reshape(Kr * (d + 1), d + 1)
        self._half = np.concatenate([np.full(d, -0.5), [1.0]])
        # [A_k | b_k], then a row [0 .. 0 | 1], then the rows of mix: V_k = [A_k x + b_k; 1; M_k x + c_k], so that
        # one product e @ V gives the unnormalised field, the weights' sum and the mixed map together
        AB = np.zeros((Kr, d + 1 + n, d + 1))
        AB[:, :d, :d] = model.A_[keep]
        AB[:, :d, d] = model.b_[keep]
        AB[:, d, d] = 1.0
        if n:
            AB[:, d + 1:] = mix[keep]
        self._AB = AB.reshape(Kr * (d + 1 + n), d + 1)
        self._x1 = np.ones(d + 1)
        self._x = self._x1[:d]
        self._z = np.empty(Kr * (d + 1))
        self._z2 = self._z.reshape(Kr, d + 1)
        self._logp = np.empty(Kr)
        self._e = np.empty(Kr)
        self._V = np.empty(Kr * (d + 1 + n))
        self._V2 = self._V.reshape(Kr, d + 1 + n)
        self._f1 = np.empty(d + 1 + n)
        self._f = self._f1[:d]
        self._mixed = self._f1[d + 1:] if n else None
        self.mixed = None
        if n:
            self.mixed = self._mixed.view()
            self.mixed.flags.writeable = False
        self._view = self._f.view()
        self._view.flags.writeable = False
        speed_A = getattr(model, "speed_A_", None)
        if speed_A is None:
            self._S = None
        else:
            S = np.asarray(speed_A, float)
            S = S[keep[: S.shape[0]]]
            self._Ks = int(S.shape[0])  # the first K_s components, those with prior 0 left out
            if self._Ks == 0:
                raise ValueError("every component of the speed law (speed_A) has prior 0")
            self._all_speed = self._Ks == Kr
            self._S = np.ascontiguousarray(S.reshape(self._Ks * d, d))
            self._goal = np.array(model.attractor_, float)
            self._y = np.empty(d)
            self._Sy = np.empty(self._Ks * d)
            self._Sy2 = self._Sy.reshape(self._Ks, d)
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
        if not all(map(math.isfinite, self._x.tolist())):
            raise DataError(f"x must be finite, got {self._x.tolist()}")
        z, logp, e = self._z, self._logp, self._e
        np.dot(self._P1, self._x1, out=z)  # [P_k x - P_k mu_k; sqrt(c_k - min c)]
        np.multiply(z, z, out=z)
        np.dot(self._z2, self._half, out=logp)  # c_k - min c - 1/2 |z_k|^2
        np.subtract(logp, max(logp.tolist()), out=e)
        np.exp(e, out=e)
        np.dot(self._AB, self._x1, out=self._V)  # [A_k x + b_k; 1; M_k x + c_k]
        f1, f = self._f1, self._f
        np.dot(e, self._V2, out=f1)  # [sum_k e_k (A_k x + b_k); sum_k e_k; sum_k e_k (M_k x + c_k)]
        s = float(f1[self.n_dims])
        if not math.isfinite(s):
            raise DataError(f"x gives no finite weights (NaN, inf or too far out): {self._x.tolist()}")
        np.divide(f, s, out=f)
        if self._mixed is not None:
            np.divide(self._mixed, s, out=self._mixed)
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
        if self._all_speed:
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
