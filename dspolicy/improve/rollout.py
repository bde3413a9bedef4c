"""Compiled, batched rollouts of DS policies and their costs; docs/method.md, sections 3.3-3.4.

:class:`RolloutBase` holds what both kinds of rollouts share: the checks of
the starts, the step, the horizon and the via-points, the batch layout and
the assembly of a :class:`RolloutResult` from the compiled kernel's packed
output.  Its subclasses are

- :class:`Rollouts` (here): the state follows the policy exactly,
  ``x_{t+1} = x_t + dt f(x_t)`` (explicit Euler), with obstacles and a tool
  model; the cost components of :mod:`dspolicy.improve.costs`;
- :class:`~dspolicy.improve.impedance.ImpedanceRollouts`: a point mass tracks
  the policy under a learned variable stiffness and an external force.

Implementation: one jitted function per kind.  The population and the
starts are flattened into one batch of ``N = P * S`` rollouts (row
``p * S + s``) and ``jax.lax.scan`` runs over time; the cost accumulators
live in the scan carry, so the cost path never stores a trajectory (only
``trajectories`` does).  The field is :func:`dspolicy.learn.field.tied_velocity`
with one ``A`` and one row of log-prior offsets per rollout (local components,
section 3.11), at the imitated DS's speed for a policy that keeps it (section
3.10), capped at the policy's ``max_speed`` (section 2.8).  A step during which the
state may touch an obstacle is a collision: the rollout stops there (its
state freezes and no running cost accrues).  JAX compiles once per
(P, S, n_steps, K, d, obstacle types x number of tool spheres, n_via);
obstacle sizes, positions, tool-sphere offsets and radii, ``dt``, weights and
the policy parameters are arguments, so changing them does not recompile.

Nothing here raises for bad parameters: a rollout that produces NaN or inf
gets total cost ``+inf``.

The loop with an ask/tell optimizer is the example of
:mod:`dspolicy.improve.policy`.  One evaluation, with an obstacle on the way:

>>> import numpy as np
>>> from dspolicy.improve import DSPolicy, Rollouts, Sphere
>>> policy = DSPolicy([1.0], [[0.0, 0.0]], [np.eye(2)], [-np.eye(2)], [0.0, 0.0])
>>> ro = Rollouts(policy, [[2.0, 0.0], [0.0, 2.0]], dt=0.1, n_steps=50,
...               obstacles=[Sphere([1.0, 0.0], 0.2)])
>>> res = ro.evaluate(policy.theta0)           # res.total (P,), res.components {name: (P,)}
>>> res.collided.tolist()                      # the first start runs into the sphere
[[True, False]]
>>> round(float(res.final[0, 0, 0]), 4), res.n_unstable
(1.181, 0)

(``x_t = 2 * 0.9^t``: the step from 1.312 to 1.181 enters the sphere, whose
surface is at 1.2, and the rollout stops where that step ended.)

Performance (benchmarks/bench_rollouts.py): at the paper's size (P = 10,
T = 1000, K = 5, d = 3) one :meth:`Rollouts.evaluate` takes about 2 ms on
CPU, some 25x faster than a numpy loop over time; compiling takes about
0.6 s.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from .._jax import jax, jnp
from ..evaluate.imitation import arc_length_resample
from ..learn import field
from . import costs as _costs
from .costs import COMPONENTS, CostWeights
from .obstacles import as_tool_spheres, make_collide, make_collide_segment, obstacles_from_config, pair_clearance

__all__ = ["Rollouts", "RolloutResult", "RolloutBase"]

#: ``jax.lax.scan`` unroll factor used by default (measured in benchmarks/bench_rollouts.py)
DEFAULT_UNROLL = 4
#: points of each start's reference path (the imitation term)
REFERENCE_POINTS = 64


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
        over starts: the built-in components and the user costs.
    raw_components : dict name -> array (P,)
        The same, unweighted.
    components_per_start : dict name -> array (P, S)
        Weighted, per start.
    total_per_start : array (P, S)
    collided : bool array (P, S)
    collision_step : int array (P, S)
        The number of steps a colliding rollout took before it stopped
        (``t_c``, see :mod:`dspolicy.improve.costs`; 0: it started inside),
        ``-1`` if it did not collide.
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


# --- pieces shared by the compiled kernels ------------------------------------------------

def flatten_batch(A, x0, *extra):
    """The batch layout: policies (P, ...) and starts (S, d) -> rows ``p * S + s`` (N = P S)."""
    P, S = A.shape[0], x0.shape[0]
    return (jnp.repeat(A, S, axis=0), jnp.tile(x0, (P, 1))) + tuple(jnp.repeat(e, S, axis=0) for e in extra)


def field_params(policy):
    """The policy's fixed field constants for the kernels: ``(WeightParams, speed_A, max_speed)`` (NumPy arrays;
    ``speed_A`` (K_model, d, d), or None for a policy of free speed; ``max_speed`` a float or None, section 2.8)."""
    wp = field.WeightParams(*(np.asarray(a, float) for a in policy.weight_params()))
    return wp, (None if policy.speed_A is None else np.array(policy.speed_A, float)), policy.max_speed


def make_weights(fp, lpn):
    """``x`` (N, d) -> ``(w, w_speed)``: the policies' weights (N, K), with ``lpn`` (N, K) each row's log-prior
    offsets (:meth:`DSPolicy.log_prior_offsets`), and those of the first ``K_s`` components alone, ``K_s`` the
    speed's matrices (:func:`dspolicy.learn.field.speed_weights`); ``fp`` from :func:`field_params`."""
    wp, speed_A = fp[:2]
    wp = wp._replace(c=wp.c + lpn)
    K = wp.prec.shape[0]
    n_speed = K if speed_A is None else speed_A.shape[0]

    def weights(x):
        logp = field.fused_log_densities(x, wp, jnp)
        w = field.first_weights(logp, K, jnp)
        return w, field.speed_weights(logp, w, n_speed, jnp)

    return weights


