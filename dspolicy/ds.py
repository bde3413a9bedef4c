"""Mixture dynamical systems ``xdot = f(x)`` and the unconstrained GMR baseline.

:class:`MixtureDS` holds what every GMR dynamical system shares: the weights'
position marginal (``priors_``, ``means_x_``, ``covariances_x_``), the local
linear systems (``A_``, ``b_``) and the ``attractor_`` ``x_g``.  It predicts
velocities, simulates batched reproductions, reports the stability condition
(41), and saves to JSON.

:class:`GMRDS` fits the joint GMM over ``[x; xdot]`` by EM and reads the DS
off it with (7)-(8).  Nothing makes it stable: it is the baseline that the
constrained :class:`~dspolicy.stable.StableDS` improves on.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from functools import partial

import numpy as np

from . import gmr
from ._jax import jax, jnp
from .exceptions import DataError
from .gmm import GMM, select_n_components_bic

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StabilityReport:
    """The sufficient condition (41) for global asymptotic stability at ``x_g``.

    Attributes
    ----------
    max_sym_eig : float
        Largest eigenvalue of ``A_k + A_k^T`` over all components ``k``.
    max_bias_residual : float
        Largest ``|b_k + A_k x_g|`` over all components.
    eps : float
        Margin required: ``max_sym_eig <= -eps``.
    stable : bool
        Whether both parts of (41) hold (with the margin).
    """

    max_sym_eig: float
    max_bias_residual: float
    eps: float
    stable: bool

    def as_dict(self):
        return asdict(self)


def stability_report(A, b, attractor, eps=0.0):
    """Evaluate (41) for local systems ``A`` (K, d, d), ``b`` (K, d).

    A tiny tolerance, relative to the size of ``A``, absorbs floating-point
    round-off; it is far below any margin in use.
    """
    A = np.asarray(A, float)
    b = np.asarray(b, float)
    attractor = np.asarray(attractor, float)
    sym = A + np.swapaxes(A, 1, 2)
    max_eig = float(np.max(np.linalg.eigvalsh(sym)))
    residual = float(np.max(np.linalg.norm(b + np.einsum("kij,j->ki", A, attractor), axis=1)))
    scale = 1.0 + float(np.max(np.abs(A)))
    tol = 1e-9 * scale
    stable = (
        max_eig <= -eps + tol
        and max_eig < 0.0
        and residual <= tol * (1.0 + float(np.linalg.norm(attractor)))
    )
    return StabilityReport(max_eig, residual, float(eps), bool(stable))


def precision_factors(covariances):
    """Lower-triangular ``P_k`` with ``S_k^-1 = P_k^T P_k``, shape (K, d, d)."""
    import scipy.linalg

    L = np.linalg.cholesky(covariances)
    eye = np.eye(L.shape[-1])
    return np.stack([scipy.linalg.solve_triangular(Lk, eye, lower=True) for Lk in L])


def demo_positions(X):
    """Positions per demonstration, (n_demos, n_steps, d), from any fit input.

    A 2-D array is one demonstration.  Ragged Demonstrations are padded by
    holding the end point.
    """
    if hasattr(X, "stacked") and hasattr(X, "positions"):
        return np.asarray(X.positions, float)
    X = np.asarray(X, float)
    return X if X.ndim == 3 else X[None]


def as_fit_data(X, Xdot=None, attractor=None):
    """Validate fit inputs and stack them into samples.

    Parameters
    ----------
    X : Demonstrations, or array (n_demos, n_steps, d), or array (n, d)
        Positions.  A 2-D array is read as one demonstration in time order,
        so its last row is the end point.
    Xdot : array, same shape as ``X``, or None for Demonstrations
    attractor : array (d,) or None
        Defaults to the mean of the demonstrations' end points.

    Returns
    -------
    X : array (n, d)
    Xdot : array (n, d)
    attractor : array (d,)
    """
    if hasattr(X, "stacked") and hasattr(X, "end_points"):  # a Demonstrations
        demos = X
        X, Xdot = demos.stacked()
        ends = demos.end_points
        if attractor is None:
            attractor = demos.goal
    else:
        if Xdot is None:
            raise DataError("Xdot is required unless X is a Demonstrations object")
        X = np.asarray(X, dtype=float)
        Xdot = np.asarray(Xdot, dtype=float)
        if X.shape != Xdot.shape:
            raise DataError(f"X and Xdot have different shapes: {X.shape} and {Xdot.shape}")
        if X.ndim == 3:
            ends = X[:, -1, :]
            X = X.reshape(-1, X.shape[-1])
            Xdot = Xdot.reshape(-1, Xdot.shape[-1])
        elif X.ndim == 2:
            ends = X[-1:, :]
        else:
            raise DataError(f"X must have shape (n, d) or (n_demos, n_steps, d), got {X.shape}")
    if X.shape[0] < 3:
        raise DataError(f"need at least 3 samples, got {X.shape[0]}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Xdot))):
        raise DataError("positions or velocities contain NaN or inf")
    if not np.any(np.abs(Xdot) > 1e-12 * max(1.0, float(np.max(np.abs(X))))):
        raise DataError("all velocities are zero: there is no motion to learn")
    if attractor is None:
        attractor = np.mean(ends, axis=0)
    attractor = np.asarray(attractor, dtype=float).reshape(-1)
    if attractor.shape != (X.shape[1],):
        raise DataError(f"attractor has dimension {attractor.size}, data has {X.shape[1]}")
    if not np.all(np.isfinite(attractor)):
        raise DataError("attractor contains NaN or inf")
    return X, Xdot, attractor


def resolve_n_components(n_components, Z, max_components, random_state):
    """An int K, or ``"bic"``: K chosen by the BIC of EM on samples ``Z``."""
    n = Z.shape[0]
    if isinstance(n_components, str):
        if n_components.lower() != "bic":
            raise ValueError(f"n_components must be an int or 'bic', got {n_components!r}")
        K, _ = select_n_components_bic(Z, max_components, random_state=random_state)
        return K
    K = int(n_components)
    if K < 1:
        raise ValueError(f"n_components must be >= 1, got {K}")
    if K > n:
        raise DataError(f"more components ({K}) than samples ({n})")
    return K


class MixtureDS:
    """Shared behaviour of fitted GMR dynamical systems.

    Subclasses set the learned attributes in ``fit``:

    ``priors_`` (K,), ``means_x_`` (K, d), ``covariances_x_`` (K, d, d),
    ``A_`` (K, d, d), ``b_`` (K, d), ``attractor_`` (d,).
    """

    #: margin used by :meth:`check_stability` when none is given
    _default_eps = 0.0

    # -- evaluation ---------------------------------------------------------
    @property
    def n_components_(self):
        return int(self.priors_.shape[0])

    @property
    def n_dims_(self):
        return int(self.means_x_.shape[1])

    def _check_fitted(self):
        if not hasattr(self, "A_"):
            raise RuntimeError(f"this {type(self).__name__} is not fitted yet; call fit() first")

    def kernel_params(self):
        """The model as a tuple of JAX arrays for :mod:`dspolicy.gmr`.

        Returns ``(log_priors, means_x, prec_x, A, b)`` where ``prec_x`` are
        the precision factors ``P_k = chol(S_k^xx)^-1``.
        """
        self._check_fitted()
        with np.errstate(divide="ignore"):
            log_priors = np.log(self.priors_)
        prec = precision_factors(self.covariances_x_)
        return tuple(jnp.asarray(a) for a in (log_priors, self.means_x_, prec, self.A_, self.b_))

    def _as_points(self, X):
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
        return np.asarray(_velocity_jit(jnp.asarray(X), *self.kernel_params()))

    def weights(self, X):
        """Mixture weights ``w_k(x)``, shape (n, K)."""
        X = self._as_points(X)
        return np.asarray(_weights_jit(jnp.asarray(X), *self.kernel_params()[:3]))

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
        traj = _simulate_jit(jnp.asarray(x0), float(dt), self.kernel_params(), n_steps, method)
        return np.asarray(jnp.swapaxes(traj, 0, 1))

    def check_stability(self, eps=None):
        """Report the stability condition (41); see :class:`StabilityReport`."""
        self._check_fitted()
        eps = self._default_eps if eps is None else float(eps)
        return stability_report(self.A_, self.b_, self.attractor_, eps)

    # -- persistence --------------------------------------------------------
    def save(self, path):
        """Write the model as JSON (see :mod:`dspolicy.modelio`)."""
        from .modelio import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`."""
        from .modelio import load_model

        model = load_model(path)
        if not isinstance(model, cls):
            from .exceptions import ModelFileError

            raise ModelFileError(f"{path} holds a {type(model).__name__}, not a {cls.__name__}")
        return model

    def _extra_state(self):
        """Subclass state saved beside the arrays (JSON-able)."""
        return {}

    def _set_extra_state(self, state):
        pass

    def get_params(self):
        """Constructor arguments, as in scikit-learn."""
        import inspect

        names = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        return {n: getattr(self, n) for n in names}

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


