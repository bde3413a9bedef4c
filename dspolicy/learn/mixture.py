"""Mixture dynamical systems ``xdot = f(x)`` and the unconstrained GMR baseline; docs/method.md, 2.1-2.2.

:class:`MixtureDS` holds what every GMR dynamical system shares: the weights'
position marginal (``priors_``, ``means_x_``, ``covariances_x_``), the local
linear systems (``A_``, ``b_``), the ``attractor_`` ``x_g``, and the velocity
covariances ``velocity_covariances_`` ``Q_k`` of the components.  These
arrays are set in one place, :meth:`MixtureDS._set_fitted`, through which
every constructor goes (``fit``, :meth:`MixtureDS.from_arrays`,
:meth:`MixtureDS.with_arrays`, loading a file).  The joint GMM over
``[x; xdot]`` (``means_``, ``covariances_``) is derived from them by
:func:`joint_gmm`, so it can never disagree with the DS.  A MixtureDS
predicts velocities, simulates batched reproductions, reports the stability
condition (41) and saves to JSON.

:class:`GMRDS` fits the joint GMM over ``[x; xdot]`` by EM and reads the DS
off it with (7)-(8) (:func:`conditional_of_joint`).  Nothing makes it
stable: it is the baseline that the constrained
:class:`~dspolicy.learn.stable.StableDS` improves on.
"""

from __future__ import annotations

import copy
import logging
from functools import partial

import numpy as np

from .._jax import jax, jnp, to_device
from ..exceptions import DataError, ModelFileError, NotFittedError
from . import field, modelio, stability
from .estimator import Estimator
from .fitdata import as_fit_data, resolve_n_components, resolve_seed, rms_radius
from .gmm import GMM
from .runtime import FieldRuntime

__all__ = ["MixtureDS", "GMRDS", "joint_gmm", "conditional_of_joint"]

logger = logging.getLogger(__name__)


def joint_gmm(means_x, covariances_x, A, b, Q):
    """The joint GMM over ``[x; xdot]`` whose components have ``p(xdot | x, k) = N(A_k x + b_k, Q_k)``.

    Parameters
    ----------
    means_x : array (K, d)
    covariances_x : array (K, d, d)
    A : array (K, d, d)
    b : array (K, d)
    Q : array (K, d, d)

    Returns
    -------
    means : ndarray (K, 2d)
        ``[mu_k; A_k mu_k + b_k]``.
    covariances : ndarray (K, 2d, 2d)
        ``[[S_k, S_k A_k^T], [A_k S_k, A_k S_k A_k^T + Q_k]]``, positive
        definite whenever ``S_k`` and ``Q_k`` are (its Schur complement is
        ``Q_k``).
    """
    S = np.asarray(covariances_x, float)
    A = np.asarray(A, float)
    AS = A @ S
    means = np.hstack([means_x, np.einsum("kij,kj->ki", A, means_x) + b])
    covs = np.block([[S, np.swapaxes(AS, 1, 2)], [AS, AS @ np.swapaxes(A, 1, 2) + Q]])
    return means, covs


def conditional_of_joint(means, covariances):
    """GMR, paper (7)-(8): the local systems of a joint GMM over ``[x; xdot]``.

    Parameters
    ----------
    means : array (K, 2d)
    covariances : array (K, 2d, 2d)

    Returns
    -------
    A : ndarray (K, d, d)
        ``S_k^{xdot x} (S_k^xx)^-1`` (solved, not inverted).
    b : ndarray (K, d)
        ``mu_k^xdot - A_k mu_k^x``.
    Q : ndarray (K, d, d)
        The conditional covariance ``S_k^{xdot xdot} - A_k S_k^{x xdot}``.
    """
    means = np.asarray(means, float)
    C = np.asarray(covariances, float)
    d = means.shape[1] // 2
    if means.ndim != 2 or C.shape != (means.shape[0], 2 * d, 2 * d):
        raise ValueError(f"a joint GMM needs means (K, 2d) and covariances (K, 2d, 2d), got {means.shape} "
                         f"and {C.shape}")
    A = np.swapaxes(np.linalg.solve(C[:, :d, :d], np.swapaxes(C[:, d:, :d], 1, 2)), 1, 2)
    b = means[:, d:] - np.einsum("kij,kj->ki", A, means[:, :d])
    Q = C[:, d:, d:] - A @ C[:, :d, d:]
    return A, b, stability.sym(Q)


