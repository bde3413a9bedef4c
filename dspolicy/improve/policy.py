"""The improvable DS policy and stability-preserving exploration, paper (9)-(13), (45)-(49).

docs/method.md, sections 3.1 and 3.2.  During policy improvement the weights
``w_k(x)`` of a fitted :class:`~dspolicy.learn.mixture.MixtureDS` (priors,
``mu_k^x``, ``S_k^xx``) stay fixed (but for the gates of local components,
below).  The local systems ``A_k`` are searched, and ``b_k = -A_k x_g`` always,
so every policy is

    f(x) = sum_k w_k(x) A_k (x - x_g).

A policy is a flat parameter vector ``theta`` of length ``m``
(:attr:`DSPolicy.n_params`), in one of two modes:

``"paper"``
    ``theta = concat_k vec(A_k)`` (row-major), ``m = K d^2``.  Gaussian
    exploration noise can leave the stable set (41), so samples are shaped
    with :meth:`DSPolicy.repair` ((45)-(49), corrected: docs/method.md,
    section 3.2) and the optimizer's mean is projected back with
    :meth:`DSPolicy.project_mean`.
``"chart"``
    ``theta = concat_k [packed L_k (d(d+1)/2), packed N_k (d(d-1)/2)]`` and
    ``A_k = -(L_k L_k^T + eps/2 I) + (N_k - N_k^T)``
    (:func:`~dspolicy.learn.stability.A_from_chart`): every ``theta`` is stable by
    construction, ``m = K d^2`` as well.  Repair and projection are the
    identity.

The policy's speed (``speed``, docs/method.md, section 3.10):

``"free"``
    the field above, as in the paper;
``"imitated"``
    ``|f_0(x)| f(x) / |f(x)|`` with ``f_0`` the field of ``theta0`` (the
    imitated DS): the search sets the direction of motion, and every policy
    moves at the imitated DS's speed.  It draws the same paths as ``f`` and
    is stable whenever ``f`` is (a positive multiple of it away from the goal).

Local components (``local_means``; :mod:`dspolicy.improve.local`,
docs/method.md, section 3.11) add ``J`` Gaussians with searched ``A_j`` and
gates ``zeta_j`` (their priors, 0 at ``theta0``): ``theta`` is then
``[motion of the K + J matrices, zeta (J), extra]``.  The speed stays that
of the model's own components.

``n_extra`` trailing entries of ``theta`` are passed through untouched by
every method here (a hook for parameters that are not part of the motion,
e.g. stiffness); :meth:`DSPolicy.split` separates them.

The stability condition (41) with margin ``eps`` and its round-off
tolerance are those of :mod:`dspolicy.learn.stability`:
``lambda_max(A_k + A_k^T) <= -eps``, i.e. ``sym(A_k) <= -(eps/2) I`` with
``sym(A) = (A + A^T)/2``.

With a learned Lyapunov function ``P = R^T R`` (docs/method.md, section
2.11) ``theta`` encodes ``A~_k = R A_k R^-1`` (:meth:`DSPolicy.to_At`), on
which both modes, the repair and the projection work as above; (41) on the
``A~_k`` is ``A_k^T P + P A_k <= -eps P``: every policy is stable under ``V``.

Plugging in an ask/tell optimizer (samples ``xi_i = mu + sigma B s_i``), with
the rollouts of :mod:`dspolicy.improve.rollout` (``DSPolicy.from_model(model)``
builds the policy of a fitted model; here a two-component one from arrays):

>>> import numpy as np
>>> from dspolicy.improve import DSPolicy, Rollouts
>>> from dspolicy.optim import XNES
>>> A = np.array([[[-1.0, 0.5], [-0.5, -1.0]], [[-2.0, 0.0], [1.0, -0.5]]])
>>> policy = DSPolicy([0.5, 0.5], [[1.0, 1.0], [2.0, 0.0]], [np.eye(2), np.eye(2)], A, [0.0, 0.0])
>>> rollouts = Rollouts(policy, [[3.0, 1.0]], dt=0.05, n_steps=100, via_points=[[2.0, 1.5]])
>>> opt = XNES(policy.theta0, 0.3, popsize=8, seed=0)
>>> for _ in range(20):
...     X = opt.ask()                                  # (popsize, m)
...     X_rep, info = policy.repair(opt.mean, X)       # stable samples
...     res = rollouts.evaluate(X_rep)
...     opt.tell(X_rep, res.total)                     # tell the *repaired* vectors
...     opt.mean = policy.project_mean(opt.mean)       # keep the mean in (41)
>>> A_rep = policy.to_A(X_rep)                         # every sample satisfies (41):
>>> bool(np.linalg.eigvalsh(A_rep + np.swapaxes(A_rep, -1, -2)).max() <= -policy.eps)
True
>>> final = rollouts.evaluate(opt.mean)
>>> bool(final.total[0] < rollouts.evaluate(policy.theta0).total[0])
True

The optimizer must be told the noise that was actually applied,
``s_i' = (sigma B)^-1 (xi_i' - mu)``; telling the repaired vectors ``xi_i'``
lets it recompute that.
"""