_weights_jit = jax.jit(gmr.weights)


@jax.jit
def _velocity_jit(x, log_priors, means, chol, A, b):
    return gmr.velocity(x, log_priors, means, chol, A, b)


@partial(jax.jit, static_argnames=("n_steps", "method"))
def _simulate_jit(x0, dt, params, n_steps, method):
    def f(x):
        return gmr.velocity(x, *params)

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
    random_state : int or None

    Attributes
    ----------
    priors_, means_x_, covariances_x_, A_, b_, attractor_
        See :class:`MixtureDS`.
    means_ : array (K, 2d), covariances_ : array (K, 2d, 2d)
        The joint GMM over ``[x; xdot]``.

    Notes
    -----
    Nothing constrains ``A_k`` or ``b_k``: the model may diverge or stop
    away from the attractor.  :meth:`check_stability` shows by how much (41)
    is violated.
    """

    def __init__(self, n_components=5, *, max_components=15, reg_covar=1e-4, n_init=1, random_state=None):
        self.n_components = n_components
        self.max_components = max_components
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.random_state = random_state

    def fit(self, X, Xdot=None, attractor=None):
        """Fit by EM.  See :func:`as_fit_data` for the accepted inputs. Returns self."""
        X, Xdot, attractor = as_fit_data(X, Xdot, attractor)
        d = X.shape[1]
        scale = float(np.sqrt(np.mean(np.sum((X - attractor) ** 2, axis=1)))) or 1.0
        Z = np.hstack([(X - attractor) / scale, Xdot / scale])
        K = resolve_n_components(self.n_components, Z, self.max_components, self.random_state)
        gmm = GMM(n_components=K, reg_covar=self.reg_covar, n_init=self.n_init,
                  random_state=self.random_state).fit(Z)
        # Back to the data's units: [x; xdot] = x_g + scale * z (velocities: scale * z).
        shift = np.concatenate([attractor, np.zeros(d)])
        self.priors_ = gmm.priors_
        self.means_ = shift + scale * gmm.means_
        self.covariances_ = scale**2 * gmm.covariances_
        self._set_from_joint()
        self.attractor_ = attractor
        self.log_likelihood_ = gmm.log_likelihood_
        return self

    def _set_from_joint(self):
        d = self.means_.shape[1] // 2
        S = self.covariances_
        self.means_x_ = self.means_[:, :d].copy()
        self.covariances_x_ = S[:, :d, :d].copy()
        # A_k = S^{xdot x} (S^{xx})^-1, solved rather than inverted.
        self.A_ = np.swapaxes(np.linalg.solve(S[:, :d, :d], np.swapaxes(S[:, d:, :d], 1, 2)), 1, 2)
        self.b_ = self.means_[:, d:] - np.einsum("kij,kj->ki", self.A_, self.means_x_)

    def _extra_state(self):
        return {"means": self.means_.tolist(), "covariances": self.covariances_.tolist()}

    def _set_extra_state(self, state):
        self.means_ = np.asarray(state["means"], float)
        self.covariances_ = np.asarray(state["covariances"], float)




def with_goal(model, goal, mode="translate"):
    """A copy of ``model`` that converges to a new goal (paper Fig. 13).

    Parameters
    ----------
    model : MixtureDS
        A fitted model (``StableDS`` or ``GMRDS``).
    goal : array (d,)
        The new attractor ``x_g'``.
    mode : {"translate", "attractor"}
        ``"translate"`` (default): move the whole system by
        ``delta = x_g' - x_g``, ``f'(x) = f(x - delta)``: the Gaussians'
        means shift by ``delta`` and ``b_k' = b_k - A_k delta``, so every
        learned path is carried along rigidly (the shape is kept; with an
        obstacle, move the obstacle by ``delta`` too).
        ``"attractor"``: keep the mixture where it was learned and only
        move the attractor, ``b_k' = -A_k x_g'``; the motion near the demos
        keeps its local directions and bends towards the new goal.  Only for
        models with ``b_k = -A_k x_g`` (a :class:`~dspolicy.stable.StableDS`).

    Returns
    -------
    MixtureDS
        Same type.  The ``A_k`` are unchanged, so (41) and its margin hold
        and the copy is globally asymptotically stable at ``goal`` whenever
        ``model`` was stable at its own attractor.

    Raises
    ------
    ValueError
        For a goal of the wrong shape or not finite, an unknown mode, or
        ``"attractor"`` on a model whose ``b_k`` are not tied to its goal.
    """
    import copy as _copy

    goal = np.asarray(goal, dtype=float).reshape(-1)
    d = model.means_x_.shape[1]
    if goal.shape != (d,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be {d} finite numbers, got {goal.tolist()}")
    if mode not in ("translate", "attractor"):
        raise ValueError(f"mode must be 'translate' or 'attractor', got {mode!r}")
    out = _copy.deepcopy(model)
    A = np.asarray(model.A_, float)
    if mode == "translate":
        delta = goal - np.asarray(model.attractor_, float)
        out.means_x_ = model.means_x_ + delta
        out.b_ = model.b_ - A @ delta
    else:
        tied = -np.einsum("kij,j->ki", A, np.asarray(model.attractor_, float))
        if not np.allclose(model.b_, tied, rtol=1e-9, atol=1e-9 * (1.0 + np.max(np.abs(tied)))):
            raise ValueError("mode='attractor' needs b_k = -A_k x_g (a StableDS); use mode='translate'")
        out.b_ = -np.einsum("kij,j->ki", A, goal)
    if getattr(model, "means_", None) is not None:
        # the joint GMM follows: position means mu_k, velocity means E[xdot | k] = A_k mu_k + b_k
        out.means_ = np.hstack([out.means_x_, np.einsum("kij,kj->ki", A, out.means_x_) + out.b_])
    out.attractor_ = goal.copy()
    return out