def make_field(An, lpn, goal, fp):
    """The policies' field for a flat batch, A (N, K, d, d), x (N, d) -> (N, d); ``lpn``, ``fp`` as in
    :func:`make_weights`."""
    weights, speed_A = make_weights(fp, lpn), fp[1]

    def f(x):
        w, w_speed = weights(x)
        return field.tied_velocity(w, x - goal, An, speed_A, jnp, w_speed, fp[2])

    return f


def initial_paths(policy, starts, dt, n_steps):
    """The imitated DS's (``theta0``'s) kinematic paths from ``starts`` (S, d), without obstacles, (S, T+1, d)."""
    starts = np.atleast_2d(np.asarray(starts, float))
    th0 = policy.theta0[None]
    xs, _ = _rollout_paths(policy.to_A(th0), policy.log_prior_offsets(th0), field_params(policy),
                           np.asarray(policy.attractor, float), starts, (), float(dt),
                           n_steps=int(n_steps), obs_kinds=())
    return np.asarray(xs)[0]


def reference_paths(paths, n_points=REFERENCE_POINTS):
    """The reference paths of the imitation term (:mod:`dspolicy.improve.costs`): each of the imitated
    DS's paths (:func:`initial_paths`, (S, T+1, d)) resampled to ``n_points`` points equally spaced in
    arc length (:func:`dspolicy.evaluate.imitation.arc_length_resample`), (S, n_points, d)."""
    return np.stack([arc_length_resample(x, n_points) for x in paths])


def batch_reference(ref, P):
    """The reference paths (S, M, d) per rollout of the flat batch, (P S, M, d)."""
    return jnp.tile(ref, (P, 1, 1))


def pack_outcomes(raw, cw, x_final, vmin, collided, cstep, P, S):
    """The kernels' one output array (one device-to-host copy), (P, S, n + 4 + d + n_via).

    ``raw`` (n, N) raw components, ``cw`` (n,) their weights; the total is
    ``+inf`` where a state or a component is not finite.
    """
    fin = jnp.all(jnp.isfinite(x_final), axis=1) & jnp.all(jnp.isfinite(raw), axis=0)
    total = _costs.nonfinite_to_inf(jnp.sum(cw[:, None] * jnp.where(jnp.isfinite(raw), raw, 0.0), axis=0), fin)
    packed = jnp.concatenate([
        raw.T, total[:, None], fin[:, None].astype(float), collided[:, None].astype(float),
        cstep[:, None].astype(float), x_final, vmin,
    ], axis=1)
    return packed.reshape(P, S, -1)


