"""Rollout costs, paper (14), (61)-(62), read as docs/method.md, section 3.3 explains.

A rollout from a start ``x_0`` integrates ``x_{t+1} = x_t + dt xdot_t`` with
the commanded velocity ``xdot_t = f(x_t)`` for ``t = 0..T-1``
(``T = n_steps``), unless it collides first (below).  Its named cost
components, *unweighted* ("raw"), are

=================  ============================================================
``terminal``       ``|x_g - x_T|^2``; after a collision ``x_T`` is the point
                   where the rollout stopped
``via_point``      ``sum_n min_{t=0..T} |x_n^via - x_t|^2`` (0 without via points)
``acceleration``   ``sum_{t=1}^{T-1} |xdot_t - xdot_{t-1}| dt`` (differences of
                   consecutive commands; no jump from rest at t = 0)
``velocity``       ``sum_{t=0}^{T-1} |xdot_t| dt`` (the path length)
``control``        ``1/2 sum_{t=0}^{T-1} |xdot_t|^2 dt``; with ``R = alpha_3 I``
                   the weighted term is ``alpha_3/2 |xdot|^2``: R used once,
                   not twice as (61) prints it
``collision``      ``C (1 + (T - t_c) / T)`` if the rollout collided, else 0;
                   ``t_c`` is the number of steps it took (``1..T``: the
                   step ``t_c - 1 -> t_c`` was flagged; ``0`` if it started
                   inside)
``imitation``      ``1/T sum_{t=0}^{T-1} dist(x_t, R)^2 + 1/M sum_j dist(r_j, X)^2``,
                   ``X`` the rollout's polyline ``x_0 .. x_T``: how far the rollout strays from the path
                   ``R`` that the imitated DS (the policy of ``theta0``)
                   draws from the same start without obstacles, a polyline
                   of ``M = 64`` points ``r_j`` equally spaced in arc length,
                   plus how far the path's points are from the rollout (a
                   rollout that skips part of the path pays for it; both
                   ways, docs/method.md, section 3.9)
=================  ============================================================

The total is ``sum_c weight_c * raw_c / scale_c`` with :class:`CostWeights`;
the weights of ``acceleration``, ``velocity`` and ``control`` are the paper's
``alpha_1, alpha_2, alpha_3``.  Two sets of units (docs/method.md, section
3.9):

- *raw* (``scale_c = 1``, the paper's cost): :class:`CostWeights`' defaults
  are those of the obstacle task, (62): ``alpha = (1e-5, 0.1, 1e-3)``, and
  no imitation term;
- *normalised* (:func:`cost_scales`): every component is divided by the
  task's own scale of it, built from the workspace diagonal ``L``, the
  imitated DS's speed ``V`` and arrival time ``T_a``, so that one set of
  weights, :meth:`CostWeights.normalized`, serves a task in millimetres and
  one in metres.  This is the default of a task config.

Collision (Section VI-A; the penalty is our choice, documented here): when
the Euler step ``x_t -> x_{t+1}`` may touch an obstacle, the rollout stops at
``x_{t+1}`` and no further running cost accrues (the command of that step is
counted).  The step counts as touching when ``x_{t+1}`` is inside
(``sdf < 0``) or when ``sdf(x_t) + sdf(x_{t+1}) < |x_{t+1} - x_t|``: a
conservative segment test, so that a fast rollout cannot jump over a thin
wall between two samples.  The collision
component is ``C`` for having collided plus ``C`` times the fraction of the
horizon left, so that among colliding rollouts, colliding later is better,
and any collision costs at least ``C``.  ``C`` is
``CostWeights.collision_penalty``, by default ``1e3 * scale^2`` with
``scale = max_s |x_0,s - x_g|`` (the distance to travel; the terminal cost
of a policy that never moves is ``scale^2``, so a collision always costs
more than giving up).

Several start states ``s = 1..S``: every component is computed per start, in
JAX inside the batched rollout (:mod:`dspolicy.improve.rollout`), as arrays
(P, S); the reported components and total are the **mean over starts**
(P,).

NaN or inf anywhere in a rollout (a state, or any component) makes that
start's total, hence the policy's total, ``+inf``: it ranks last.

User-defined costs: a callable ``f(traj, xdot) -> float or dict`` of one
rollout, ``traj`` (T+1, d) and ``xdot`` (T+1, d) numpy arrays (``xdot[t] =
f(x_t)`` while the rollout runs, 0 after it stopped, and ``xdot[T] = 0``),
is evaluated in numpy after the batched rollout; a float is added under the
callable's name (or its key in a dict of callables), a dict under its keys.
User costs enter the total with weight 1, averaged over starts like the rest.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from .._jax import jnp

__all__ = ["CostWeights", "COMPONENTS", "NORMALIZED_WEIGHTS", "cost_scales", "collision_penalty_default",
           "collision_penalty", "reference_costs", "impedance_reference_costs", "normalize_user_costs",
           "evaluate_user_costs", "nonfinite_to_inf", "as_points"]

#: the built-in components, in this order everywhere
COMPONENTS = ("terminal", "via_point", "acceleration", "velocity", "control", "collision", "imitation")

#: the default weights of normalised costs (:meth:`CostWeights.normalized`): a task error of 1 % of the
#: workspace diagonal (the default tolerance) costs 10, a rollout that keeps 1 % of the diagonal off the
#: imitated DS's path all along costs 0.2 (10 %: 20; docs/method.md, section 3.9); chosen on the task suite
#: (docs/improvement.md)
NORMALIZED_WEIGHTS = {"terminal": 1e5, "via_point": 1e5, "acceleration": 1e-2, "velocity": 1e-2, "control": 0.0,
                      "collision": 1e5, "imitation": 1e3}


@dataclass(frozen=True)
class CostWeights:
    """Weights of the cost components; ``total = sum_c weight_c * component_c``.

    Parameters
    ----------
    terminal, via_point : float
        Weights of ``|x_g - x_T|^2`` and of the via-point term.
    acceleration, velocity, control : float
        The paper's ``alpha_1, alpha_2, alpha_3`` (defaults: (62)).
    collision : float
        Weight of the collision component.
    imitation : float
        Weight of the imitation component (0: the paper's cost).
    collision_penalty : float or None
        ``C`` in the collision component; None: ``1e3 * scale^2`` (see the
        module docstring).

    Raises
    ------
    ValueError
        A negative or non-finite weight, naming the field.
    """

    terminal: float = 1.0
    via_point: float = 1.0
    acceleration: float = 1e-5
    velocity: float = 0.1
    control: float = 1e-3
    collision: float = 1.0
    imitation: float = 0.0
    collision_penalty: float | None = None

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name == "collision_penalty":
                continue
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"cost weight '{f.name}' must be a number, got {v!r}") from None
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"cost weight '{f.name}' must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, v)

    @classmethod
    def obstacle_task(cls, **kw):
        """Section VI-A, (62): ``alpha = (1e-5, 0.1, 1e-3)``, no via points."""
        return cls(**{"acceleration": 1e-5, "velocity": 0.1, "control": 1e-3, **kw})

    @classmethod
    def via_point_task(cls, **kw):
        """Section VI-B, (63) without the stiffness term: ``alpha_1 = 1e-3``, ``alpha_3 = 1e-6``.

        (63)'s ``alpha_2 = 2e-4`` multiplies ``|K_P|``, not the speed, so
        ``velocity`` is 0 here.
        """
        return cls(**{"acceleration": 1e-3, "velocity": 0.0, "control": 1e-6, **kw})

    @classmethod
    def normalized(cls, **kw):
        """The default weights of normalised costs (:data:`NORMALIZED_WEIGHTS`), updated by ``kw``."""
        return cls(**{**NORMALIZED_WEIGHTS, **kw})

    @classmethod
    def coerce(cls, weights):
        """``weights`` as CostWeights: an instance as it is, a mapping by :meth:`from_dict`, None the defaults."""
        if weights is None:
            return cls()
        return cls.from_dict(weights) if isinstance(weights, dict) else weights

    @classmethod
    def from_dict(cls, doc):
        """From a mapping; unknown keys raise ValueError naming them."""
        doc = dict(doc or {})
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(doc) - names)
        if unknown:
            raise ValueError(f"unknown cost weight(s) {unknown}; expected {sorted(names)}")
        return cls(**doc)

    def as_dict(self):
        return asdict(self)

    def vector(self):
        """The weights of :data:`COMPONENTS`, in order, (7,)."""
        return np.array([getattr(self, c) for c in COMPONENTS], float)


def cost_scales(length, speed, duration, dt):
    """The scale of each component of :data:`COMPONENTS` in a task, (7,): what normalised costs divide by.

    Parameters
    ----------
    length : float
        ``L``, the workspace diagonal.
    speed : float
        ``V``, the imitated DS's mean speed along its rollouts.
    duration : float
        ``T_a``, the imitated DS's arrival time.
    dt : float
        The step.

    Returns
    -------
    array (7,)
        ``L^2`` (terminal, via_point, collision), ``V dt`` (acceleration: the
        normalised term is the total variation of the velocity over ``V``),
        ``L`` (velocity: the path length), ``V^2 T_a`` (control: the
        imitated DS's own ``int |xdot|^2 dt``, within a factor of about 1),
        ``L^2`` (imitation, a mean squared distance).  Every normalised
        component is then unit-free (docs/method.md, section 3.9).
    """
    L, V, T, dt = (float(v) for v in (length, speed, duration, dt))
    if not all(np.isfinite(v) and v > 0 for v in (L, V, T, dt)):
        raise ValueError(f"cost scales must be positive and finite, got L={L:g}, V={V:g}, T_a={T:g}, dt={dt:g}")
    by_name = {"terminal": L * L, "via_point": L * L, "acceleration": V * dt, "velocity": L, "control": V * V * T,
               "collision": L * L, "imitation": L * L}
    return np.array([by_name[c] for c in COMPONENTS], float)


def collision_penalty_default(starts, goal):
    """``1e3 * scale^2``, ``scale = max_s |x_0,s - x_g|`` (1e3 if every start is the goal)."""
    starts = np.atleast_2d(np.asarray(starts, float))
    scale = float(np.max(np.linalg.norm(starts - np.asarray(goal, float), axis=1)))
    return 1e3 * (scale**2 if scale > 0 else 1.0)


def collision_penalty(weights, starts, goal):
    """The penalty ``C`` of a collision: ``weights.collision_penalty``, else :func:`collision_penalty_default`."""
    if weights.collision_penalty is not None:
        return float(weights.collision_penalty)
    return collision_penalty_default(starts, goal)


# --- JAX pieces used by the rollout scan ------------------------------------------

def segment_sq_dist(p, a, ab, xp=jnp):
    """``|p - (a + t ab)|^2`` with ``t`` the projection of ``p`` clipped to [0, 1]: the squared distance of
    points to segments ``a -> a + ab``, broadcast over (..., d) -> (...); a zero ``ab`` is the point ``a``."""
    ap = p - a
    L2 = xp.sum(ab * ab, axis=-1)
    t = xp.clip(xp.sum(ap * ab, axis=-1) / xp.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    diff = ap - t[..., None] * ab
    return xp.sum(diff * diff, axis=-1)


def path_sq_dist(x, ref, xp=jnp):
    """The squared distance of each point to a polyline: x (N, d), ref (N, M, d) -> (N,); zeros if ``M < 2``.

    ``min_j |x - p_j(x)|^2`` over the segments ``r_j -> r_{j+1}``, with
    ``p_j(x)`` the point of segment ``j`` nearest to ``x`` (the projection,
    clipped to the segment).  ``xp`` is numpy or jax.numpy.
    """
    if ref.shape[1] < 2:
        return xp.zeros(x.shape[0])
    return xp.min(segment_sq_dist(x[:, None, :], ref[:, :-1], ref[:, 1:] - ref[:, :-1], xp), axis=1)


def ref_sq_dists(a, b, ref, xp=jnp):
    """The squared distance of each reference point to the segment ``a -> b``: a, b (N, d), ref (N, M, d) -> (N, M).

    The segment is one Euler step of the rollout (``a == b``: a point), so
    the running minimum over the steps is the distance to the rollout's
    polyline, and the imitated DS's own rollout, whose resampled path the
    reference is, pays nothing.  ``xp`` is numpy or jax.numpy.
    """
    return segment_sq_dist(ref, a[:, None, :], (b - a)[:, None, :], xp)


def imitation_component(forward, ref_min, n_steps):
    """``forward / T + mean_j ref_min_j`` (jnp), (N,); 0 without a reference path (``M = 0``).

    ``forward`` (N,) is ``sum_t dist(x_t, R)^2`` over the steps taken,
    ``ref_min`` (N, M) is ``dist(r_j, X)^2``, the squared distance of each
    reference point to the rollout's polyline.
    """
    if ref_min.shape[1] == 0:
        return jnp.zeros(ref_min.shape[0])
    return forward / max(int(n_steps), 1) + jnp.mean(ref_min, axis=1)


def via_sq_dists(x, via):
    """``|x - x_n^via|^2``: x (N, d), via (n_via, d) -> (N, n_via) (jnp)."""
    diff = x[:, None, :] - via[None, :, :]
    return jnp.sum(diff * diff, axis=-1)


def stack_components(goal, x_final, vmin, running, dt, collision, ref_min, n_steps):
    """The raw components of :data:`COMPONENTS`, in order, for a batch of rollouts (jnp), (7, N).

    Parameters
    ----------
    goal : (d,)
    x_final : (N, d)
        ``x_T``, or where the rollouts stopped.
    vmin : (N, n_via)
        ``min_t |x_t - x_n^via|^2``.
    running : (4, N)
        The sums over the steps of ``|xdot_t - xdot_{t-1}|``, ``|xdot_t|``,
        the control term (each multiplied by ``dt`` here) and
        ``dist(x_t, R)^2``.
    dt : float
    collision : (N,)
        The collision component.
    ref_min : (N, M)
        ``dist(r_j, X)^2`` (M = 0 without the imitation term).
    n_steps : int
        ``T``.
    """
    return jnp.stack([
        jnp.sum((goal - x_final) ** 2, axis=1),
        jnp.sum(vmin, axis=1),
        running[0] * dt,
        running[1] * dt,
        running[2] * dt,
        collision,
        imitation_component(running[3], ref_min, n_steps),
    ])


def collision_component(collided, step, n_steps, penalty):
    """``C (1 + (T - t_c)/T)`` where collided, else 0 (jnp, elementwise)."""
    remaining = (n_steps - step) / max(int(n_steps), 1)
    return jnp.where(collided, penalty * (1.0 + remaining), 0.0)


def nonfinite_to_inf(total, *flags):
    """``total`` with +inf where it, or any ``flags`` (bool "finite" arrays), is not finite."""
    xp = jnp if not isinstance(total, np.ndarray) else np
    ok = xp.isfinite(total)
    for f in flags:
        ok = ok & f
    return xp.where(ok, total, xp.inf)


# --- numpy reference ----------------------------------------------------------------

def reference_costs(traj, xdot, goal, dt, via_points=None, collided=False, collision_step=-1, penalty=0.0,
                    reference=None):
    """The raw components of one rollout in plain numpy (the definitions above).

    Parameters
    ----------
    traj : array (T+1, d)
    xdot : array (T+1, d)
        Commanded velocities, zero once stopped (as passed to user costs).
    goal : array (d,)
    dt : float
    via_points : array (n_via, d) or None
    collided : bool
    collision_step : int
        ``t_c`` when ``collided``.
    penalty : float
        ``C``.
    reference : array (M, d) or None
        The imitated DS's path, a polyline (None: the imitation component is 0).

    Returns
    -------
    dict name -> float, keys :data:`COMPONENTS`.
    """
    traj, xdot = np.asarray(traj, float), np.asarray(xdot, float)
    T = traj.shape[0] - 1
    n_run = T if not collided else max(int(collision_step), 0)
    v = xdot[:n_run]
    out = {
        "terminal": float(np.sum((goal - traj[-1]) ** 2)),
        "via_point": 0.0,
        "acceleration": float(np.sum(np.linalg.norm(np.diff(v, axis=0), axis=1)) * dt) if n_run > 1 else 0.0,
        "velocity": float(np.sum(np.linalg.norm(v, axis=1)) * dt),
        "control": float(0.5 * np.sum(v * v) * dt),
        "collision": float(penalty * (1.0 + (T - collision_step) / max(T, 1))) if collided else 0.0,
        "imitation": 0.0,
    }
    if reference is not None:
        ref = np.asarray(reference, float)
        forward = np.sum(path_sq_dist(traj[:n_run], np.broadcast_to(ref, (n_run,) + ref.shape), np)) / max(T, 1)
        seg = [ref_sq_dists(traj[t:t + 1], traj[t + 1:t + 2], ref[None], np)[0] for t in range(max(T, 1))]
        backward = np.min(seg, axis=0).mean()
        out["imitation"] = float(forward + backward)
    if via_points is not None and len(via_points):
        dist2 = np.sum((traj[None, :, :] - np.asarray(via_points, float)[:, None, :]) ** 2, axis=-1)
        out["via_point"] = float(np.sum(dist2.min(axis=1)))
    return out


def impedance_reference_costs(traj, command, k_p, goal, dt, via_points=None, collided=False, collision_step=-1,
                              penalty=0.0, reference=None):
    """The raw components of one impedance rollout (paper (63), :mod:`dspolicy.improve.impedance`) in plain numpy.

    The mass (or tool) velocities are the differences ``v_{t+1} = (x_{t+1} - x_t) / dt`` (exact for the point
    mass's semi-implicit Euler step), from rest (``v_0 = 0``), zero once stopped.  ``terminal``, ``via_point``,
    ``velocity``, ``collision`` and ``imitation`` are :func:`reference_costs`' of that trajectory; the others are
    the impedance task's: ``acceleration`` ``sum_{t=0}^{T-1} |v_{t+1} - v_t| dt`` (the jump from rest counted),
    ``control`` ``1/2 sum_t |u_t|^2 dt`` with ``u`` the controller's command, ``stiffness`` ``sum_t |K_P(t)| dt``,
    each over the steps taken.

    Parameters
    ----------
    traj : array (T+1, d)
        Positions, frozen after a stop.
    command : array (T, d)
        The controller's command ``u_t`` (the external force excluded).
    k_p : array (T, d)
        The stiffness per axis.
    goal, dt, via_points, collided, collision_step, penalty, reference
        As in :func:`reference_costs`.

    Returns
    -------
    dict name -> float: the keys of :data:`COMPONENTS` and ``"stiffness"``.
    """
    traj = np.asarray(traj, float)
    T = traj.shape[0] - 1
    n_run = T if not collided else max(int(collision_step), 0)
    V = np.zeros_like(traj)
    V[:n_run] = np.diff(traj, axis=0)[:n_run] / dt
    out = reference_costs(traj, V, goal, dt, via_points, collided, collision_step, penalty, reference)
    u, k = np.asarray(command, float)[:n_run], np.asarray(k_p, float)[:n_run]
    if n_run:
        out["acceleration"] += float(np.linalg.norm(V[0]) * dt)
    out["control"] = float(0.5 * np.sum(u * u) * dt)
    out["stiffness"] = float(np.sum(np.linalg.norm(k, axis=1)) * dt)
    return out


# --- user-defined costs ---------------------------------------------------------------

def normalize_user_costs(user_costs):
    """``None``, a callable, a sequence of callables or a dict name -> callable -> list of (name, fn)."""
    if user_costs is None:
        return []
    if callable(user_costs):
        items = [(getattr(user_costs, "__name__", "user"), user_costs)]
    elif isinstance(user_costs, dict):
        items = list(user_costs.items())
    else:
        items = [(getattr(f, "__name__", f"user{i}"), f) for i, f in enumerate(user_costs)]
    seen = set()
    for name, fn in items:
        if not callable(fn):
            raise ValueError(f"user cost {name!r} is not callable")
        if name in COMPONENTS:
            raise ValueError(f"user cost name {name!r} clashes with a built-in component")
        if name in seen:
            raise ValueError(f"two user costs are named {name!r}")
        seen.add(name)
    return [(str(n), f) for n, f in items]


def evaluate_user_costs(user_costs, trajs, xdots):
    """Evaluate user costs on every rollout.

    Parameters
    ----------
    user_costs : list of (name, callable)
        From :func:`normalize_user_costs`.
    trajs, xdots : arrays (P, S, T+1, d)

    Returns
    -------
    dict name -> array (P, S)
        Non-numeric or non-finite values become +inf.
    """
    P, S = trajs.shape[:2]
    out = {}
    for name, fn in user_costs:
        for p in range(P):
            for s in range(S):
                val = fn(trajs[p, s], xdots[p, s])
                vals = val if isinstance(val, dict) else {name: val}
                for key, v in vals.items():
                    if key in COMPONENTS:
                        raise ValueError(f"user cost {name!r} returned the built-in name {key!r}")
                    arr = out.setdefault(str(key), np.full((P, S), np.inf))
                    try:
                        v = float(v)
                    except (TypeError, ValueError):
                        v = np.inf
                    arr[p, s] = v if np.isfinite(v) else np.inf
    return out


def as_points(value, d, field_name):
    """Points (n, d) from ``value``: None or empty gives (0, d); ValueError naming ``field_name``."""
    pts = np.zeros((0, d)) if value is None else np.asarray(value, float)
    if pts.size == 0:
        return np.zeros((0, d))
    if pts.ndim == 1:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != d:
        raise ValueError(f"{field_name} must have shape (n, {d}), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{field_name} contain NaN or inf")
    return pts