from __future__ import annotations

import numpy as np

from ..learn import field, stability
from ..learn.stable import StableDS
from .local import local_arrays

__all__ = ["DSPolicy", "MODES", "SPEEDS", "feasible_A", "matrix_scale", "policy_model", "repair_samples", "shape_noise"]

MODES = ("paper", "chart")
#: the policy's speed: the field's own (the paper), or the imitated DS's (docs/method.md, section 3.10)
SPEEDS = ("free", "imitated")

#: eta is this fraction of the exact boundary value eta*, so that a shaped
#: sample lies strictly inside the stable set
ETA_SAFETY = 1e-9


def shape_noise(A_base, D, eps, active):
    """Stability-preserving exploration, (45)-(49) corrected (docs/method.md, section 3.2).

    The noise ``D_k`` of each sample and component is split into its skew
    part ``W`` (kept: it never changes ``x^T A x``) and its symmetric part
    ``E``, scaled by the largest ``eta`` in (0, 1] with
    ``sym(A_base,k) + eta E <= -(eps/2) I``.  With
    ``M = -(sym(A_base,k) + eps/2 I)`` (positive definite),
    ``eta* = 1 / lambda_max(M^-1/2 E M^-1/2)``; ``eta = 1`` where the sample is
    already feasible, else ``(1 - 1e-9) eta*``; a final check halves ``eta``
    in the round-off case that a component still fails (41).

    Parameters
    ----------
    A_base : array (K, d, d)
        The (strictly feasible) mean's matrices.
    D : array (P, K, d, d)
        The noise.
    eps : float
    active : bool array (P,)
        Samples to shape; the others get ``eta = 0`` (the mean).

    Returns
    -------
    A : array (P, K, d, d), ``A_base + W + eta E``; eta : array (P, K)
    """
    E, W = stability.sym(D), stability.skew(D)
    M = -(stability.sym(A_base) + 0.5 * eps * np.eye(A_base.shape[-1]))
    mw, mV = np.linalg.eigh(M)
    Mh = np.einsum("kij,kj,klj->kil", mV, 1.0 / np.sqrt(mw), mV)  # M^-1/2
    lam = np.linalg.eigvalsh(stability.sym(Mh @ E @ Mh))[..., -1]  # (P, K)
    with np.errstate(divide="ignore"):
        eta = np.where(lam <= 1.0, 1.0, (1.0 - ETA_SAFETY) / np.maximum(lam, 1.0))
    eta = np.where(active[:, None], eta, 0.0)

    def build(eta):
        return A_base + W + eta[..., None, None] * E

    A = build(eta)
    for _ in range(64):  # round-off guard; almost never runs
        bad = ~stability.component_holds(A, eps)
        if not np.any(bad):
            break
        eta = np.where(bad, 0.5 * eta, eta)
        eta = np.where(bad & (eta < 1e-12), 0.0, eta)
        A = build(eta)
    return A, eta