def unpack_outcomes(packed, n, d):
    """The dict of numpy arrays in :func:`pack_outcomes`'s output, ``n`` components in dimension ``d``."""
    return {
        "raw": np.moveaxis(packed[..., :n], -1, 0),  # (n, P, S)
        "total": packed[..., n],
        "finite": packed[..., n + 1] > 0.5,
        "collided": packed[..., n + 2] > 0.5,
        "collision_step": packed[..., n + 3].astype(np.int64),
        "final": packed[..., n + 4:n + 4 + d],
        "via_min": packed[..., n + 4 + d:],
    }


class RolloutBase:
    """What every kind of batched rollout shares: checks, layout, result assembly.

    Parameters
    ----------
    policy : DSPolicy
    starts : array (S, d) or (d,)
    dt : float
        Time step (s).
    n_steps : int
        ``T``.
    via_points : array (n_via, d) or None
    scales : array (n,) or None
        What each raw component is divided by before it is weighted
        (:func:`dspolicy.improve.costs.cost_scales`, normalised costs); None:
        ones (raw costs, the paper's).
    imitate : bool
        Compute the imitation component (the reference paths of
        :func:`reference_paths` of :attr:`initial_paths`); False: it is 0 (a weight of 0 needs no
        reference).

    Subclasses set :attr:`components` (the names of the raw cost components
    in kernel order), :meth:`weight_vector` and :meth:`_kernel`, which
    returns :func:`pack_outcomes`'s output for ``A`` (P, K, d, d) and ``theta`` (P, m).
    """

    components = COMPONENTS

    def __init__(self, policy, starts, dt, n_steps, via_points=None, scales=None, imitate=False):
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
        self.via_points = _costs.as_points(via_points, d, "via_points")
        self.goal = np.asarray(policy.attractor, float)
        n = len(self.components)
        scales = np.ones(n) if scales is None else np.asarray(scales, float).reshape(-1)
        if scales.shape != (n,) or not np.all(np.isfinite(scales) & (scales > 0)):
            raise ValueError(f"scales must be {n} positive finite numbers (one per component), got {scales}")
        self.scales = scales
        self._initial_paths = None
        self.reference = reference_paths(self.initial_paths) if imitate else np.zeros((self.n_starts, 0, d))

    @property
    def initial_paths(self):
        """:func:`initial_paths` from the training starts, (S, T+1, d), rolled out once, on first use
        (the imitation term's reference and the obstacles' growth both start from it)."""
        if self._initial_paths is None:
            self._initial_paths = initial_paths(self.policy, self.starts, self.dt, self.n_steps)
        return self._initial_paths

    @property
    def n_starts(self):
        return int(self.starts.shape[0])

    def _device_constants(self, *extra):
        """The constant kernel arguments, on the device once (``device_put`` runs no JAX op).

        ``(fp, goal, x0, via, cw, ref, *extra)``: ``fp`` from :func:`field_params`, ``cw`` the weights divided by
        the scales, ``ref`` the reference paths (S, M, d), ``M = 0`` without
        the imitation term.
        """
        return jax.device_put((field_params(self.policy), self.goal.copy(),
                               self.starts.copy(), self.via_points.copy(), self.weight_vector() / self.scales,
                               self.reference.copy()) + extra)

    def _thetas(self, theta_batch):
        theta = np.asarray(theta_batch, float)
        if theta.ndim == 1:
            theta = theta[None]
        with np.errstate(all="ignore"):
            return theta, self.policy.to_A(theta), self.policy.log_prior_offsets(theta)

    def weight_vector(self):
        """The weights of :attr:`components`, in order."""
        raise NotImplementedError

    def _kernel(self, theta, A, lp, growth):
        raise NotImplementedError

    #: whether ``evaluate(..., growth=g < 1)`` differs from ``growth=1`` (no obstacles here)
    can_grow = False

    def evaluate(self, theta_batch, growth=1.0):
        """Roll out every policy from every start and compute the costs.

        Parameters
        ----------
        theta_batch : array (P, m) or (m,)
        growth : float in [0, 1]
            The obstacles' size along the continuation of
            :meth:`Rollouts.obstacle_params` (1: the task's obstacles; kinds
            without obstacles ignore it).

        Returns
        -------
        RolloutResult
        """
        growth = float(growth)
        if not 0.0 <= growth <= 1.0:
            raise ValueError(f"growth must lie in [0, 1], got {growth}")
        theta, A, lp = self._thetas(theta_batch)
        packed = self._kernel(theta, A, lp, growth)
        return self._result(unpack_outcomes(np.asarray(packed), len(self.components), self.policy.d), theta, A)

    def _extra_costs(self, theta):
        """Costs added per start (P, S) after the kernel, by name (user costs)."""
        return {}

    def _result(self, out, theta, A):
        raw = out["raw"]  # (n, P, S)
        cw = self.weight_vector() / self.scales
        with np.errstate(invalid="ignore", over="ignore"):
            weighted = cw[:, None, None] * raw
            w_mean, r_mean = weighted.mean(axis=2), raw.mean(axis=2)
        names = self.components
        per_start = {c: weighted[i] for i, c in enumerate(names)}
        raw_d = {c: r_mean[i] for i, c in enumerate(names)}
        comps = {c: w_mean[i] for i, c in enumerate(names)}
        total_ps = out["total"].copy()
        for name, v in self._extra_costs(theta).items():
            per_start[name] = v
            comps[name] = raw_d[name] = v.mean(axis=1)
            total_ps = total_ps + v
        total_ps = np.where(np.isfinite(total_ps), total_ps, np.inf)
        finite = np.all(out["finite"], axis=1)
        P = theta.shape[0]
        with np.errstate(invalid="ignore"):
            total = np.mean(total_ps, axis=1)
            goal_error = np.linalg.norm(out["final"] - self.goal, axis=-1)
            via_err = (np.sqrt(np.max(out["via_min"], axis=1)) if self.via_points.shape[0]
                       else np.zeros((P, 0)))
        total = np.where(np.isfinite(total) & finite, total, np.inf)
        return RolloutResult(
            total=total, components=comps, raw_components=raw_d, components_per_start=per_start,
            total_per_start=total_ps, collided=out["collided"], collision_step=out["collision_step"],
            final=out["final"], goal_error=goal_error, via_point_errors=via_err, finite=finite,
            stable=self.policy.is_stable(theta))


