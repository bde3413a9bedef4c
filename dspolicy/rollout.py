"""Compiled, batched rollouts of DS policies and their costs.

:class:`Rollouts` integrates ``xdot = f(x)`` for a population of policies
``theta`` (P, m) from every start state (S, d) with fixed-step explicit
Euler, ``x_{t+1} = x_t + dt f(x_t)``, for ``n_steps`` steps, and returns the
cost components of :mod:`dspolicy.costs`.

Implementation: one jitted function.  The population and the starts are
flattened into one batch of ``N = P * S`` rollouts (row ``p * S + s``) and
``jax.lax.scan`` runs over time; the cost accumulators live in the scan
carry, so the cost path never stores a trajectory (only
:meth:`Rollouts.trajectories` does).  The fixed weight parameters are
precomputed once (``c_k = log pi_k + log|P_k|`` and ``P_k mu_k``, see
:meth:`~dspolicy.policy.DSPolicy.weight_params`).  A state with
``sdf(x) < 0`` for any obstacle is a collision: the rollout stops there (its
state freezes and no running cost accrues).  JAX compiles once per
(P, S, n_steps, K, d, obstacle types x number of tool spheres, n_via);
obstacle sizes, positions, tool-sphere offsets and radii,
``dt``, weights and the policy parameters are arguments, so changing them
does not recompile.

Nothing here raises for bad parameters: a rollout that produces NaN or inf
gets total cost ``+inf``.

Use with an ask/tell optimizer (see :mod:`dspolicy.policy`)::

    policy = DSPolicy.from_model(model, mode="paper")
    ro = Rollouts(policy, starts, dt=0.01, n_steps=1000, obstacles=[Sphere(c, r)],
                  weights=CostWeights.obstacle_task())
    X, info = policy.repair(opt.mean, opt.ask())
    res = ro.evaluate(X)             # res.total (P,), res.components {name: (P,)}
    assert res.n_unstable == 0
    opt.tell(X, res.total)
    opt.mean = policy.project_mean(opt.mean)

Performance (benchmarks/bench_rollouts.py): at the paper's size (P = 10,
T = 1000, K = 5, d = 3) one :meth:`Rollouts.evaluate` takes about 2 ms on
CPU, some 30x faster than a numpy loop over time; compiling takes about
0.6 s.  The step is written with broadcasting and reductions only: on CPU,
XLA fuses those, while each tiny ``dot`` would be a separate library call.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from . import costs as _costs
from ._jax import jax, jnp
from .costs import COMPONENTS, CostWeights
from .obstacles import OBSTACLE_TYPES, as_tool_spheres, obstacles_from_config

__all__ = ["Rollouts", "RolloutResult"]

#: ``jax.lax.scan`` unroll factor used by default (measured in benchmarks/bench_rollouts.py)
DEFAULT_UNROLL = 4


@dataclass
class RolloutResult:
    """Costs and outcomes of a batch of rollouts (all numpy).

    Attributes
    ----------
    total : array (P,)
        ``sum_c weight_c * component_c`` (+ user costs), mean over starts;
        ``+inf`` where any rollout of the policy had NaN or inf.
    components : dict name -> array (P,)
        Weighted contributions (they sum to ``total`` when finite), mean
        over starts: the built-in :data:`~dspolicy.costs.COMPONENTS` and the
        user costs.
    raw_components : dict name -> array (P,)
        The same, unweighted.
    components_per_start : dict name -> array (P, S)
        Weighted, per start.
    total_per_start : array (P, S)
    collided : bool array (P, S)
    collision_step : int array (P, S)
        Index ``t_c`` of the first state inside an obstacle (0: started
        inside), ``-1`` if none.
    final : array (P, S, d)
        ``x_T``, or the point where the rollout stopped.
    goal_error : array (P, S)
        ``|x_T - x_g|``.
    via_point_errors : array (P, n_via)
        ``min_t |x_t - x_n^via|``, the worst (max) over starts.
    finite : bool array (P,)
        Whether every rollout of the policy stayed finite.
    stable : bool array (P,)
        :meth:`DSPolicy.is_stable` of each ``theta`` (condition (41)).
    """

    total: np.ndarray
    components: dict
    raw_components: dict
    components_per_start: dict
    total_per_start: np.ndarray
    collided: np.ndarray
    collision_step: np.ndarray
    final: np.ndarray
    goal_error: np.ndarray
    via_point_errors: np.ndarray
    finite: np.ndarray
    stable: np.ndarray

    @property
    def n_unstable(self):
        return int(np.sum(~self.stable))


# --- the compiled kernels -------------------------------------------------------------

def _make_field(A, goal, wc, wP, wPmu):
    """``f(x)`` for a flat batch: A (N, K, d, d), x (N, d) -> (N, d).

    Written with broadcasting and reductions only (no dot products): on CPU,
    XLA fuses these into one loop per step, while each tiny ``dot`` would be
    a separate library call (about 5x slower per step, measured).
    """
    K = wP.shape[0]

    def f(x):
        e = x - goal
        if K == 1:
            return jnp.sum(A[:, 0] * e[:, None, :], axis=-1)
        z = jnp.sum(wP[None] * x[:, None, None, :], axis=-1) - wPmu  # P_k x - P_k mu_k, (N, K, d)
        logp = wc - 0.5 * jnp.sum(z * z, axis=-1)
        logp = logp - jnp.max(logp, axis=1, keepdims=True)
        w = jnp.exp(logp)
        w = w / jnp.sum(w, axis=1, keepdims=True)
        B = jnp.sum(w[:, :, None, None] * A, axis=1)  # sum_k w_k A_k, (N, d, d)
        return jnp.sum(B * e[:, None, :], axis=-1)

    return f


def _pair_sdf(kind, params, x):
    """Clearance of one (obstacle, tool sphere) pair: ``params = [obstacle params, o (d), r]``."""
    d = x.shape[-1]
    return OBSTACLE_TYPES[kind].sdf_from_params(params[: -(d + 1)], x + params[-(d + 1):-1], jnp) - params[-1]


def _make_collide(obs_kinds, obs_params):
    """``hit(x)`` (N, d) -> bool (N,): a tool sphere inside an obstacle."""

    def hit(x):
        out = jnp.zeros(x.shape[0], dtype=bool)
        for kind, params in zip(obs_kinds, obs_params):
            out = out | (_pair_sdf(kind, params, x) < 0.0)
        return out

    return hit


def _make_collide_segment(obs_kinds, obs_params):
    """``hit(x0, x1)`` (N, d) x 2 -> bool (N,): the Euler step x0 -> x1 may touch an obstacle.

    Checking only the sampled states lets a fast rollout jump over a thin
    wall (a 1 cm bucket wall at 1.4 m/s and dt = 0.01 s).  The test here is
    conservative and never misses a crossing: with the (exact, outside)
    distances ``r0 = sdf(x0)``, ``r1 = sdf(x1)``, the segment lies in the
    union of the two free balls when ``|x1 - x0| <= r0 + r1``; otherwise,
    or when ``x1`` is inside, the step counts as a collision.  The tool
    spheres' clearances ``sdf(x + o_j) - r_j`` are 1-Lipschitz too, so the
    same test holds for them.
    """

    def hit(x0, x1):
        L = jnp.sqrt(jnp.sum((x1 - x0) ** 2, axis=1))
        out = jnp.zeros(x0.shape[0], dtype=bool)
        for kind, params in zip(obs_kinds, obs_params):
            r0, r1 = _pair_sdf(kind, params, x0), _pair_sdf(kind, params, x1)
            out = out | (r1 < 0.0) | (r0 + r1 < L)
        return out

    return hit


def _flatten_batch(A, x0):
    P, S = A.shape[0], x0.shape[0]
    return jnp.repeat(A, S, axis=0), jnp.tile(x0, (P, 1))


@partial(jax.jit, static_argnames=("n_steps", "obs_kinds", "unroll"))
def _rollout_costs(A, x0, goal, wc, wP, wPmu, obs_params, via, dt, cw, penalty, *, n_steps, obs_kinds, unroll):
    """Batched rollouts and their raw cost components.

    Shapes: A (P, K, d, d), x0 (S, d), goal (d,), wc (K,), wP (K, d, d),
    wPmu (K, d), obs_params tuple of 1-D arrays, via (n_via, d), cw (6,).
    Returns one array (P, S, 6 + 4 + d + n_via); :func:`_unpack_costs`
    turns it into a dict of (P, S) arrays (and ``raw`` (6, P, S), ``final``
    (P, S, d), ``via_min`` (P, S, n_via)).

    The carry holds the state, the previous command, the ``alive`` flag
    (not yet stopped by a collision), the running sums
    ``(sum |dxdot|, sum |xdot|, sum |xdot|^2 / 2, number of steps taken)``
    stacked as one (4, N) array, and the via-point minima.  The step of the
    collision is the number of steps taken by a rollout that stopped.
    """
    P, S = A.shape[0], x0.shape[0]
    n_via = via.shape[0]
    An, x = _flatten_batch(A, x0)
    N = x.shape[0]
    f = _make_field(An, goal, wc, wP, wPmu)
    hit = _make_collide(obs_kinds, obs_params)
    hit_step = _make_collide_segment(obs_kinds, obs_params)
    carry0 = (x, f(x), ~hit(x), jnp.zeros((4, N)))  # f(x_0) as "previous": no jump at t = 0
    if n_via:
        carry0 = carry0 + (_costs.via_sq_dists(x, via),)

    def step(carry, _):
        x, vprev, alive, sums = carry[:4]
        v = f(x)
        dv = v - vprev
        speed2 = jnp.sum(v * v, axis=1)
        inc = jnp.stack([jnp.sqrt(jnp.sum(dv * dv, axis=1)), jnp.sqrt(speed2), 0.5 * speed2, jnp.ones(N)])
        sums = sums + jnp.where(alive, inc, 0.0)
        x_new = jnp.where(alive[:, None], x + dt * v, x)
        alive = alive & ~hit_step(x, x_new)
        x = x_new
        out = (x, v, alive, sums)
        if n_via:
            out = out + (jnp.minimum(carry[4], _costs.via_sq_dists(x, via)),)
        return out, None

    carry, _ = jax.lax.scan(step, carry0, None, length=n_steps, unroll=unroll)
    x, _, alive, sums = carry[:4]
    vmin = carry[4] if n_via else jnp.zeros((N, 0))
    collided = ~alive
    cstep = jnp.where(collided, sums[3].astype(jnp.int64), -1)
    raw = jnp.stack([
        jnp.sum((goal - x) ** 2, axis=1),
        jnp.sum(vmin, axis=1),
        sums[0] * dt,
        sums[1] * dt,
        sums[2] * dt,
        _costs.collision_component(collided, cstep, n_steps, penalty),
    ])  # (6, N)
    fin = jnp.all(jnp.isfinite(x), axis=1) & jnp.all(jnp.isfinite(raw), axis=0)
    total = _costs.nonfinite_to_inf(jnp.sum(cw[:, None] * jnp.where(jnp.isfinite(raw), raw, 0.0), axis=0), fin)
    # one output array (a single device-to-host copy), unpacked by _unpack_costs
    packed = jnp.concatenate([
        raw.T, total[:, None], fin[:, None].astype(float), collided[:, None].astype(float),
        cstep[:, None].astype(float), x, vmin,
    ], axis=1)  # (N, 6 + 4 + d + n_via)
    return packed.reshape(P, S, -1)


def _unpack_costs(packed, d):
    """The dict of arrays in the packed output of :func:`_rollout_costs` (numpy)."""
    n = len(COMPONENTS)
    return {
        "raw": np.moveaxis(packed[..., :n], -1, 0),  # (6, P, S)
        "total": packed[..., n],
        "finite": packed[..., n + 1] > 0.5,
        "collided": packed[..., n + 2] > 0.5,
        "collision_step": packed[..., n + 3].astype(np.int64),
        "final": packed[..., n + 4:n + 4 + d],
        "via_min": packed[..., n + 4 + d:],
    }


@partial(jax.jit, static_argnames=("n_steps", "obs_kinds"))
def _rollout_paths(A, x0, goal, wc, wP, wPmu, obs_params, dt, *, n_steps, obs_kinds):
    """States and applied velocities, (P, S, T+1, d) each (``xdot[T] = 0``; 0 once stopped)."""
    P, S, d = A.shape[0], x0.shape[0], x0.shape[1]
    An, x = _flatten_batch(A, x0)
    f = _make_field(An, goal, wc, wP, wPmu)
    hit = _make_collide(obs_kinds, obs_params)
    hit_step = _make_collide_segment(obs_kinds, obs_params)

    def step(carry, t):
        x, alive = carry
        v = jnp.where(alive[:, None], f(x), 0.0)
        x_new = x + dt * v
        alive = alive & ~hit_step(x, x_new)
        return (x_new, alive), (x_new, v)

    _, (xs, vs) = jax.lax.scan(step, (x, ~hit(x)), jnp.arange(n_steps))
    xs = jnp.concatenate([x[None], xs], axis=0)  # (T+1, N, d)
    vs = jnp.concatenate([vs, jnp.zeros_like(x)[None]], axis=0)
    shape = (n_steps + 1, P, S, d)
    return (jnp.transpose(xs.reshape(shape), (1, 2, 0, 3)), jnp.transpose(vs.reshape(shape), (1, 2, 0, 3)))


# --- the public class -------------------------------------------------------------------

class Rollouts:
    """Batched, compiled rollouts of a :class:`~dspolicy.policy.DSPolicy`.

    Parameters
    ----------
    policy : DSPolicy
    starts : array (S, d) or (d,)
    dt : float
        Euler step (s).
    n_steps : int
        ``T``.
    obstacles : sequence of Obstacle or config dicts
    via_points : array (n_via, d) or None
    tool_spheres : array (J, d + 1) or None
        A tool model (:func:`dspolicy.obstacles.as_tool_spheres`): spheres at
        offsets ``o_j`` from the state with radii ``r_j``; a state collides
        when any sphere overlaps an obstacle.  None: the state is a point.
    weights : CostWeights, dict or None
        None: ``CostWeights()`` (the paper's (62) alphas).
    user_costs : callable, sequence or dict of callables, or None
        See :mod:`dspolicy.costs`; evaluated in numpy on the trajectories.
    unroll : int
        ``jax.lax.scan`` unroll factor.

    Notes
    -----
    The goal is the policy's attractor ``x_g``.  A start inside an obstacle
    collides at step 0 (configs reject that with
    :func:`~dspolicy.obstacles.check_free`).
    """

    def __init__(self, policy, starts, dt=0.01, n_steps=1000, obstacles=(), via_points=None, weights=None,
                 user_costs=None, unroll=DEFAULT_UNROLL, tool_spheres=None):
        self.policy = policy
        d = policy.d
        starts = np.atleast_2d(np.asarray(starts, float))
        if starts.ndim != 2 or starts.shape[1] != d:
            raise ValueError(f"starts must have shape (S, {d}), got {starts.shape}")
        if starts.shape[0] < 1 or not np.all(np.isfinite(starts)):
            raise ValueError("starts must be a non-empty array of finite numbers")
        self.starts = starts
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt}")
        self.dt = dt
        self.n_steps = int(n_steps)
        if self.n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        self.obstacles = obstacles_from_config(obstacles, d)
        self.tool_spheres = as_tool_spheres(tool_spheres, d)
        via_points = np.zeros((0, d)) if via_points is None else np.asarray(via_points, float)
        if via_points.size == 0:
            via_points = np.zeros((0, d))
        elif via_points.ndim == 1:
            via_points = via_points[None]
        if via_points.ndim != 2 or via_points.shape[1] != d:
            raise ValueError(f"via_points must have shape (n_via, {d}), got {via_points.shape}")
        if not np.all(np.isfinite(via_points)):
            raise ValueError("via_points contain NaN or inf")
        self.via_points = via_points
        if weights is None:
            weights = CostWeights()
        elif isinstance(weights, dict):
            weights = CostWeights.from_dict(weights)
        self.weights = weights
        self.goal = np.asarray(policy.attractor, float)
        self.collision_penalty = (float(weights.collision_penalty) if weights.collision_penalty is not None
                                  else _costs.collision_penalty_default(starts, self.goal))
        self.user_costs = _costs.normalize_user_costs(user_costs)
        self.unroll = max(1, int(unroll))
        c, prec, pmu = policy.weight_params()
        # constant kernel arguments, on the device once (device_put runs no JAX op, so compiles nothing)
        # one (kind, params) pair per obstacle and tool sphere: params = [obstacle params, o_j, r_j]
        self._obs_kinds = tuple(o.kind for o in self.obstacles for _ in self.tool_spheres)
        self._wparams, self._obs_params, self._goal, self._x0, self._via, self._cw = jax.device_put((
            tuple(np.asarray(a, float) for a in (c, prec, pmu)),
            tuple(np.concatenate([np.asarray(o.params(), float), sph]) for o in self.obstacles
                  for sph in self.tool_spheres),
            self.goal.copy(), starts.copy(), via_points.copy(), weights.vector()))

    @property
    def n_starts(self):
        return int(self.starts.shape[0])

    def _A(self, theta_batch):
        theta = np.asarray(theta_batch, float)
        if theta.ndim == 1:
            theta = theta[None]
        with np.errstate(all="ignore"):
            return theta, self.policy.to_A(theta)

    def evaluate(self, theta_batch):
        """Roll out every policy from every start and compute the costs.

        Parameters
        ----------
        theta_batch : array (P, m) or (m,)

        Returns
        -------
        RolloutResult
        """
        theta, A = self._A(theta_batch)
        out = _rollout_costs(A, self._x0, self._goal, *self._wparams, self._obs_params, self._via,
                             self.dt, self._cw, self.collision_penalty, n_steps=self.n_steps,
                             obs_kinds=self._obs_kinds, unroll=self.unroll)
        out = _unpack_costs(np.asarray(out), self.policy.d)
        raw = out["raw"]  # (6, P, S)
        cw = self.weights.vector()
        with np.errstate(invalid="ignore", over="ignore"):
            weighted = cw[:, None, None] * raw
            w_mean, r_mean = weighted.mean(axis=2), raw.mean(axis=2)
        per_start = {c: weighted[i] for i, c in enumerate(COMPONENTS)}
        raw_d = {c: raw[i] for i, c in enumerate(COMPONENTS)}
        comps = {c: w_mean[i] for i, c in enumerate(COMPONENTS)}
        raw_mean = {c: r_mean[i] for i, c in enumerate(COMPONENTS)}
        total_ps = out["total"].copy()
        if self.user_costs:
            trajs, xdots = self.trajectories(theta, return_velocities=True)
            with np.errstate(all="ignore"):
                user = _costs.evaluate_user_costs(self.user_costs, trajs, xdots)
            for name, v in user.items():
                per_start[name] = raw_d[name] = v
                comps[name] = raw_mean[name] = v.mean(axis=1)
                total_ps = total_ps + v
        total_ps = np.where(np.isfinite(total_ps), total_ps, np.inf)
        finite = np.all(out["finite"], axis=1)
        with np.errstate(invalid="ignore"):
            total = np.mean(total_ps, axis=1)
            final = out["final"]
            goal_error = np.linalg.norm(final - self.goal, axis=-1)
            via_err = np.sqrt(np.max(out["via_min"], axis=1)) if self.via_points.shape[0] else np.zeros((len(theta), 0))
        total = np.where(np.isfinite(total), total, np.inf)
        return RolloutResult(
            total=total, components=comps, raw_components=raw_mean, components_per_start=per_start,
            total_per_start=total_ps, collided=out["collided"], collision_step=out["collision_step"],
            final=final, goal_error=goal_error, via_point_errors=via_err, finite=finite,
            stable=self.policy.is_stable_A(A) & np.all(np.isfinite(theta), axis=1),
        )

    def trajectories(self, theta_batch, return_velocities=False):
        """States of every rollout, for plotting.

        Parameters
        ----------
        theta_batch : array (P, m) or (m,)
        return_velocities : bool

        Returns
        -------
        traj : array (P, S, T+1, d)
            Frozen at the stop point after a collision.
        xdot : array (P, S, T+1, d), only if ``return_velocities``
            Applied commands (0 once stopped, and at ``T``).
        """
        _, A = self._A(theta_batch)
        xs, vs = _rollout_paths(A, self._x0, self._goal, *self._wparams, self._obs_params, self.dt,
                                n_steps=self.n_steps, obs_kinds=self._obs_kinds)
        if return_velocities:
            return np.asarray(xs), np.asarray(vs)
        return np.asarray(xs)

    def __repr__(self):
        return (f"Rollouts(S={self.n_starts}, dt={self.dt}, n_steps={self.n_steps}, "
                f"obstacles={len(self.obstacles)}, n_via={self.via_points.shape[0]})")