class DSPolicy:
    """A mixture DS policy with fixed weights (but for local gates) and searchable ``A_k``.

    Build it with :meth:`from_model`, or directly from arrays.

    Parameters
    ----------
    priors : array (K,)
    means_x : array (K, d)
    covariances_x : array (K, d, d)
        The fixed position marginal of the weights ``w_k(x)``.
    A : array (K, d, d)
        The initial local systems (projected onto (41) if needed).
    attractor : array (d,)
    mode : {"paper", "chart"}
    eps : float
        Stability margin: ``lambda_max(A_k + A_k^T) <= -eps`` (of ``A~_k`` under a learned ``P``).
    speed : {"free", "imitated"}
        ``"imitated"``: every policy moves at the speed of ``theta0``'s field
        (see the module docstring).
    speed_A : array (K_s, d, d), ``K_s <= K`` (the model's components), or None
        With ``speed = "imitated"``: the matrices of the field whose speed is
        kept, for the first ``K_s`` components with their own weights (default
        ``A0`` of the model's components; a model that already keeps a speed
        passes its ``speed_A_``).  They must satisfy (41) with some margin.
    n_extra : int
        Number of trailing entries of ``theta`` passed through untouched.
    extra0 : array (n_extra,) or None
        Initial values of the extra entries (zeros by default).
    mean_slack : float or None
        :meth:`project_mean` moves a violating ``A_k`` to
        ``sym(A_k) <= -(eps/2 + mean_slack) I``; default ``0.1 eps``.
    source : MixtureDS or None
        The model the policy came from (used by :meth:`with_theta` for the
        constructor parameters and the velocity covariances of the joint GMM).
    local_means, local_covariances : arrays (J, d), (J, d, d), or None
        Local components (:mod:`dspolicy.improve.local`): centres and covariances.
    local_scale : float
        ``zeta_s``: the gate at which one has half the weight at its centre.
    max_speed : float > 0 or None
        Speed limit of every policy's field, after the speed law (docs/method.md, section 2.8).
    lyapunov_matrix : array (d, d) or None
        ``P`` of a learned Lyapunov function (section 2.11; None: the identity).

    Attributes
    ----------
    K, d : int
        ``K`` counts the local components too (``K_model + n_local``).
    n_local : int
    n_A : int
        ``K d^2``, the entries of ``theta`` that define the ``A_k``.
    n_motion : int
        ``n_A + J``: the matrices and the gates.
    n_extra, n_params : int
        ``n_params = m = n_motion + n_extra``.
    theta0 : array (m,), A0 : array (K, d, d)
        The parameters and the matrices of the initial model.
    speed_A : array (K_s, d, d) or None
        The matrices whose field sets the speed (the model's ``A0`` with
        ``speed = "imitated"``, else None).
    """

    def __init__(self, priors, means_x, covariances_x, A, attractor, *, mode="paper", eps=1e-3, speed="free",
                 speed_A=None, n_extra=0, extra0=None, mean_slack=None, source=None, local_means=None,
                 local_covariances=None, local_scale=1.0, max_speed=None, lyapunov_matrix=None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if speed not in SPEEDS:
            raise ValueError(f"speed must be one of {SPEEDS}, got {speed!r}")
        eps = float(eps)
        if not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"eps must be a positive number, got {eps}")
        self.priors = np.asarray(priors, float).reshape(-1)
        self.means_x = np.asarray(means_x, float)
        self.covariances_x = np.asarray(covariances_x, float)
        self.attractor = np.asarray(attractor, float).reshape(-1)
        A = np.asarray(A, float)
        K, d = self.means_x.shape
        if self.priors.shape != (K,) or self.covariances_x.shape != (K, d, d) or A.shape != (K, d, d):
            raise ValueError(f"inconsistent shapes: priors {self.priors.shape}, means_x {self.means_x.shape}, "
                             f"covariances_x {self.covariances_x.shape}, A {A.shape}")
        if self.attractor.shape != (d,):
            raise ValueError(f"attractor has shape {self.attractor.shape}, expected ({d},)")
        self.mode, self.eps = mode, eps
        self.lyapunov_matrix = stability.check_lyapunov(lyapunov_matrix, d, "lyapunov_matrix")
        self.mean_slack = 0.1 * eps if mean_slack is None else float(mean_slack)
        if local_means is None and local_covariances is not None:
            raise ValueError("local_covariances is given without local_means")
        if not (np.isfinite(local_scale) and local_scale > 0):
            raise ValueError(f"local_scale must be positive, got {local_scale}")
        local = None
        if local_means is not None:
            # the local matrices start at the mixture of stable ones; the model's own go through the mode's map
            At = feasible_A(self.eps, self.mean_slack, stability.to_lyapunov(A, self.lyapunov_matrix))
            local = local_arrays(self.priors, self.means_x, self.covariances_x,
                                 stability.from_lyapunov(At, self.lyapunov_matrix), local_means, local_covariances)
            A = np.concatenate([A, local["A"]])
            self.priors = np.concatenate([self.priors, local["priors"]])
            self.means_x = np.concatenate([self.means_x, local["means"]])
            self.covariances_x = np.concatenate([self.covariances_x, local["covariances"]])
        self.local_w0 = None if local is None else local["w0"]
        self.n_local = 0 if local is None else int(local["means"].shape[0])
        self.local_scale = float(local_scale)
        self.K_model = int(K)
        self.K, self.d = int(K) + self.n_local, int(d)
        self.n_A = self.K * self.d * self.d
        self.n_motion = self.n_A + self.n_local
        self.n_extra = int(n_extra)
        if self.n_extra < 0:
            raise ValueError(f"n_extra must be >= 0, got {n_extra}")
        self.n_params = self.n_motion + self.n_extra
        self.source = source
        extra0 = np.zeros(self.n_extra) if extra0 is None else np.asarray(extra0, float).reshape(-1)
        if extra0.shape != (self.n_extra,):
            raise ValueError(f"extra0 has shape {extra0.shape}, expected ({self.n_extra},)")
        self.n_L = stability.n_chart_params(self.d)[0]
        if mode == "paper":
            At = stability.to_lyapunov(A, self.lyapunov_matrix)
            motion0 = self.project_mean(np.concatenate([At.reshape(-1), np.zeros(self.n_local + self.n_extra)]))
            motion0 = motion0[: self.n_motion]
        else:
            motion0 = self.from_A(A)[0, : self.n_motion]
        self.theta0 = np.concatenate([motion0, extra0])
        self.A0 = self.to_A(self.theta0)[0]
        self.speed = speed
        self.max_speed = field.check_max_speed(max_speed)
        self.speed_A = None
        if speed == "imitated":
            K0 = self.K_model
            S = self.A0[:K0].copy() if speed_A is None else np.array(speed_A, float)
            if (S.ndim != 3 or not 1 <= S.shape[0] <= K0 or S.shape[1:] != (d, d)
                    or not np.all(stability.component_holds(S, 0.0, self.lyapunov_matrix))):
                raise ValueError(f"speed_A must be 1 to {K0} matrices ({d}, {d}) (for the first components) with "
                                 f"A_k + A_k^T negative definite (A_k^T P + P A_k under a learned P), got shape "
                                 f"{S.shape}")
            self.speed_A = S  # the model's components alone set the speed, with their own weights
        elif speed_A is not None:
            raise ValueError("speed_A is given, but speed is 'free'; use speed='imitated'")

    # -- construction ---------------------------------------------------------
    @classmethod
    def from_model(cls, model, mode="paper", eps=None, speed=None, **kwargs):
        """The policy of a fitted :class:`~dspolicy.learn.mixture.MixtureDS`.

        Parameters
        ----------
        model : MixtureDS
            Its ``b_`` is not used: the policy always has ``b_k = -A_k x_g``.
            An ``A_`` that violates (41) (e.g. from a ``GMRDS``) is projected.
        mode : {"paper", "chart"}
        eps : float or None
            Defaults to ``model.eps_``, else ``1e-3``.
        speed : {"free", "imitated"} or None
            None: ``"imitated"`` for a model that keeps a speed (``speed_A_``,
            an improved policy), else ``"free"``.  A model that keeps a speed
            keeps it: ``"free"`` would change its field and is refused.
            The policy keeps the model's ``max_speed`` unless ``kwargs`` sets one.
        **kwargs
            ``n_extra``, ``extra0``, ``mean_slack`` (see :class:`DSPolicy`).
        """
        model._check_fitted()
        if eps is None:
            eps = getattr(model, "eps_", None) or 1e-3
        speed_A = getattr(model, "speed_A_", None)
        if speed is None:
            speed = "free" if speed_A is None else "imitated"
        if speed == "free" and speed_A is not None:
            raise ValueError("this model keeps the speed of its speed_A_ (an improved policy); "
                             "speed='free' would change its field: use speed='imitated'")
        return cls(model.priors_, model.means_x_, model.covariances_x_, model.A_, model.attractor_,
                   mode=mode, eps=eps, speed=speed, speed_A=speed_A, source=model,
                   **{"max_speed": model.max_speed, "lyapunov_matrix": getattr(model, "lyapunov_matrix_", None),
                      **kwargs})

    # -- parameter maps -------------------------------------------------------
    def _as_batch(self, theta):
        theta = np.asarray(theta, float)
        if theta.ndim == 1:
            theta = theta[None]
        if theta.ndim != 2 or theta.shape[1] != self.n_params:
            raise ValueError(f"theta must have shape (P, {self.n_params}) or ({self.n_params},), got {theta.shape}")
        return theta

    def split(self, theta):
        """``(motion_part, extra_part)`` of ``theta`` (..., m) -> (..., n_motion), (..., n_extra)."""
        theta = np.asarray(theta, float)
        return theta[..., : self.n_motion], theta[..., self.n_motion:]

    def to_A(self, theta):
        """System matrices of a batch of parameter vectors.

        Parameters
        ----------
        theta : array (P, m) or (m,)

        Returns
        -------
        A : array (P, K, d, d), ``R^-1 A~_k R`` of :meth:`to_At`
        """
        return stability.from_lyapunov(self.to_At(theta), self.lyapunov_matrix)

    def to_At(self, theta):
        """The matrices ``A~_k`` that ``theta`` (P, m) or (m,) encodes, (P, K, d, d) (``A_k`` for ``P = I``)."""
        theta = self._as_batch(theta)
        P, K, d = theta.shape[0], self.K, self.d
        motion = theta[:, : self.n_A]
        if self.mode == "paper":
            return motion.reshape(P, K, d, d).copy()
        packed = motion.reshape(P, K, d * d)
        with np.errstate(all="ignore"):
            return stability.A_from_chart(packed[..., : self.n_L], packed[..., self.n_L:], self.eps)

    def from_A(self, A, extra=None, gates=None):
        """Parameter vectors of system matrices ``A`` (P, K, d, d) -> (P, m).

        In ``"chart"`` mode ``A~ = R A R^-1`` is first projected onto (41).
        ``gates`` (P, J) or (J,): the local components' ``zeta_j`` (default 0).
        """
        A = stability.to_lyapunov(A, self.lyapunov_matrix)
        if A.ndim == 3:
            A = A[None]
        P = A.shape[0]
        if self.mode == "paper":
            motion = A.reshape(P, -1)
        else:
            L, N = stability.chart_from_A(A, self.eps)
            motion = np.concatenate([L, N], axis=-1).reshape(P, -1)
        gates = np.zeros((P, self.n_local)) if gates is None else np.broadcast_to(gates, (P, self.n_local))
        extra = np.zeros((P, self.n_extra)) if extra is None else np.broadcast_to(extra, (P, self.n_extra))
        return np.concatenate([motion, gates, extra], axis=1)

    def log_prior_offsets(self, theta):
        """``log pi_k(theta) - log pi_k`` per policy, (P, m) or (m,) -> (P, K).

        0 for the model's components; ``log (zeta_j / zeta_s)^2`` for a local
        one (``-inf`` at ``zeta_j = 0``: no weight), added to the fixed
        log-priors of :meth:`weight_params`.
        """
        theta = self._as_batch(theta)
        z = theta[:, self.n_A: self.n_motion] / self.local_scale
        with np.errstate(divide="ignore", invalid="ignore"):
            gate = np.where(z == 0.0, -np.inf, 2.0 * np.log(np.abs(z)))  # no overflow of z^2
        return np.concatenate([np.zeros((theta.shape[0], self.K_model)), gate], axis=1)

    def with_theta(self, theta):
        """The policy ``theta`` (m,) as a :class:`~dspolicy.learn.stable.StableDS`: :func:`policy_model`."""
        return policy_model(self, theta)

    # -- the fixed weights ----------------------------------------------------
    def weight_params(self, theta=None):
        """The weights' :class:`~dspolicy.learn.field.WeightParams`: fixed (local components at their reference
        prior) for ``theta`` None, else of the policy ``theta`` (m,) (:meth:`log_prior_offsets`, in log space)."""
        wp = field.weight_params(self.priors, self.means_x, self.covariances_x)
        off = 0.0 if theta is None else self.log_prior_offsets(theta)[0]
        return wp._replace(log_priors=wp.log_priors + off, c=wp.c + off)

    def weights(self, X, theta=None):
        """``w_k(x)`` for points ``X`` (n, d) -> (n, K) (numpy); ``theta`` as in :meth:`weight_params`."""
        return field.weights(np.asarray(X, float), self.weight_params(theta))

    def velocity(self, theta, X):
        """``f(x) = sum_k w_k(x) A_k (x - x_g)`` of one policy ``theta`` (m,) at points ``X`` (n, d) -> (n, d),
        at the imitated DS's speed with ``speed = "imitated"``."""
        X = np.asarray(X, float)
        logw = field.log_weights(X, self.weight_params(theta))
        # always renormalised, also for K_s = K, so that a policy with shut local components moves bit for bit
        # as the same policy without them
        w_s = None if self.speed_A is None else field.first_weights(logw, len(self.speed_A))
        return field.tied_velocity(np.exp(logw), X - self.attractor, self.to_A(theta)[0], self.speed_A, w_speed=w_s,
                                   max_speed=self.max_speed)

    # -- stability ------------------------------------------------------------
    def max_sym_eig(self, theta):
        """``max_k lambda_max(A~_k + A~_k^T)`` per policy, (P, m) -> (P,); NaN if not finite."""
        return np.max(stability.sym_eig_max(self.to_At(theta)), axis=-1)

    def is_stable(self, theta):
        """Condition (41) for each policy (:func:`dspolicy.learn.stability.holds`), (P, m) or (m,) -> bool (P,).

        ``b_k = -A_k x_g`` holds by construction.  Non-finite parameters are
        unstable.
        """
        theta = self._as_batch(theta)  # on the A~_k themselves: no round trip through A_k = R^-1 A~_k R
        with np.errstate(all="ignore"):
            return stability.holds(self.to_At(theta), self.eps) & np.all(np.isfinite(theta), axis=1)

    def project_mean(self, mean):
        """Project a search mean (m,) onto (41), -> (m,).

        In ``"paper"`` mode every ``A_k`` that is not strictly inside the
        stable set is replaced by its Frobenius-nearest matrix with
        ``sym(A_k) <= -(eps/2 + mean_slack) I``
        (:func:`~dspolicy.learn.stability.project`; the skew part is kept).
        Strictly feasible components are returned bit for bit.  In
        ``"chart"`` mode this is the identity.  The extra entries are untouched.
        """
        mean = np.array(mean, float).reshape(-1)
        if mean.shape != (self.n_params,):
            raise ValueError(f"mean must have shape ({self.n_params},), got {mean.shape}")
        if not np.all(np.isfinite(mean)):
            raise ValueError("mean contains NaN or inf")
        if self.mode == "chart":
            return mean
        mean[: self.n_A] = feasible_A(self.eps, self.mean_slack, self.to_At(mean)[0]).reshape(-1)
        return mean

    def repair(self, mean, samples):
        """Shape exploration samples so that every one satisfies (41): :func:`repair_samples`."""
        return repair_samples(self, mean, samples)

    def __repr__(self):
        return (f"DSPolicy(K={self.K}, d={self.d}, mode={self.mode!r}, eps={self.eps:g}, speed={self.speed!r}, "
                f"n_local={self.n_local}, n_params={self.n_params}, n_extra={self.n_extra})")