# --- the kinematic kernels ----------------------------------------------------------------------

@partial(jax.jit, static_argnames=("n_steps", "obs_kinds", "unroll"))
def _rollout_costs(A, lp, fp, goal, x0, via, cw, ref, obs_params, dt, penalty, *, n_steps, obs_kinds, unroll):
    """Batched rollouts and their raw cost components, packed by :func:`pack_outcomes`.

    Shapes: A (P, K, d, d), lp (P, K) the log-prior offsets, x0 (S, d), goal (d,), fp the fixed field
    constants (:func:`field_params`),
    obs_params tuple of 1-D arrays, via (n_via, d), cw (7,), ref (S, M, d).

    The carry holds the state, the previous command, the ``alive`` flag
    (not yet stopped by a collision), the running sums
    ``(sum |dxdot|, sum |xdot|, sum |xdot|^2 / 2, sum of the squared distance
    to the reference path, number of steps taken)`` stacked as one (5, N)
    array, the reference points' squared distances to the path so far (N, M)
    and the via-point minima.  The step of the collision is the
    number of steps taken by a rollout that stopped.
    """
    P, S = A.shape[0], x0.shape[0]
    n_via = via.shape[0]
    An, x, lpn = flatten_batch(A, x0, lp)
    N = x.shape[0]
    f = make_field(An, lpn, goal, fp)
    refn = batch_reference(ref, P)
    hit = make_collide(obs_kinds, obs_params)
    hit_step = make_collide_segment(obs_kinds, obs_params)
    carry0 = (x, f(x), ~hit(x), jnp.zeros((5, N)), _costs.ref_sq_dists(x, x, refn))  # f(x_0) as "previous"
    if n_via:
        carry0 = carry0 + (_costs.via_sq_dists(x, via),)

    def step(carry, _):
        x, vprev, alive, sums, rmin = carry[:5]
        v = f(x)
        dv = v - vprev
        speed2 = jnp.sum(v * v, axis=1)
        inc = jnp.stack([jnp.sqrt(jnp.sum(dv * dv, axis=1)), jnp.sqrt(speed2), 0.5 * speed2,
                         _costs.path_sq_dist(x, refn), jnp.ones(N)])
        sums = sums + jnp.where(alive, inc, 0.0)
        x_new = jnp.where(alive[:, None], x + dt * v, x)
        alive = alive & ~hit_step(x, x_new)
        rmin = jnp.minimum(rmin, _costs.ref_sq_dists(x, x_new, refn))
        x = x_new
        out = (x, v, alive, sums, rmin)
        if n_via:
            out = out + (jnp.minimum(carry[5], _costs.via_sq_dists(x, via)),)
        return out, None

    carry, _ = jax.lax.scan(step, carry0, None, length=n_steps, unroll=unroll)
    x, _, alive, sums, rmin = carry[:5]
    vmin = carry[5] if n_via else jnp.zeros((N, 0))
    collided = ~alive
    cstep = jnp.where(collided, sums[4].astype(jnp.int64), -1)
    raw = _costs.stack_components(goal, x, vmin, sums[:4], dt,
                                  _costs.collision_component(collided, cstep, n_steps, penalty),
                                  rmin, n_steps)  # (7, N)
    return pack_outcomes(raw, cw, x, vmin, collided, cstep, P, S)


