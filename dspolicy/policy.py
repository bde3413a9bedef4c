"""The improvable DS policy and stability-preserving exploration, paper (9)-(13), (45)-(49).

During policy improvement the weights ``w_k(x)`` of a fitted
:class:`~dspolicy.ds.MixtureDS` (priors, ``mu_k^x``, ``S_k^xx``) stay fixed.
Only the local systems ``A_k`` are searched, and ``b_k = -A_k x_g`` always,
so every policy is

    f(x) = sum_k w_k(x) A_k (x - x_g).

A policy is a flat parameter vector ``theta`` of length ``m``
(:attr:`DSPolicy.n_params`), in one of two modes:

``"paper"``
    ``theta = concat_k vec(A_k)`` (row-major), ``m = K d^2``.  Gaussian
    exploration noise can leave the stable set (41), so samples are shaped
    with :meth:`DSPolicy.repair` (NOTES.md, corrected (45)-(49)) and the
    optimizer's mean is projected back with :meth:`DSPolicy.project_mean`.
``"chart"``
    ``theta = concat_k [packed L_k (d(d+1)/2), packed N_k (d(d-1)/2)]`` and
    ``A_k = -(L_k L_k^T + eps/2 I) + (N_k - N_k^T)``
    (:func:`~dspolicy.stable.A_from_chart`): every ``theta`` is stable by
    construction, ``m = K d^2`` as well.  Repair and projection are the
    identity.

``n_extra`` trailing entries of ``theta`` are passed through untouched by
every method here (a hook for parameters that are not part of the motion,
e.g. stiffness); :meth:`DSPolicy.split` separates them.

The stability condition (41) with margin ``eps`` is the repository's:
``lambda_max(A_k + A_k^T) <= -eps``, i.e. ``sym(A_k) <= -(eps/2) I`` with
``sym(A) = (A + A^T)/2``.

Plugging in an ask/tell optimizer (samples ``xi_i = mu + sigma B s_i``)::

    policy = DSPolicy.from_model(model, mode="paper")
    opt = XNES(policy.theta0, sigma0)
    for _ in range(n_updates):
        X = opt.ask()                                  # (popsize, m)
        X_rep, info = policy.repair(opt.mean, X)       # stable samples
        assert policy.is_stable(X_rep).all()
        res = rollouts.evaluate(X_rep)
        opt.tell(X_rep, res.total)                     # tell the *repaired* vectors
        opt.mean = policy.project_mean(opt.mean)       # keep the mean in (41)

The optimizer must be told the noise that was actually applied,
``s_i' = (sigma B)^-1 (xi_i' - mu)`` (NOTES.md); telling the repaired vectors
``xi_i'`` lets it recompute that.
"""

from __future__ import annotations

import numpy as np

from .stable import chart_from_A, project_stable

__all__ = ["DSPolicy", "MODES"]

MODES = ("paper", "chart")

#: eta is this fraction of the exact boundary value eta*, so that a shaped
#: sample lies strictly inside the stable set
ETA_SAFETY = 1e-9


def _sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def _skew(A):
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def _tol(A):
    """Round-off tolerance on ``lambda_max(A + A^T)``, as in :func:`~dspolicy.ds.stability_report`.

    ``A`` (..., K, d, d) -> (...,).
    """
    with np.errstate(invalid="ignore"):
        return 1e-9 * (1.0 + np.max(np.abs(A), axis=(-3, -2, -1)))