class MixtureDS(Estimator):
    """Shared behaviour of fitted GMR dynamical systems.

    Learned attributes (set by :meth:`_set_fitted` only):

    ``priors_`` (K,), ``means_x_`` (K, d), ``covariances_x_`` (K, d, d),
    ``A_`` (K, d, d), ``b_`` (K, d), ``attractor_`` (d,),
    ``velocity_covariances_`` (K, d, d); ``speed_A_`` (K_s, d, d), ``K_s <= K``, or None;
    ``lyapunov_matrix_`` (d, d) or None: ``P`` of the model's Lyapunov function
    ``(x - x_g)^T P (x - x_g)`` (None: ``1/2 |x - x_g|^2``; docs/method.md, section 2.11).

    With ``speed_A_ = S`` the field keeps the speed of
    ``f_s(x) = sum_{k < K_s} w'_k(x) S_k (x - x_g)``, ``w'`` the weights of the
    first ``K_s`` components alone (all of them for ``K_s = K``; fewer after
    local components, docs/method.md, section 3.11):
    ``f(x) = |f_s(x)| g(x) / |g(x)|`` with ``g(x) = sum_k w_k(x) (A_k x + b_k)``
    (an improved policy that keeps the imitated DS's speed; docs/method.md,
    section 3.10).  The joint GMM describes ``g``.

    A model's ``max_speed`` parameter (None, or a speed in the data's units
    per second) caps the speed of the field that ``predict`` and ``simulate``
    evaluate, after the speed law: ``f(x) min(1, max_speed / |f(x)|)``
    (docs/method.md, section 2.8).  It is a constructor parameter, so
    ``get_params``, ``set_params``, scikit-learn's ``clone`` and the model file
    carry it; a fitted model gets one with :meth:`with_max_speed` or
    ``set_params(max_speed=...)``, without refitting.  The fit ignores it.
    """

    #: margin used by :meth:`check_stability` when none is given
    _default_eps = 0.0
    #: whether ``b_k = -A_k x_g`` holds by construction (then ``b`` is derived, never given)
    _tied_bias = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        modelio.register(cls)

    # -- the fitted arrays ------------------------------------------------------
    def _set_fitted(self, priors, means_x, covariances_x, A, attractor, *, b=None, velocity_covariances=None,
                    speed_A=None, lyapunov_matrix=None):
        """The one place where the fitted arrays are set (copies, float)."""
        means_x = np.array(means_x, float)
        covariances_x = np.array(covariances_x, float)
        K, d = means_x.shape
        A = np.array(A, float)
        attractor = np.array(attractor, float).reshape(-1)
        if b is None:
            if not self._tied_bias:
                raise ValueError(f"{type(self).__name__} needs b")
            b = -np.einsum("kij,j->ki", A, attractor)
        if velocity_covariances is None:  # an isotropic, negligible velocity noise
            scale2 = float(np.mean(np.trace(covariances_x, axis1=1, axis2=2))) / d or 1.0
            velocity_covariances = np.broadcast_to(1e-8 * scale2 * np.eye(d), (K, d, d))
        self.priors_ = np.array(priors, float).reshape(-1)
        self.means_x_ = means_x
        self.covariances_x_ = covariances_x
        self.A_ = A
        self.b_ = np.array(b, float)
        self.attractor_ = attractor
        self.velocity_covariances_ = np.array(velocity_covariances, float)
        self.speed_A_ = None if speed_A is None else np.array(speed_A, float)
        self.lyapunov_matrix_ = stability.check_lyapunov(lyapunov_matrix, d, "lyapunov_matrix")
        shapes = {"priors": (self.priors_.shape, (K,)), "covariances_x": (self.covariances_x_.shape, (K, d, d)),
                  "A": (self.A_.shape, (K, d, d)), "b": (self.b_.shape, (K, d)),
                  "attractor": (self.attractor_.shape, (d,)),
                  "velocity_covariances": (self.velocity_covariances_.shape, (K, d, d))}
        if self.speed_A_ is not None:
            K_s = self.speed_A_.shape[0] if self.speed_A_.ndim == 3 and 1 <= self.speed_A_.shape[0] <= K else K
            shapes["speed_A"] = (self.speed_A_.shape, (K_s, d, d))
        bad = {k: v for k, v in shapes.items() if v[0] != v[1]}
        if bad:
            raise ValueError("inconsistent shapes: " + ", ".join(f"{k} {v[0]}, expected {v[1]}"
                                                                 for k, v in bad.items()))

    @classmethod
    def from_arrays(cls, priors, means_x, covariances_x, A, attractor, *, b=None, velocity_covariances=None,
                    speed_A=None, lyapunov_matrix=None, fit_info=None, **params):
        """A fitted model from its arrays, without fitting.

        Parameters
        ----------
        priors : array (K,)
        means_x : array (K, d)
        covariances_x : array (K, d, d)
        A : array (K, d, d)
        attractor : array (d,)
        b : array (K, d) or None
            Required for a :class:`GMRDS`; a :class:`StableDS` has
            ``b_k = -A_k x_g``.
        velocity_covariances : array (K, d, d) or None
            ``Q_k``; None: a negligible isotropic noise (``1e-8`` of the
            mean position variance).
        speed_A : array (K_s, d, d) or None, ``K_s <= K``
            ``S_k``: the field keeps the speed of ``sum_{k < K_s} w'_k S_k (x - x_g)``
            (see :class:`MixtureDS`); None: the plain GMR field.
        lyapunov_matrix : array (d, d) or None
            ``P > 0`` of the Lyapunov function ``(x - x_g)^T P (x - x_g)`` (section 2.11); None: (41)'s.
        fit_info : dict or None
            Kept as ``fit_info_`` (where the arrays came from).
        **params
            Constructor arguments (``n_components`` is set from ``priors``).

        Returns
        -------
        MixtureDS
        """
        params.setdefault("n_components", int(np.shape(priors)[0]))
        model = cls(**params)
        model._set_fitted(priors, means_x, covariances_x, A, attractor, b=b,
                          velocity_covariances=velocity_covariances, speed_A=speed_A,
                          lyapunov_matrix=lyapunov_matrix)
        if fit_info is not None:
            model.fit_info_ = dict(fit_info)
        model._validate_fitted()
        return model

    def with_arrays(self, **changes):
        """A copy with some fitted arrays replaced (names as in :meth:`from_arrays`).

        Everything else (settings, fit information) is copied; the joint GMM
        follows, since it is derived.  A :class:`StableDS` re-derives
        ``b_k = -A_k x_g`` unless ``b`` is given.
        """
        self._check_fitted()
        names = ("priors", "means_x", "covariances_x", "A", "attractor", "b", "velocity_covariances", "speed_A",
                 "lyapunov_matrix")
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise TypeError(f"with_arrays: unknown array(s) {unknown}; expected {list(names)}")
        arrays = {n: changes.get(n, getattr(self, n + "_")) for n in names}
        if self._tied_bias and "b" not in changes:
            arrays["b"] = None
        out = copy.deepcopy(self)
        out._set_fitted(arrays.pop("priors"), arrays.pop("means_x"), arrays.pop("covariances_x"),
                        arrays.pop("A"), arrays.pop("attractor"), **arrays)
        out._validate_fitted()
        return out

    def _validate_fitted(self):
        """Class-specific checks of the fitted arrays (a StableDS checks (41))."""

    @property
    def means_(self):
        """array (K, 2d): means of the joint GMM over ``[x; xdot]`` (derived, :func:`joint_gmm`)."""
        self._check_fitted()
        return joint_gmm(self.means_x_, self.covariances_x_, self.A_, self.b_, self.velocity_covariances_)[0]

    @property
    def covariances_(self):
        """array (K, 2d, 2d): covariances of the joint GMM over ``[x; xdot]`` (derived)."""
        self._check_fitted()
        return joint_gmm(self.means_x_, self.covariances_x_, self.A_, self.b_, self.velocity_covariances_)[1]

    # -- evaluation ---------------------------------------------------------
    @property
    def n_components_(self):
        return int(self.priors_.shape[0])

    @property
    def n_dims_(self):
        return int(self.means_x_.shape[1])

    def _check_fitted(self):
        if not hasattr(self, "A_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit() first")

    def kernel_params(self):
        """The model as JAX arrays for :func:`dspolicy.learn.field.field`:
        ``(WeightParams, A, b, speed, max_speed)``, ``speed`` None or ``(speed_A, x_g)``, ``max_speed`` None or a
        float (the speed limit, docs/method.md, section 2.8)."""
        self._check_fitted()
        wp = field.weight_params(self.priors_, self.means_x_, self.covariances_x_)
        speed = None if self.speed_A_ is None else (to_device(self.speed_A_), to_device(self.attractor_))
        return (field.WeightParams(*(to_device(a) for a in wp)), to_device(self.A_), to_device(self.b_),
                speed, field.check_max_speed(self.max_speed))

    def _checked_param(self, key, value):
        """``set_params`` refuses a bad ``max_speed`` (field.check_max_speed), naming it."""
        return field.check_max_speed(value) if key == "max_speed" else value

    def with_max_speed(self, max_speed):
        """A copy of this fitted model whose speed is capped at ``max_speed`` (data units per second; None: no
        limit), ``f(x) min(1, max_speed / |f(x)|)`` (docs/method.md, section 2.8), without refitting.

        The same as ``copy.deepcopy(model).set_params(max_speed=max_speed)``.
        Raises ``ValueError`` for a value that is not a positive number or None.
        """
        self._check_fitted()
        return copy.deepcopy(self).set_params(max_speed=max_speed)

    def _as_points(self, X):
        self._check_fitted()
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.n_dims_:
            raise DataError(f"expected points of shape (n, {self.n_dims_}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise DataError("points contain NaN or inf")
        return X

    def predict(self, X):
        """Velocities ``f(x)``.

        Parameters
        ----------
        X : array, shape (n, d)

        Returns
        -------
        Xdot : array, shape (n, d)
        """
        X = self._as_points(X)
        return np.asarray(_velocity_jit(to_device(X), *self.kernel_params()))

    def runtime(self):
        """The field for one state in NumPy, for control loops: a :class:`~dspolicy.learn.runtime.FieldRuntime`.

        A second implementation of :meth:`predict`, a few microseconds per
        call without JAX (docs/method.md, section 2.9), with the model's
        speed law and speed cap ``max_speed``.
        """
        return FieldRuntime(self)

    def weights(self, X):
        """Mixture weights ``w_k(x)``, shape (n, K)."""
        X = self._as_points(X)
        return np.asarray(_weights_jit(to_device(X), self.kernel_params()[0]))

    def simulate(self, x0, dt=0.01, n_steps=1000, method="euler"):
        """Integrate ``xdot = f(x)`` from a batch of starts with a fixed step.

        Parameters
        ----------
        x0 : array, shape (n_starts, d) or (d,)
        dt : float
            Time step in seconds.
        n_steps : int
        method : {"euler", "rk4"}
            Forward Euler (the LASA protocol's integrator) or classic RK4.

        Returns
        -------
        X : array, shape (n_starts, n_steps + 1, d)
            ``X[:, 0]`` is ``x0``.
        """
        x0 = self._as_points(x0)
        if method not in ("euler", "rk4"):
            raise ValueError(f"method must be 'euler' or 'rk4', got {method!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt}")
        n_steps = int(n_steps)
        if n_steps < 0:
            raise ValueError(f"n_steps must be >= 0, got {n_steps}")
        traj = _simulate_jit(to_device(x0), float(dt), self.kernel_params(), n_steps, method)
        return np.ascontiguousarray(np.swapaxes(np.asarray(traj), 0, 1))

    def check_stability(self, eps=None):
        """Report the stability condition (41); see :class:`~dspolicy.learn.stability.StabilityReport`.

        Under the model's own Lyapunov function (``lyapunov_matrix_``; docs/method.md, section 2.11).

        With ``speed_A_`` the report covers its matrices too (with
        ``b = -S_k x_g``): the speed-keeping field is stable when both are
        (docs/method.md, section 3.10).
        """
        self._check_fitted()
        eps = self._default_eps if eps is None else float(eps)
        A, b = self.A_, self.b_
        if self.speed_A_ is not None:
            A = np.concatenate([A, self.speed_A_])
            b = np.concatenate([b, -np.einsum("kij,j->ki", self.speed_A_, self.attractor_)])
        return stability.report(A, b, self.attractor_, eps, self.lyapunov_matrix_)

    # -- persistence --------------------------------------------------------
    def save(self, path):
        """Write the model as JSON (see :mod:`dspolicy.learn.modelio`)."""
        modelio.save_model(self, path)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`; it must be of this class."""
        model = modelio.load_model(path)
        if not isinstance(model, cls):
            raise ModelFileError(f"{path} holds a {type(model).__name__}, not a {cls.__name__}")
        return model

    def _extra_state(self):
        """State saved beside the arrays (JSON-able): the joint GMM, for reference, and ``Q_k``."""
        means, covs = joint_gmm(self.means_x_, self.covariances_x_, self.A_, self.b_, self.velocity_covariances_)
        return {"means": means.tolist(), "covariances": covs.tolist(),
                "velocity_covariances": self.velocity_covariances_.tolist()}

    def _read_extra_state(self, state):
        """Subclass state from a file's ``state`` section (after the arrays are set)."""

    @classmethod
    def _from_file(cls, params, arrays, state):
        """Build a model from a parsed model file (:func:`dspolicy.learn.modelio.model_from_dict`)."""
        try:
            model = cls(**params)
        except TypeError as exc:
            raise ModelFileError(f"bad constructor parameters: {exc}") from None
        try:
            if "velocity_covariances" in state:
                Q = np.asarray(state["velocity_covariances"], float)
            else:  # files written before Q was stored: the Schur complements of the joint GMM
                Q = conditional_of_joint(state["means"], state["covariances"])[2]
            model._set_fitted(arrays["priors"], arrays["means_x"], arrays["covariances_x"], arrays["A"],
                              arrays["attractor"], b=arrays["b"], velocity_covariances=Q,
                              speed_A=arrays.get("speed_A"), lyapunov_matrix=arrays.get("lyapunov_matrix"))
            model._read_extra_state(state)
        except (KeyError, TypeError, ValueError, np.linalg.LinAlgError) as exc:
            raise ModelFileError(f"bad 'state' section: {exc}") from None
        model._validate_file()
        return model

    def _validate_file(self):
        """Class-specific checks of a loaded model (raise ModelFileError)."""

@jax.jit
def _weights_jit(x, wp):
    return field.weights(x, wp, jnp)


@jax.jit
def _velocity_jit(x, wp, A, b, speed, max_speed):
    return field.field(x, wp, A, b, jnp, speed, max_speed)


@partial(jax.jit, static_argnames=("n_steps", "method"))
def _simulate_jit(x0, dt, params, n_steps, method):
    wp, A, b, speed, max_speed = params

    def f(x):
        return field.field(x, wp, A, b, jnp, speed, max_speed)

    def step(x, _):
        if method == "euler":
            x_new = x + dt * f(x)
        else:
            k1 = f(x)
            k2 = f(x + 0.5 * dt * k1)
            k3 = f(x + 0.5 * dt * k2)
            k4 = f(x + dt * k3)
            x_new = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x_new, x_new

    _, xs = jax.lax.scan(step, x0, None, length=n_steps)
    return jnp.concatenate([x0[None], xs], axis=0)


class GMRDS(MixtureDS):
    """Unconstrained GMR dynamical system fitted by EM, paper (2)-(8).

    Parameters
    ----------
    n_components : int or "bic"
        Number of Gaussians ``K``, or ``"bic"`` to choose it in
        ``1..max_components`` by BIC.
    max_components : int
        Largest K tried by BIC.
    reg_covar : float
        Diagonal regulariser of the covariances, relative to the data's
        variance.
    n_init : int
        EM restarts.
    random_state : int or None, default 0
        Seed of EM's initialisations (and of the BIC's).  ``None`` draws a
        fresh seed, as in scikit-learn; the seed used is ``seed_``
        (:func:`~dspolicy.learn.fitdata.resolve_seed`, the same rule as
        :class:`~dspolicy.learn.stable.StableDS`).
    max_speed : float > 0 or None
        Speed limit of the field (data units per second; docs/method.md,
        section 2.8), applied by ``predict`` and ``simulate``; the fit
        ignores it.  None: no limit.

    Attributes
    ----------
    priors_, means_x_, covariances_x_, A_, b_, attractor_, velocity_covariances_
        See :class:`MixtureDS`.
    means_ : array (K, 2d), covariances_ : array (K, 2d, 2d)
        The joint GMM over ``[x; xdot]``, as EM fitted it.
    log_likelihood_ : float
        EM's mean log-likelihood per sample (in the scaled coordinates of
        the fit).
    seed_ : int
        The seed the fit used.

    Notes
    -----
    Nothing constrains ``A_k`` or ``b_k``: the model may diverge or stop
    away from the attractor.  :meth:`check_stability` shows by how much (41)
    is violated.
    """

    def __init__(self, n_components=5, *, max_components=15, reg_covar=1e-4, n_init=1, random_state=0,
                 max_speed=None):
        self.n_components = n_components
        self.max_components = max_components
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.random_state = random_state
        self.max_speed = max_speed

    def fit(self, X, Xdot=None, attractor=None):
        """Fit by EM (see :func:`~dspolicy.learn.fitdata.as_fit_data` for the inputs). Returns self."""
        field.check_max_speed(self.max_speed)  # refused before the work, not at the first predict
        X, Xdot, attractor = as_fit_data(X, Xdot, attractor)
        d = X.shape[1]
        scale = rms_radius(X, attractor)
        Z = np.hstack([(X - attractor) / scale, Xdot / scale])
        seed = resolve_seed(self.random_state)
        K = resolve_n_components(self.n_components, Z, self.max_components, seed)
        gmm = GMM(n_components=K, reg_covar=self.reg_covar, n_init=self.n_init, random_state=seed).fit(Z)
        # back to the data's units: [x; xdot] = [x_g; 0] + scale * z
        means = np.concatenate([attractor, np.zeros(d)]) + scale * gmm.means_
        covs = scale**2 * gmm.covariances_
        A, b, Q = conditional_of_joint(means, covs)
        self._set_fitted(gmm.priors_, means[:, :d], covs[:, :d, :d], A, attractor, b=b, velocity_covariances=Q)
        self.log_likelihood_ = gmm.log_likelihood_
        self.seed_ = seed
        return self