@partial(jax.jit, static_argnames=("n_steps", "obs_kinds"))
def _rollout_paths(A, lp, fp, goal, x0, obs_params, dt, *, n_steps, obs_kinds):
    """States and applied velocities, (P, S, T+1, d) each (``xdot[T] = 0``; 0 once stopped)."""
    P, S, d = A.shape[0], x0.shape[0], x0.shape[1]
    An, x, lpn = flatten_batch(A, x0, lp)
    f = make_field(An, lpn, goal, fp)
    hit = make_collide(obs_kinds, obs_params)
    hit_step = make_collide_segment(obs_kinds, obs_params)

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


class Rollouts(RolloutBase):
    """Batched, compiled kinematic rollouts of a :class:`~dspolicy.improve.policy.DSPolicy`.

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
        A tool model (:func:`dspolicy.improve.obstacles.as_tool_spheres`):
        spheres at offsets ``o_j`` from the state with radii ``r_j``; a state
        collides when any sphere overlaps an obstacle.  None: the state is a
        point.
    weights : CostWeights, dict or None
        None: ``CostWeights()`` (the paper's (62) alphas).
    scales : array (7,) or None
        Normalised costs: :func:`dspolicy.improve.costs.cost_scales`; None:
        raw costs.
    user_costs : callable, sequence or dict of callables, or None
        See :mod:`dspolicy.improve.costs`; evaluated in numpy on the
        trajectories.
    unroll : int
        ``jax.lax.scan`` unroll factor.

    Notes
    -----
    The goal is the policy's attractor ``x_g``.  A start inside an obstacle
    collides at step 0 (configs reject that with
    :func:`~dspolicy.improve.obstacles.check_free`).
    """

    def __init__(self, policy, starts, dt=0.01, n_steps=1000, obstacles=(), via_points=None, weights=None,
                 user_costs=None, unroll=DEFAULT_UNROLL, tool_spheres=None, scales=None):
        self.weights = weights = CostWeights.coerce(weights)
        super().__init__(policy, starts, dt, n_steps, via_points, scales, imitate=weights.imitation > 0)
        d = policy.d
        self.obstacles = obstacles_from_config(obstacles, d)
        self.tool_spheres = as_tool_spheres(tool_spheres, d)
        self.collision_penalty = _costs.collision_penalty(weights, self.starts, self.goal)
        self.user_costs = _costs.normalize_user_costs(user_costs)
        self.unroll = max(1, int(unroll))
        # one (kind, params) pair per obstacle and tool sphere: params = [obstacle params, o_j, r_j]
        self._obs_kinds = tuple(o.kind for o in self.obstacles for _ in self.tool_spheres)
        self._obs_params = tuple(np.concatenate([np.asarray(o.params(), float), sph]) for o in self.obstacles
                                 for sph in self.tool_spheres)
        self._path_depths = None
        self._consts = self._device_constants(self._obs_params)

    def weight_vector(self):
        """The weights of the seven built-in components, in order (7,)."""
        return self.weights.vector()

    def _kernel(self, theta, A, lp, growth):
        fp, goal, x0, via, cw, ref, obs = self._consts
        if growth < 1.0:
            obs = self.obstacle_params(growth)
        return _rollout_costs(A, lp, fp, goal, x0, via, cw, ref, obs, self.dt, self.collision_penalty,
                              n_steps=self.n_steps, obs_kinds=self._obs_kinds, unroll=self.unroll)

    @property
    def can_grow(self):
        """Whether the initial policy's path enters an obstacle (else growing them changes nothing)."""
        return bool(np.any(self.path_depths > 0))

    @property
    def path_depths(self):
        """How deep the initial policy's path enters each (obstacle, tool sphere) pair, array (n_pairs,).

        ``-min_t c(x_t) + h`` over the rollouts of ``theta0`` from every
        start without obstacles, ``c`` the pair's clearance and ``h`` the
        longest Euler step of those rollouts (the swept collision test flags
        a step that passes closer than about half its length); 0 for a pair
        the path clears.  Computed once, on first use.
        """
        if self._path_depths is None:
            depths = np.zeros(len(self._obs_kinds))
            if len(depths):
                X = self.initial_paths  # (S, T+1, d)
                h = float(np.max(np.linalg.norm(np.diff(X, axis=1), axis=-1), initial=0.0))
                for i, (kind, params) in enumerate(zip(self._obs_kinds, self._obs_params)):
                    depth = -float(np.min(pair_clearance(kind, params, X, np)))
                    depths[i] = depth + h if depth > 0 else 0.0
            self._path_depths = depths
        return self._path_depths

    def obstacle_params(self, growth):
        """The pairs' kernel parameters with the obstacles grown to ``growth`` (docs/method.md, section 3.9).

        Each pair's clearance is raised by ``(1 - growth) * depth``, its
        :attr:`path_depths` entry: the obstacle is eroded by that distance
        (exactly so for an exact signed distance), so at ``growth = 0`` the
        initial policy's path just clears every obstacle, and at
        ``growth = 1`` the obstacles are the task's.  The offset keeps every
        clearance 1-Lipschitz, so the swept collision test stays
        conservative.
        """
        shrink = (1.0 - float(growth)) * self.path_depths
        return jax.device_put(tuple(np.concatenate([p[:-1], [p[-1] - e]])
                                    for p, e in zip(self._obs_params, shrink)))

    def _extra_costs(self, theta):
        if not self.user_costs:
            return {}
        trajs, xdots = self.trajectories(theta, return_velocities=True)
        with np.errstate(all="ignore"):
            return _costs.evaluate_user_costs(self.user_costs, trajs, xdots)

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
        _, A, lp = self._thetas(theta_batch)
        fp, goal, x0, _, _, _, obs = self._consts
        xs, vs = _rollout_paths(A, lp, fp, goal, x0, obs, self.dt, n_steps=self.n_steps, obs_kinds=self._obs_kinds)
        if return_velocities:
            return np.asarray(xs), np.asarray(vs)
        return np.asarray(xs)

    def __repr__(self):
        return (f"Rollouts(S={self.n_starts}, dt={self.dt}, n_steps={self.n_steps}, "
                f"obstacles={len(self.obstacles)}, n_via={self.via_points.shape[0]})")