class DSPolicy:
    """A mixture DS policy with fixed weights and searchable ``A_k``.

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
        Stability margin: ``lambda_max(A_k + A_k^T) <= -eps``.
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

    Attributes
    ----------
    K, d : int
    n_motion : int
        ``K d^2``, the entries of ``theta`` that define the ``A_k``.
    n_extra : int
    n_params : int
        ``m = n_motion + n_extra``.
    theta0 : array (m,)
        The parameters of the initial model.
    A0 : array (K, d, d)
    """

    def __init__(self, priors, means_x, covariances_x, A, attractor, *, mode="paper", eps=1e-3,
                 n_extra=0, extra0=None, mean_slack=None, source=None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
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
        self.mode = mode
        self.eps = eps
        self.K, self.d = int(K), int(d)
        self.n_motion = self.K * self.d * self.d
        self.n_extra = int(n_extra)
        if self.n_extra < 0:
            raise ValueError(f"n_extra must be >= 0, got {n_extra}")
        self.n_params = self.n_motion + self.n_extra
        self.mean_slack = 0.1 * eps if mean_slack is None else float(mean_slack)
        self.source = source
        extra0 = np.zeros(self.n_extra) if extra0 is None else np.asarray(extra0, float).reshape(-1)
        if extra0.shape != (self.n_extra,):
            raise ValueError(f"extra0 has shape {extra0.shape}, expected ({self.n_extra},)")
        self._tril = np.tril_indices(self.d)
        self._triu1 = np.triu_indices(self.d, k=1)
        self.n_L = self.d * (self.d + 1) // 2
        if mode == "paper":
            motion0 = self.project_mean(np.concatenate([A.reshape(-1), np.zeros(self.n_extra)]))[: self.n_motion]
        else:
            L, N = chart_from_A(A, eps)
            motion0 = np.concatenate([L, N], axis=1).reshape(-1)
        self.theta0 = np.concatenate([motion0, extra0])
        self.A0 = self.to_A(self.theta0)[0]

    # -- construction ---------------------------------------------------------
    @classmethod
    def from_model(cls, model, mode="paper", eps=None, **kwargs):
        """The policy of a fitted :class:`~dspolicy.ds.MixtureDS`.

        Parameters
        ----------
        model : MixtureDS
            Its ``b_`` is not used: the policy always has ``b_k = -A_k x_g``.
            An ``A_`` that violates (41) (e.g. from a ``GMRDS``) is projected.
        mode : {"paper", "chart"}
        eps : float or None
            Defaults to ``model.eps_``, else ``1e-3``.
        **kwargs
            ``n_extra``, ``extra0``, ``mean_slack`` (see :class:`DSPolicy`).
        """
        model._check_fitted()
        if eps is None:
            eps = getattr(model, "eps_", None) or 1e-3
        return cls(model.priors_, model.means_x_, model.covariances_x_, model.A_, model.attractor_,
                   mode=mode, eps=eps, source=model, **kwargs)

    # -- parameter maps -------------------------------------------------------
    def _as_batch(self, theta):
        theta = np.asarray(theta, float)
        if theta.ndim == 1:
            theta = theta[None]
        if theta.ndim != 2 or theta.shape[1] != self.n_params:
            raise ValueError(f"theta must have shape (P, {self.n_params}) or ({self.n_params},), got {theta.shape}")
        return theta

    def split(self, theta):
        """``(motion_part, extra_part)`` of ``theta`` (..., m) -> (..., K d^2), (..., n_extra)."""
        theta = np.asarray(theta, float)
        return theta[..., : self.n_motion], theta[..., self.n_motion:]

    def to_A(self, theta):
        """System matrices of a batch of parameter vectors.

        Parameters
        ----------
        theta : array (P, m) or (m,)

        Returns
        -------
        A : array (P, K, d, d)
        """
        theta = self._as_batch(theta)
        P, K, d = theta.shape[0], self.K, self.d
        motion = theta[:, : self.n_motion]
        if self.mode == "paper":
            return motion.reshape(P, K, d, d).copy()
        packed = motion.reshape(P, K, d * d)
        Lm = np.zeros((P, K, d, d))
        Lm[..., self._tril[0], self._tril[1]] = packed[..., : self.n_L]
        Nm = np.zeros((P, K, d, d))
        Nm[..., self._triu1[0], self._triu1[1]] = packed[..., self.n_L:]
        with np.errstate(all="ignore"):
            return -(Lm @ np.swapaxes(Lm, -1, -2) + 0.5 * self.eps * np.eye(d)) + (Nm - np.swapaxes(Nm, -1, -2))

    def from_A(self, A, extra=None):
        """Parameter vectors of system matrices ``A`` (P, K, d, d) -> (P, m).

        In ``"chart"`` mode ``A`` is first projected onto (41).
        """
        A = np.asarray(A, float)
        if A.ndim == 3:
            A = A[None]
        P = A.shape[0]
        if self.mode == "paper":
            motion = A.reshape(P, -1)
        else:
            rows = []
            for Ap in A:
                L, N = chart_from_A(Ap, self.eps)
                rows.append(np.concatenate([L, N], axis=1).reshape(-1))
            motion = np.stack(rows)
        extra = np.zeros((P, self.n_extra)) if extra is None else np.broadcast_to(extra, (P, self.n_extra))
        return np.concatenate([motion, extra], axis=1)

    def with_theta(self, theta):
        """The policy ``theta`` (m,) as a :class:`~dspolicy.stable.StableDS`.

        The weights are the source model's, ``A_`` comes from ``theta``,
        ``b_ = -A x_g`` and ``eps_ = eps``; the joint GMM (``means_``,
        ``covariances_``) is rebuilt consistently, with the source's velocity
        covariances ``Q_k`` (Schur complements).  The result saves and loads
        with :mod:`dspolicy.modelio`.  Extra entries are ignored.

        Raises
        ------
        ValueError
            If ``theta`` does not satisfy (41).
        """
        from .stable import StableDS

        theta = np.asarray(theta, float).reshape(-1)
        if not self.is_stable(theta[None])[0]:
            raise ValueError("theta violates the stability condition (41); repair or project it first")
        A = self.to_A(theta)[0]
        src = self.source
        params = {}
        if isinstance(src, StableDS):
            params = {k: v for k, v in src.get_params().items() if k != "eps"}
        params["n_components"] = self.K
        model = StableDS(**params, eps=self.eps)
        xg = self.attractor
        S = self.covariances_x.copy()
        model.priors_ = self.priors.copy()
        model.means_x_ = self.means_x.copy()
        model.covariances_x_ = S
        model.A_ = A
        model.b_ = -np.einsum("kij,j->ki", A, xg)
        model.attractor_ = xg.copy()
        model.eps_ = self.eps
        Q = self._velocity_covariances()
        AS = A @ S
        model.means_ = np.hstack([self.means_x, np.einsum("kij,kj->ki", A, self.means_x - xg)])
        model.covariances_ = np.block([[S, np.swapaxes(AS, 1, 2)],
                                       [AS, AS @ np.swapaxes(A, 1, 2) + Q]])
        info = dict(getattr(src, "fit_info_", {}) or {})
        info["policy_mode"] = self.mode
        model.fit_info_ = info
        return model

    def _velocity_covariances(self):
        """``Q_k`` (K, d, d): the source's conditional velocity covariances, floored."""
        d = self.d
        S = self.covariances_x
        scale2 = float(np.mean(np.trace(S, axis1=1, axis2=2))) / d or 1.0
        floor = 1e-8 * scale2
        src_cov = getattr(self.source, "covariances_", None)
        if src_cov is not None and np.shape(src_cov) == (self.K, 2 * d, 2 * d):
            C = np.asarray(src_cov, float)
            Sdx = C[:, d:, :d]
            Q = C[:, d:, d:] - Sdx @ np.linalg.solve(C[:, :d, :d], np.swapaxes(Sdx, 1, 2))
            w, V = np.linalg.eigh(_sym(Q))
            return np.einsum("kij,kj,klj->kil", V, np.maximum(w, floor), V)
        return np.broadcast_to(floor * np.eye(d), (self.K, d, d)).copy()

    # -- the fixed weights ----------------------------------------------------
    def weight_params(self):
        """Fixed weight parameters, precomputed for fast kernels.

        ``log w_k(x) = c_k - 1/2 |P_k x - P_k mu_k|^2 - logsumexp(...)``
        with ``S_k^-1 = P_k^T P_k``.

        Returns
        -------
        c : array (K,)
            ``log pi_k + log |P_k|`` (the ``-d/2 log 2 pi`` cancels).
        prec : array (K, d, d)
            Lower-triangular ``P_k``.
        prec_mu : array (K, d)
            ``P_k mu_k``.
        """
        from .ds import precision_factors

        prec = precision_factors(self.covariances_x)
        with np.errstate(divide="ignore"):
            c = np.log(self.priors) + np.sum(np.log(np.diagonal(prec, axis1=1, axis2=2)), axis=1)
        return c, prec, np.einsum("kij,kj->ki", prec, self.means_x)

    def weights(self, X):
        """``w_k(x)`` for points ``X`` (n, d) -> (n, K) (numpy)."""
        c, prec, pmu = self.weight_params()
        z = np.einsum("kij,nj->nki", prec, np.asarray(X, float)) - pmu
        logp = c - 0.5 * np.sum(z * z, axis=-1)
        logp -= logp.max(axis=1, keepdims=True)
        w = np.exp(logp)
        return w / w.sum(axis=1, keepdims=True)

    def velocity(self, theta, X):
        """``f(x)`` of one policy ``theta`` (m,) at points ``X`` (n, d) -> (n, d) (numpy)."""
        A = self.to_A(theta)[0]
        X = np.asarray(X, float)
        w = self.weights(X)
        return np.einsum("nk,kij,nj->ni", w, A, X - self.attractor)

    # -- stability ------------------------------------------------------------
    def max_sym_eig(self, theta):
        """``max_k lambda_max(A_k + A_k^T)`` per policy, (P, m) -> (P,); NaN if not finite."""
        return self._max_sym_eig_A(self.to_A(theta))

    @staticmethod
    def _max_sym_eig_A(A):
        out = np.full(A.shape[0], np.nan)
        ok = np.all(np.isfinite(A), axis=(1, 2, 3))
        if np.any(ok):
            out[ok] = np.max(np.linalg.eigvalsh(2.0 * _sym(A[ok])), axis=(1, 2))
        return out

    def is_stable(self, theta):
        """Condition (41) for each policy.

        ``lambda_max(A_k + A_k^T) <= -eps + tol`` for every ``k``, with the
        round-off tolerance ``tol = 1e-9 (1 + max |A|)`` of
        :func:`~dspolicy.ds.stability_report`.  ``b_k = -A_k x_g`` holds by
        construction.  Non-finite parameters are unstable.

        Parameters
        ----------
        theta : array (P, m) or (m,)

        Returns
        -------
        stable : bool array (P,)
        """
        theta = self._as_batch(theta)
        return self.is_stable_A(self.to_A(theta)) & np.all(np.isfinite(theta), axis=1)

    def is_stable_A(self, A):
        """:meth:`is_stable` for system matrices ``A`` (P, K, d, d) -> bool (P,)."""
        lam = self._max_sym_eig_A(A)
        with np.errstate(invalid="ignore"):
            return lam <= -self.eps + _tol(A)

    def project_mean(self, mean):
        """Project a search mean onto (41).

        In ``"paper"`` mode every ``A_k`` that is not strictly inside the
        stable set is replaced by its Frobenius-nearest matrix with
        ``sym(A_k) <= -(eps/2 + mean_slack) I``
        (:func:`~dspolicy.stable.project_stable`; the skew part is kept).
        Strictly feasible components are returned bit for bit.  In
        ``"chart"`` mode this is the identity.  The extra entries are untouched.

        Parameters
        ----------
        mean : array (m,)

        Returns
        -------
        mean : array (m,)
        """
        mean = np.array(mean, float).reshape(-1)
        if mean.shape != (self.n_params,):
            raise ValueError(f"mean must have shape ({self.n_params},), got {mean.shape}")
        if not np.all(np.isfinite(mean)):
            raise ValueError("mean contains NaN or inf")
        if self.mode == "chart":
            return mean
        A = self.to_A(mean)[0]
        bad = ~self._strictly_feasible(A)
        if np.any(bad):
            A[bad] = project_stable(A[bad], self.eps, self.mean_slack)
            mean[: self.n_motion] = A.reshape(-1)
        return mean

    def _strictly_feasible(self, A):
        """Per component of ``A`` (K, d, d): ``lambda_min(-(sym A + eps/2 I))`` clearly > 0."""
        M = -(_sym(A) + 0.5 * self.eps * np.eye(self.d))
        return np.linalg.eigvalsh(M)[:, 0] > 1e-12 * (1.0 + np.max(np.abs(A)))

    # -- stability-preserving exploration -------------------------------------
    def repair(self, mean, samples):
        """Shape exploration samples so that every one satisfies (41).

        ``"paper"`` mode, per sample and component (NOTES.md, (45)-(49)
        corrected): the noise ``D = A_k(sample) - A_k(mean)`` is split into
        its skew part, kept as is (it never affects stability), and its
        symmetric part ``E``, scaled by the largest ``eta`` in (0, 1] with
        ``sym(A_k(mean)) + eta E <= -(eps/2) I``.  With
        ``M = -(sym(A_k(mean)) + eps/2 I)`` (positive definite) this is
        ``eta* = 1 / lambda_max(M^-1/2 E M^-1/2)`` (a generalized eigenvalue
        problem); ``eta = 1`` if the sample is already feasible
        (``lambda_max <= 1``), else ``eta = (1 - 1e-9) eta*``.  Samples that
        need no shaping are returned bit for bit; a final check shrinks
        ``eta`` further in the (round-off) case that a shaped component still
        fails :meth:`is_stable`.  A non-finite sample is replaced by the mean.

        If the mean itself is not strictly feasible, it is first projected
        (:meth:`project_mean`) and the noise is applied to the projected mean;
        ``info["mean_projected"]`` says so.  Callers should keep the mean
        feasible with :meth:`project_mean` after each update.

        In ``"chart"`` mode every sample is stable: returned unchanged.

        Parameters
        ----------
        mean : array (m,)
            The search mean the samples were drawn around.
        samples : array (P, m)

        Returns
        -------
        repaired : array (P, m)
            The extra entries are copied from ``samples``.
        info : dict
            ``shaped_fraction`` (samples with any component shaped),
            ``shaped_component_fraction`` (over samples x components),
            ``eta_mean``, ``eta_min``, ``eta`` (P, K), ``mean_projected``,
            ``n_nonfinite``.
        """
        samples = self._as_batch(samples)
        mean = np.asarray(mean, float).reshape(-1)
        if mean.shape != (self.n_params,):
            raise ValueError(f"mean must have shape ({self.n_params},), got {mean.shape}")
        P, K, d = samples.shape[0], self.K, self.d
        finite = np.all(np.isfinite(samples), axis=1)
        if self.mode == "chart":
            out = samples.copy()
            out[~finite, : self.n_motion] = mean[: self.n_motion]
            return out, {"shaped_fraction": 0.0, "shaped_component_fraction": 0.0, "eta_mean": 1.0,
                         "eta_min": 1.0, "eta": np.ones((P, K)), "mean_projected": False,
                         "n_nonfinite": int(np.sum(~finite))}
        A_mean = self.to_A(mean)[0]
        base_mean = self.project_mean(mean)
        mean_projected = bool(np.any(base_mean != mean))
        A_base = self.to_A(base_mean)[0]
        A_s = self.to_A(np.where(finite[:, None], samples, mean))
        D = A_s - A_mean
        E, W = _sym(D), _skew(D)
        M = -(_sym(A_base) + 0.5 * self.eps * np.eye(d))
        mw, mV = np.linalg.eigh(M)
        Mh = np.einsum("kij,kj,klj->kil", mV, 1.0 / np.sqrt(mw), mV)  # M^-1/2
        G = Mh @ E @ Mh
        lam = np.linalg.eigvalsh(_sym(G))[..., -1]  # (P, K)
        with np.errstate(divide="ignore"):
            eta = np.where(lam <= 1.0, 1.0, (1.0 - ETA_SAFETY) / np.maximum(lam, 1.0))
        eta = np.where(finite[:, None], eta, 0.0)

        def build(eta):
            return A_base + W + eta[..., None, None] * E

        A_rep = build(eta)
        for _ in range(64):  # round-off guard; almost never runs
            bad = self._component_violations(A_rep)
            if not np.any(bad):
                break
            eta = np.where(bad, 0.5 * eta, eta)
            eta = np.where(bad & (eta < 1e-12), 0.0, eta)
            A_rep = build(eta)
        shaped = eta < 1.0
        unchanged = ~np.any(shaped, axis=1) & finite & (not mean_projected)
        out = samples.copy()
        out[:, : self.n_motion] = A_rep.reshape(P, -1)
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

    def _component_violations(self, A):
        """``A`` (P, K, d, d) -> bool (P, K): components that fail (41) with the :meth:`is_stable` tolerance."""
        lam = np.linalg.eigvalsh(2.0 * _sym(A))[..., -1]
        return ~(lam <= -self.eps + _tol(A)[:, None])

    def __repr__(self):
        return (f"DSPolicy(K={self.K}, d={self.d}, mode={self.mode!r}, eps={self.eps:g}, "
                f"n_params={self.n_params}, n_extra={self.n_extra})")