def matrix_scale(policy):
    """The RMS of ``theta0``'s entries for the model's own matrices (1 if they are all 0): the unit of the step
    sizes (section 3.7), the same with and without local components."""
    return float(np.sqrt(np.mean(policy.theta0[: policy.K_model * policy.d**2] ** 2))) or 1.0


def feasible_A(eps, slack, A):
    """``A`` (K, d, d) with every component not strictly inside (41) projected to margin ``eps/2 + slack``."""
    A = np.array(A, float)
    bad = ~stability.strictly_inside(A, eps)
    if np.any(bad):
        A[bad] = stability.project(A[bad], eps, slack)
    return A


def repair_samples(policy, mean, samples):
    """Shape exploration samples so that every one satisfies (41).

    ``"paper"`` mode: :func:`shape_noise` per sample and component, with
    the noise ``D = A_k(sample) - A_k(mean)``.  Samples that need no
    shaping are returned bit for bit.  A non-finite sample is replaced by
    the mean.

    If the mean itself is not strictly feasible, it is first projected
    (:meth:`DSPolicy.project_mean`) and the noise is applied to the projected mean;
    ``info["mean_projected"]`` says so.  Callers should keep the mean
    feasible with :meth:`DSPolicy.project_mean` after each update.

    In ``"chart"`` mode every sample is stable: returned unchanged.

    Parameters
    ----------
    policy : DSPolicy
    mean : array (m,)
        The search mean the samples were drawn around.
    samples : array (P, m)

    Returns
    -------
    repaired : array (P, m)
        The gates and the extra entries are copied from ``samples`` (the
        mean's gates for a non-finite sample).
    info : dict
        ``shaped_fraction`` (samples with any component shaped),
        ``shaped_component_fraction`` (over samples x components),
        ``eta_mean``, ``eta_min``, ``eta`` (P, K), ``mean_projected``,
        ``n_nonfinite``.
    """
    samples = policy._as_batch(samples)
    mean = np.asarray(mean, float).reshape(-1)
    if mean.shape != (policy.n_params,):
        raise ValueError(f"mean must have shape ({policy.n_params},), got {mean.shape}")
    P, K = samples.shape[0], policy.K
    finite = np.all(np.isfinite(samples), axis=1)
    if policy.mode == "chart":
        out = samples.copy()
        out[~finite, : policy.n_motion] = mean[: policy.n_motion]
        return out, {"shaped_fraction": 0.0, "shaped_component_fraction": 0.0, "eta_mean": 1.0,
                     "eta_min": 1.0, "eta": np.ones((P, K)), "mean_projected": False,
                     "n_nonfinite": int(np.sum(~finite))}
    A_mean = policy.to_At(mean)[0]  # in the Lyapunov coordinates, where theta lives
    base_mean = policy.project_mean(mean)
    mean_projected = bool(np.any(base_mean != mean))
    A_base = policy.to_At(base_mean)[0]
    A_s = policy.to_At(np.where(finite[:, None], samples, mean))
    A_rep, eta = shape_noise(A_base, A_s - A_mean, policy.eps, finite)
    shaped = eta < 1.0
    unchanged = ~np.any(shaped, axis=1) & finite & (not mean_projected)
    out = samples.copy()
    out[:, : policy.n_A] = A_rep.reshape(P, -1)
    out[~finite, policy.n_A: policy.n_motion] = mean[policy.n_A: policy.n_motion]  # and the gates
    out[unchanged] = samples[unchanged]
    info = {
        "shaped_fraction": float(np.mean(np.any(shaped, axis=1))),
        "shaped_component_fraction": float(np.mean(shaped)),
        "eta_mean": float(np.mean(eta)),
        "eta_min": float(np.min(eta)),
        "eta": eta,
        "mean_projected": mean_projected,
        "n_nonfinite": int(np.sum(~finite)),
    }
    return out, info


