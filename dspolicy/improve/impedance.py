"""Variable-impedance rollouts: a point mass tracking a DS under a learned stiffness, paper (50)-(60), (63).

The plant is a point mass ``m`` (default 1 kg) in 2-D or 3-D.  The desired
state is integrated from the policy's motion part,
``xdot_d = f(x_d) = sum_k w_k(x_d) A_k (x_d - x_g)``, with
``x_d(0) = x(0) = start`` and ``xdot(0) = 0``.  The controller applies

    u = -K_P (x - x_d) - K_D (xdot - xdot_d) + U_f,
    m xddot = u + F_ext(x, t),

with diagonal ``K_P = diag(K_P,1..K_P,d)`` and, per axis,

``damping="unit"`` (the paper's choice, the **default**)
    ``K_D = 2 sqrt(K_P)``: critical damping of a *unit* mass;
``damping="mass"``
    ``K_D = 2 sqrt(m K_P)``: critical damping of the mass ``m``.

(For ``m = 1`` both coincide.)  ``U_f`` is the feed-forward term:
``feedforward="none"`` (default, ``U_f = 0``) or ``"acceleration"``
(``U_f = m (xdot_d,t - xdot_d,t-1) / dt``, a finite-difference ``m xddot_d``).

Integration: semi-implicit (symplectic) Euler at the step ``dt``, per step
``t = 0..T-1``::

    K_t   = K_P(x_d,t)                    (60), mapped into [K_min, K_max]
    v_d   = f(x_d,t)
    u_t   = -K_t (x_t - x_d,t) - K_D,t (xdot_t - v_d) + U_f
    xdot_{t+1} = xdot_t + dt (u_t + F_ext(x_t, t dt)) / m
    x_{t+1}    = x_t + dt xdot_{t+1}
    x_d,t+1    = x_d,t + dt v_d           (explicit Euler, as dspolicy.improve.rollout)

Semi-implicit Euler is stable for ``dt omega < 2`` with ``omega =
sqrt(K_max / m)``; :class:`ImpedanceRollouts` rejects a ``dt`` with
``dt sqrt(K_max / m) > 0.5`` (ValueError) to keep a wide margin.  ``dt =
1e-3`` s is a good default for ``K_max`` up to some 1e5 N/m.

The stiffness policy (60): for axis ``j``,
``raw_j(x_d) = sum_k w_k(x_d) [x_d; 1]^T theta_k^{K_P,j}``, one ``(d+1)``-vector
per component per axis, ``K d (d+1)`` numbers appended to the motion
parameters as the policy's ``n_extra`` part, laid out ``(K, d, d+1)``
row-major (component, axis, [coefficients of x_d..., bias]).  The weights
``w_k`` are the motion's (fixed).  The map into the bounds is

    K_P,j = K_min + (K_max - K_min) * sigmoid(raw_j),

smooth, strictly inside ``(K_min, K_max)`` for every finite ``theta``, and
with a non-zero slope everywhere (a clip would give the black-box search
flat regions with no signal).  ``raw = 0`` is the mid stiffness
``(K_min + K_max)/2``; a constant ``k0`` is the bias ``logit((k0 - K_min) /
(K_max - K_min))`` in every component (``sum_k w_k = 1``).

External forces ``F_ext(x, t)``, computed inside the compiled scan (a list
of them is summed):

- an array ``(d,)``: constant (the paper's ``[0, 8]`` N);
- ``{"type": "constant", "force": [...]}``;
- ``{"type": "sine", "amplitude": [...], "frequency": Hz, "phase": rad (0),
  "offset": [...] (0)}``: ``offset + amplitude sin(2 pi frequency t + phase)``;
- ``{"type": "region", "force": [...], "center": [...], "radius": r}``:
  ``force`` where ``|x - center| <= radius``, else 0 (space-dependent);
- ``{"type": "window", "force": [...], "t_start": s, "t_end": s}``:
  ``force`` for ``t_start <= t < t_end`` (time-dependent);
- a callable ``F(x, t)``, written with ``jax.numpy``: ``x`` (N, d), ``t``
  a scalar (s); returns (N, d) or (d,).  It is traced into the scan (pass
  the same function object to avoid recompiles).

A vector of the wrong dimension raises ValueError naming the field.

Costs, (63) read with ``alpha_2`` multiplying ``|K_P|`` (docs/method.md,
section 4), raw (unweighted), per start; then weighted and averaged as in
:mod:`dspolicy.improve.costs`:

=================  ============================================================
``terminal``       ``|x_g - x_T|^2`` (the mass position ``x``)
``via_point``      ``sum_n min_{t=0..T} |x_n^via - x_t|^2`` (on ``x``, not ``x_d``)
``acceleration``   ``sum_{t=1}^{T} |xdot_t - xdot_{t-1}| dt`` (the mass velocity)
``velocity``       ``sum_{t=1}^{T} |xdot_t| dt`` (path length; weight 0 in (63))
``control``        ``1/2 sum_{t=0}^{T-1} |u_t|^2 dt``, ``u`` the controller's
                   command (``F_ext`` excluded: it is not controlled)
``collision``      always 0 (no obstacles here)
``stiffness``      ``sum_{t=0}^{T-1} |diag K_P(t)| dt`` (Euclidean norm)
=================  ============================================================

Default weights: :meth:`CostWeights.via_point_task` (``alpha_1 = 1e-3``,
``alpha_3 = 1e-6``) and ``stiffness_weight = 2e-4`` (``alpha_2``).  NaN or
inf in a rollout makes its total ``+inf``.

Implementation: as :mod:`dspolicy.improve.rollout` -- one jitted function,
the batch layout, the field (:func:`dspolicy.learn.field.tied_velocity`,
which keeps the imitated DS's speed where the policy does, and caps it at its ``max_speed``) and the packed output of
:class:`~dspolicy.improve.rollout.RolloutBase`, ``jax.lax.scan`` over time
with the cost sums in the carry.  The stiffness policy (60) has the form of
the field, ``sum_k w_k (M_k x_d + c_k)``, and is evaluated by the same
:func:`dspolicy.learn.field.affine_mix` with the motion's weights.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from .._jax import jax, jnp
from ..learn import field
from . import costs as _costs
from .costs import COMPONENTS, CostWeights
from .policy import DSPolicy
from .rollout import RolloutBase, batch_reference, flatten_batch, make_field, make_weights, pack_outcomes

__all__ = ["ImpedanceRollouts", "stiffness_policy", "stiffness_map", "check_damping", "check_k_bounds", "n_stiffness_params",
           "constant_stiffness_extra", "check_step", "IMPEDANCE_COMPONENTS", "DAMPING", "FORCE_TYPES"]

#: cost components reported by :class:`ImpedanceRollouts`, in order
IMPEDANCE_COMPONENTS = COMPONENTS + ("stiffness",)
DAMPING = ("unit", "mass")
FEEDFORWARD = ("none", "acceleration")
FORCE_TYPES = ("constant", "sine", "region", "window")
STIFFNESS_MODES = ("paper",)
#: the largest ``dt sqrt(K_max / m)`` accepted
MAX_OMEGA_DT = 0.5
#: the point mass ``m`` unless one is given (kg)
DEFAULT_MASS = 1.0


# --- parameters --------------------------------------------------------------------------

def check_step(dt, k_max, mass):
    """ValueError unless the explicit integrator is stable at the stiffest gain.

    The point mass ``m`` on a spring ``K_max`` oscillates at ``omega =
    sqrt(K_max / m)``; the semi-implicit Euler step of :class:`ImpedanceRollouts`
    needs ``dt omega <= MAX_OMEGA_DT`` (0.5, well inside its stability limit 2)
    to follow it accurately.
    """
    if dt * np.sqrt(k_max / mass) > MAX_OMEGA_DT:
        raise ValueError(f"dt = {dt} is too large for K_max = {k_max} and m = {mass}: "
                         f"need dt sqrt(K_max/m) <= {MAX_OMEGA_DT}, i.e. dt <= "
                         f"{MAX_OMEGA_DT / np.sqrt(k_max / mass):.3g}")


def check_damping(damping, mass):
    """``(damping, mass)``, checked: ``damping`` one of :data:`DAMPING`, ``mass`` a positive number (kg)."""
    if damping not in DAMPING:
        raise ValueError(f"damping must be one of {DAMPING}, got {damping!r}")
    mass = float(mass)
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be a positive number, got {mass}")
    return damping, mass


def check_k_bounds(k_bounds):
    """``(K_min, K_max)`` as floats; ValueError unless ``0 < K_min <= K_max < inf``."""
    try:
        kmin, kmax = (float(v) for v in k_bounds)
    except (TypeError, ValueError):
        raise ValueError(f"k_bounds must be a pair (K_min, K_max), got {k_bounds!r}") from None
    if not (np.isfinite(kmin) and np.isfinite(kmax)):
        raise ValueError(f"k_bounds must be finite, got {(kmin, kmax)}")
    if kmin <= 0:
        raise ValueError(f"k_bounds: K_min must be > 0, got {kmin}")
    if kmin > kmax:
        raise ValueError(f"k_bounds: K_min ({kmin}) must not exceed K_max ({kmax})")
    return kmin, kmax


def n_stiffness_params(K, d):
    """``K d (d+1)``."""
    return int(K) * int(d) * (int(d) + 1)


def _logit_k(k0, kmin, kmax):
    if kmax == kmin:
        return 0.0
    q = (float(k0) - kmin) / (kmax - kmin)
    if not (0.0 < q < 1.0):
        raise ValueError(f"k0 must lie strictly inside k_bounds ({kmin}, {kmax}), got {k0}")
    return float(np.log(q) - np.log1p(-q))


def constant_stiffness_extra(K, d, k_bounds, k0=None):
    """The extra part ``(K d (d+1),)`` that gives the constant stiffness ``k0`` on every axis.

    ``k0`` None: the mid stiffness; a scalar or a (d,) vector (per axis).
    """
    kmin, kmax = check_k_bounds(k_bounds)
    if k0 is None:
        bias = np.zeros(d)
    else:
        k0 = np.broadcast_to(np.asarray(k0, float), (d,))
        bias = np.array([_logit_k(v, kmin, kmax) for v in k0])
    th = np.zeros((K, d, d + 1))
    th[:, :, d] = bias
    return th.reshape(-1)


def stiffness_map(raw, kmin, kmax, xp=np):
    """``K_min + (K_max - K_min) sigmoid(raw)`` (numerically safe)."""
    return kmin + (kmax - kmin) * 0.5 * (1.0 + xp.tanh(0.5 * raw))


def stiffness_policy(model, k_bounds, k0=None, mode="paper", exploration="paper", **kwargs):
    """A :class:`DSPolicy` whose ``theta`` ends with the stiffness parameters (60).

    Parameters
    ----------
    model : MixtureDS
        The fitted motion model.
    k_bounds : (K_min, K_max)
    k0 : float, array (d,) or None
        Initial constant stiffness (None: the mid value).
    mode : {"paper"}
        The stiffness parametrization: (60), ``K d (d+1)`` entries.
    exploration : {"paper", "chart"}
        The motion part's mode (:data:`dspolicy.improve.policy.MODES`).
    **kwargs
        ``eps``, ``speed``, ``mean_slack`` of :meth:`DSPolicy.from_model`.
    """
    if mode not in STIFFNESS_MODES:
        raise ValueError(f"stiffness mode must be one of {STIFFNESS_MODES}, got {mode!r}")
    K, d = np.asarray(model.means_x_).shape
    extra0 = constant_stiffness_extra(K, d, k_bounds, k0)
    pol = DSPolicy.from_model(model, mode=exploration, n_extra=extra0.size, extra0=extra0, **kwargs)
    pol.k_bounds = check_k_bounds(k_bounds)
    return pol


# --- external forces -----------------------------------------------------------------------

def _vec(doc, key, d, where):
    if key not in doc:
        raise ValueError(f"{where}: missing '{key}'")
    v = np.asarray(doc[key], float).reshape(-1)
    if v.shape != (d,):
        raise ValueError(f"{where}: '{key}' has {v.size} entries, expected {d} (the dimension d)")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: '{key}' contains NaN or inf")
    return v


def _scalar(doc, key, where, default=None, positive=False):
    if key not in doc:
        if default is None:
            raise ValueError(f"{where}: missing '{key}'")
        return float(default)
    try:
        v = float(doc[key])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: '{key}' must be a number, got {doc[key]!r}") from None
    if not np.isfinite(v) or (positive and v <= 0):
        raise ValueError(f"{where}: '{key}' must be a {'positive ' if positive else ''}finite number, got {v}")
    return v


def parse_forces(force, d):
    """Normalize ``force`` into ``(kinds, params)`` for the kernel (see the module docstring).

    ``kinds`` is a tuple of type names or callables (static), ``params`` a
    tuple of 1-D float arrays.
    """
    if force is None:
        return (), ()
    if callable(force) or isinstance(force, dict):
        items = [force]
    elif isinstance(force, (list, tuple)) and force and all(isinstance(f, dict) or callable(f) for f in force):
        items = list(force)
    else:
        items = [{"type": "constant", "force": force}]
    kinds, params = [], []
    for i, it in enumerate(items):
        if callable(it):
            kinds.append(it)
            params.append(np.zeros(0))
            continue
        kind = it.get("type", "constant")
        where = f"force[{i}] ({kind})"
        if kind == "constant":
            p = _vec(it, "force", d, where)
        elif kind == "sine":
            p = np.concatenate([_vec(it, "amplitude", d, where),
                                [_scalar(it, "frequency", where), _scalar(it, "phase", where, 0.0)],
                                _vec(it, "offset", d, where) if "offset" in it else np.zeros(d)])
        elif kind == "region":
            p = np.concatenate([_vec(it, "force", d, where), _vec(it, "center", d, where),
                                [_scalar(it, "radius", where, positive=True)]])
        elif kind == "window":
            t0, t1 = _scalar(it, "t_start", where), _scalar(it, "t_end", where)
            if t1 < t0:
                raise ValueError(f"{where}: t_end ({t1}) < t_start ({t0})")
            p = np.concatenate([_vec(it, "force", d, where), [t0, t1]])
        else:
            raise ValueError(f"force[{i}]: unknown type {kind!r}; expected one of {FORCE_TYPES} or a callable")
        unknown = set(it) - {"type", "force", "amplitude", "frequency", "phase", "offset", "center", "radius",
                             "t_start", "t_end"}
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}")
        kinds.append(kind)
        params.append(p)
    return tuple(kinds), tuple(params)


def _make_force(kinds, params, d):
    def F(x, t):
        out = jnp.zeros_like(x)
        for kind, p in zip(kinds, params):
            if callable(kind):
                out = out + jnp.broadcast_to(kind(x, t), x.shape)
            elif kind == "constant":
                out = out + p[None, :d]
            elif kind == "sine":
                amp, freq, ph, off = p[:d], p[d], p[d + 1], p[d + 2:2 * d + 2]
                out = out + (off + amp * jnp.sin(2.0 * jnp.pi * freq * t + ph))[None]
            elif kind == "region":
                f, c, r = p[:d], p[d:2 * d], p[2 * d]
                inside = jnp.sum((x - c) ** 2, axis=1) <= r * r
                out = out + jnp.where(inside[:, None], f[None], 0.0)
            elif kind == "window":
                f, t0, t1 = p[:d], p[d], p[d + 1]
                on = (t >= t0) & (t < t1)
                out = out + jnp.where(on, f, 0.0)[None]
        return out

    return F


# --- the compiled kernels ----------------------------------------------------------------------

def _setup(A, lp, TH, x0, goal, fp, kmin, kmax, mass, unit_damping):
    An, x, THn, lpn = flatten_batch(A, x0, TH, lp)  # (N, K, d, d), (N, d), (N, K, d, d+1), (N, K)
    f = make_field(An, lpn, goal, fp)
    weights, speed_A = make_weights(fp, lpn), fp[1]

    def policy(xd):
        """``(f(x_d), K_P(x_d), K_D)``, each (N, d)."""
        w, w_speed = weights(xd)
        v = field.tied_velocity(w, xd - goal, An, speed_A, jnp, w_speed, fp[2])
        raw = field.affine_mix(w, xd, THn[..., :-1], THn[..., -1], xp=jnp)  # (60): sum_k w_k [x_d; 1]^T theta_k
        k = stiffness_map(raw, kmin, kmax, jnp)
        kd = 2.0 * jnp.sqrt(k if unit_damping else mass * k)
        return v, k, kd

    return x, policy, f


def _step_fn(policy, F, dt, mass, ff, via, refn):
    n_via = via.shape[0]

    def step(carry, t):
        x, v, xd, vdprev, sums, rmin = carry[:6]
        vd, k, kd = policy(xd)
        u = -k * (x - xd) - kd * (v - vd)
        if ff:
            u = u + mass * (vd - vdprev) / dt
        vn = v + dt * (u + F(x, t * dt)) / mass
        xn = x + dt * vn
        dv = vn - v
        inc = jnp.stack([
            jnp.sqrt(jnp.sum(dv * dv, axis=1)),
            jnp.sqrt(jnp.sum(vn * vn, axis=1)),
            0.5 * jnp.sum(u * u, axis=1),
            _costs.path_sq_dist(x, refn),
            jnp.sqrt(jnp.sum(k * k, axis=1)),
        ])
        out = (xn, vn, xd + dt * vd, vd, sums + inc, jnp.minimum(rmin, _costs.ref_sq_dists(x, xn, refn)))
        if n_via:
            out = out + (jnp.minimum(carry[6], _costs.via_sq_dists(xn, via)),)
        return out, (xn, vn, xd, k)

    return step


@partial(jax.jit, static_argnames=("n_steps", "force_kinds", "unit_damping", "ff"))
def _impedance_costs(A, lp, TH, fp, goal, x0, via, cw, ref, force_params, dt, kmin, kmax, mass, *,
                     n_steps, force_kinds, unit_damping, ff):
    """Raw components (8) and outcomes, packed by :func:`~dspolicy.improve.rollout.pack_outcomes`."""
    P, S, d = A.shape[0], x0.shape[0], x0.shape[1]
    x, policy, f = _setup(A, lp, TH, x0, goal, fp, kmin, kmax, mass, unit_damping)
    N = x.shape[0]
    F = _make_force(force_kinds, force_params, d)
    refn = batch_reference(ref, P)
    # f(x_0) as "previous": no feed-forward kick
    carry0 = (x, jnp.zeros_like(x), x, f(x), jnp.zeros((5, N)), _costs.ref_sq_dists(x, x, refn))
    n_via = via.shape[0]
    if n_via:
        carry0 = carry0 + (_costs.via_sq_dists(x, via),)
    step = _step_fn(policy, F, dt, mass, ff, via, refn)

    def scan_step(carry, t):
        return step(carry, t)[0], None

    carry, _ = jax.lax.scan(scan_step, carry0, jnp.arange(n_steps, dtype=float))
    xT, sums, rmin = carry[0], carry[4], carry[5]
    vmin = carry[6] if n_via else jnp.zeros((N, 0))
    raw = jnp.concatenate([_costs.stack_components(goal, xT, vmin, sums[:4], dt, jnp.zeros(N), rmin, n_steps),
                           (sums[4] * dt)[None]])  # (8, N): the seven of COMPONENTS and "stiffness"
    never = jnp.zeros(N, dtype=bool)
    return pack_outcomes(raw, cw, xT, vmin, never, jnp.full(N, -1), P, S)


@partial(jax.jit, static_argnames=("n_steps", "force_kinds", "unit_damping", "ff"))
def _impedance_paths(A, lp, TH, fp, goal, x0, force_params, dt, kmin, kmax, mass, *,
                     n_steps, force_kinds, unit_damping, ff):
    """``x, xdot, x_d`` (P, S, T+1, d) and ``K_P`` (P, S, T, d)."""
    P, S, d = A.shape[0], x0.shape[0], x0.shape[1]
    x, policy, f = _setup(A, lp, TH, x0, goal, fp, kmin, kmax, mass, unit_damping)
    F = _make_force(force_kinds, force_params, d)
    carry0 = (x, jnp.zeros_like(x), x, f(x), jnp.zeros((5, x.shape[0])), jnp.zeros((x.shape[0], 0)))
    step = _step_fn(policy, F, dt, mass, ff, jnp.zeros((0, d)), jnp.zeros((x.shape[0], 0, d)))
    carry, (xs, vs, xds, ks) = jax.lax.scan(step, carry0, jnp.arange(n_steps, dtype=float))
    xs = jnp.concatenate([x[None], xs], axis=0)
    vs = jnp.concatenate([jnp.zeros_like(x)[None], vs], axis=0)
    xds = jnp.concatenate([xds, carry[2][None]], axis=0)

    def shape(a):
        return jnp.transpose(a.reshape((a.shape[0], P, S, d)), (1, 2, 0, 3))

    return shape(xs), shape(vs), shape(xds), shape(ks)


# --- the public class -----------------------------------------------------------------------------

class ImpedanceRollouts(RolloutBase):
    """Batched, compiled impedance rollouts with the interface of :class:`~dspolicy.improve.rollout.Rollouts`.

    Parameters
    ----------
    policy : DSPolicy
        With ``n_extra == K d (d+1)`` (see :func:`stiffness_policy`).
    starts : array (S, d) or (d,)
    dt : float
        Integration step (s), e.g. 1e-3.
    n_steps : int
    force : array (d,), dict, callable, list of those, or None
        ``F_ext`` (module docstring).
    k_bounds : (K_min, K_max)
        N/m.  Default: ``policy.k_bounds`` if set (by :func:`stiffness_policy`).
    mass : float
        kg.
    damping : {"unit", "mass"}
        ``K_D = 2 sqrt(K_P)`` (default, the paper's) or ``2 sqrt(m K_P)``.
    via_points : array (n_via, d) or None
    weights : CostWeights, dict or None
        None: :meth:`CostWeights.via_point_task`.  A dict may hold a
        ``"stiffness"`` key (overrides ``stiffness_weight``).
    stiffness_weight : float
        ``alpha_2`` of (63).
    feedforward : {"none", "acceleration"}
        ``U_f``.

    Raises
    ------
    ValueError
        Bad bounds, damping, force (naming the field), shapes, or a ``dt``
        with ``dt sqrt(K_max/m) > 0.5`` (:func:`check_step`).

    Notes
    -----
    :meth:`evaluate` returns a :class:`~dspolicy.improve.rollout.RolloutResult`
    whose ``components`` are :data:`IMPEDANCE_COMPONENTS` (``"stiffness"``
    added); its ``collided`` is all False (the point mass meets no obstacle).
    """

    components = IMPEDANCE_COMPONENTS

    def __init__(self, policy, starts, dt=1e-3, n_steps=5000, force=None, k_bounds=None, mass=DEFAULT_MASS,
                 damping="unit", via_points=None, weights=None, stiffness_weight=2e-4, feedforward="none",
                 scales=None):
        d, K = policy.d, policy.K
        if d not in (2, 3):
            raise ValueError(f"the point mass is 2-D or 3-D, the policy has d = {d}")
        if getattr(policy, "n_local", 0):
            raise ValueError(f"the stiffness (60) has one entry per component of the model; a policy with "
                             f"{policy.n_local} local components has no stiffness for them")
        if policy.n_extra != n_stiffness_params(K, d):
            raise ValueError(f"policy.n_extra must be K d (d+1) = {n_stiffness_params(K, d)} stiffness parameters, "
                             f"got {policy.n_extra}; build it with stiffness_policy()")
        if k_bounds is None:
            k_bounds = getattr(policy, "k_bounds", None)
            if k_bounds is None:
                raise ValueError("k_bounds is required (the policy has none)")
        self.k_bounds = check_k_bounds(k_bounds)
        self.damping, self.mass = check_damping(damping, mass)
        if feedforward not in FEEDFORWARD:
            raise ValueError(f"feedforward must be one of {FEEDFORWARD}, got {feedforward!r}")
        self.feedforward = feedforward
        if weights is None:
            weights = CostWeights.via_point_task()
        elif isinstance(weights, dict):
            weights = dict(weights)
            if "stiffness" in weights:
                stiffness_weight = weights.pop("stiffness")
            weights = CostWeights.from_dict(weights)
        self.weights = weights
        super().__init__(policy, starts, dt, n_steps, via_points,
                         None if scales is None else np.append(np.asarray(scales, float), 1.0),
                         imitate=weights.imitation > 0)
        check_step(self.dt, self.k_bounds[1], mass)
        self.force = force
        self._force_kinds, force_params = parse_forces(force, d)
        sw = float(stiffness_weight)
        if not (np.isfinite(sw) and sw >= 0):
            raise ValueError(f"cost weight 'stiffness' must be a finite number >= 0, got {stiffness_weight!r}")
        self.stiffness_weight = sw
        self._consts = self._device_constants(tuple(force_params))

    def weight_vector(self):
        """Weights of :data:`IMPEDANCE_COMPONENTS`, in order, (8,)."""
        return np.concatenate([self.weights.vector(), [self.stiffness_weight]])

    def _stiffness(self, theta):
        K, d = self.policy.K, self.policy.d
        return theta[:, self.policy.n_motion:].reshape(theta.shape[0], K, d, d + 1)

    def _static(self):
        return dict(n_steps=self.n_steps, force_kinds=self._force_kinds, unit_damping=self.damping == "unit",
                    ff=self.feedforward == "acceleration")

    def _kernel(self, theta, A, lp, growth):  # no obstacles: growth has no effect
        fp, goal, x0, via, cw, ref, forces = self._consts
        kmin, kmax = self.k_bounds
        return _impedance_costs(A, lp, self._stiffness(theta), fp, goal, x0, via, cw, ref, forces, self.dt, kmin, kmax,
                                self.mass, **self._static())

    def _paths(self, theta_batch):
        theta, A, lp = self._thetas(theta_batch)
        fp, goal, x0, _, _, _, forces = self._consts
        kmin, kmax = self.k_bounds
        return [np.asarray(a) for a in _impedance_paths(A, lp, self._stiffness(theta), fp, goal, x0, forces, self.dt,
                                                        kmin, kmax, self.mass, **self._static())]

    def trajectories(self, theta_batch, return_velocities=False, return_desired=False):
        """Mass positions ``x`` (P, S, T+1, d); optionally ``xdot`` and ``x_d`` (same shape)."""
        xs, vs, xds, _ = self._paths(theta_batch)
        out = (xs,) + ((vs,) if return_velocities else ()) + ((xds,) if return_desired else ())
        return out if len(out) > 1 else xs

    def stiffness_profiles(self, theta_batch):
        """``K_P(x_d,t)`` per axis, (P, S, T, d), ``t = 0..T-1``."""
        return self._paths(theta_batch)[3]

    def desired(self, theta_batch):
        """The target ``x_d`` (P, S, T+1, d) and the stiffness ``K_P`` (P, S, T, d) of each sample and start: what
        an executor tracks (:class:`~dspolicy.improve.executed.ExecutedImpedanceRollouts`).  Both depend on the
        policy alone: ``x_d`` is integrated open loop from the start."""
        return tuple(self._paths(theta_batch)[2:])

    def __repr__(self):
        return (f"ImpedanceRollouts(S={self.n_starts}, dt={self.dt}, n_steps={self.n_steps}, "
                f"k_bounds={self.k_bounds}, mass={self.mass}, damping={self.damping!r}, "
                f"n_via={self.via_points.shape[0]}, forces={len(self._force_kinds)})")