def policy_model(policy, theta):
    """The policy ``theta`` (m,) of ``policy`` as a :class:`~dspolicy.learn.stable.StableDS`.

    The weights are the source model's and the open local components' (a
    shut one, ``zeta_j = 0``, has weight 0 and is left out), ``A_`` comes from
    ``theta``, ``b_ = -A x_g``, ``eps_ = eps`` and ``speed_A_`` is
    :attr:`DSPolicy.speed_A` (for the model's own components, the first
    ones).  The velocity covariances ``Q_k`` are the source's (a local
    component's: mixed at its centre), so the joint GMM stays consistent.
    The result saves and loads like any fitted model.  Extra entries are
    ignored.

    Raises
    ------
    ValueError
        If ``theta`` does not satisfy (41).
    """
    theta = np.asarray(theta, float).reshape(-1)
    if not policy.is_stable(theta[None])[0]:
        raise ValueError("theta violates the stability condition (41); repair or project it first")
    src = policy.source
    params = {k: v for k, v in src.get_params().items() if k != "eps"} if isinstance(src, StableDS) else {}
    log_p = policy.weight_params(theta).log_priors
    priors = np.exp(log_p - np.max(log_p))
    keep = (priors > 0) | (np.arange(policy.K) < policy.K_model)  # a shut local component is left out
    params["n_components"], params["max_speed"] = int(np.sum(keep)), policy.max_speed
    info = {**(getattr(src, "fit_info_", {}) or {}), "policy_mode": policy.mode, "policy_speed": policy.speed}
    if policy.n_local:
        info["policy_local_components"] = int(np.sum(keep[policy.K_model:]))
    Q = getattr(src, "velocity_covariances_", None)
    if Q is not None and policy.n_local:
        Q = np.concatenate([Q, np.einsum("jk,kab->jab", policy.local_w0, Q)])
    return StableDS.from_arrays(priors[keep] / np.sum(priors[keep]), policy.means_x[keep], policy.covariances_x[keep],
                                policy.to_A(theta)[0][keep], policy.attractor,
                                velocity_covariances=None if Q is None else Q[keep], speed_A=policy.speed_A,
                                lyapunov_matrix=policy.lyapunov_matrix, fit_info=info, eps=policy.eps, **params)
