"""The stiffness policy on the arm: a given target ``x_d(t)`` and stiffness ``K_P(t)`` tracked under a force.

The high level's stiffness task (:mod:`dspolicy.improve.impedance`, paper (50)-(60)) defines, for each policy
sample and start, the desired path ``x_d`` (T+1, d) and the per-axis stiffness ``K_P`` (T, d) at the arm's 1 ms
step.  Here the arm's 1 kHz Cartesian impedance controller tracks them with a constant external force on the tool
(``xfrc_applied``), and the tool trajectory the arm produced comes back, stopped at the first contact or limit
violation as in :func:`~dspolicy.robot.rollouts.arm_rollout` (docs/method.md, section 5; docs/robot.md).

- :func:`track` and :func:`track_population` work on world arrays and one :class:`PandaSim`: module-level functions
  of plain arrays, for an engine to call per chunk on workers that keep one simulator each.
- :func:`plane_frame`, :func:`to_world`, :func:`to_task`, :func:`stiffness_to_world`: a 2-D task lies on the plane
  ``world = origin + u e_u + v e_v`` (``task.arm.plane``), whose axes are world axes (the controller's stiffness is a
  diagonal in world axes), the normal axis held at ``k_normal``; a 3-D task's coordinates are the world's.
- :class:`TrackingExecutor`: the executor of :class:`dspolicy.improve.executed.ExecutedImpedanceRollouts`,
  in the task's coordinates.

Nothing here knows about policies or costs.
"""

from __future__ import annotations

import numpy as np

from ..scenes import PANDA_STEP
from .executor import SimExecutor, rows

__all__ = ["track", "track_chunk", "track_population", "plane_frame", "to_world", "to_task", "stiffness_to_world",
           "sample_stopped", "TrackingExecutor"]


def sample_stopped(x, stop, n_steps, r):
    """The tool trajectory at the task's step, frozen where it stopped.

    Parameters
    ----------
    x : array (n, 3)
        The tool at every arm step that ran.
    stop : int or None
        The arm step it stopped at (None: it ran to the end).
    n_steps, r : int
        ``T`` and the arm steps per task step.

    Returns
    -------
    X : array (T+1, 3)
        ``x`` every ``r`` arm steps; after a stop, the samples before it, then the tool where it stopped.
    t_c : int
        The task steps taken before the stop, ``ceil(stop / r)``; -1 if none.
    """
    X = np.empty((int(n_steps) + 1, 3))
    if stop is None:
        X[:] = x[::r]
        return X, -1
    t_c = -(-int(stop) // r)  # ceil
    X[:t_c] = x[:stop:r][:t_c]
    X[t_c:] = x[stop]
    return X, t_c


def track(sim, x_d, k_p, force=None):
    """One target and stiffness schedule tracked on the arm from rest at ``x_d[0]``, stopped at the first contact
    (any scene geom) or joint-speed or torque violation.

    Parameters
    ----------
    sim : PandaSim
        Reset here (at the IK posture of ``x_d[0]``, tool down).
    x_d : array (T+1, 3)
        The target at every arm step (world coordinates); its velocity is the differences over the step.
    k_p : array (T, 3)
        The diagonal stiffness (world axes, N/m) of steps ``0..T-1`` (step ``T``, whose command moves nothing
        recorded, keeps step ``T-1``'s).
    force : array (3,) or None
        A constant force on the tool (world, N).

    Returns
    -------
    dict
        ``x`` (T+1, 3) the tool at every step, frozen after a stop; ``command`` (T, 3) the controller's
        translational force ``K_P (x_d - x) + K_D (xdot_d - xdot)`` (N) at steps ``0..T-1``, zero after a stop;
        ``stop_step`` (the steps taken before the stop, -1 if none), ``stop_reason`` (``"contact"``, the violated
        limit, or None), ``contacts``, ``contact_bodies``, ``tool_mass`` (kg, the controller's estimate at the start),
        ``arm_steps``, ``wall`` (s).
    """
    x_d = np.asarray(x_d, float)
    k_p = np.asarray(k_p, float)
    T = x_d.shape[0] - 1
    if x_d.ndim != 2 or x_d.shape[1] != 3 or T < 1:
        raise ValueError(f"x_d must have shape (T+1, 3) with T >= 1, got {x_d.shape}")
    if k_p.shape != (T, 3):
        raise ValueError(f"k_p must have shape (T, 3) = {(T, 3)}, got {k_p.shape}")
    xdot_d = np.empty_like(x_d)
    xdot_d[:-1] = np.diff(x_d, axis=0) / sim.dt
    xdot_d[-1] = xdot_d[-2]
    sim.reset(x0=x_d[0])
    mass = sim.controller.mass
    res = sim.run(x_d, k_p=np.vstack([k_p, k_p[-1:]]), force=force, xdot_d=xdot_d, record_every=T + 1,
                  stop_on_contact=True, stop_on_torque=True)
    X, t_c = sample_stopped(res["x"], res["stop_step"], T, 1)
    cmd = np.zeros((T, 3))
    n_run = T if t_c < 0 else t_c
    cmd[:n_run] = res["command"][:n_run]
    n = len(res["x"])
    return {"x": X, "command": cmd, "stop_step": t_c, "stop_reason": res["stop_reason"], "contacts": res["contacts"],
            "contact_bodies": res["contact_bodies"], "tool_mass": mass, "arm_steps": n,
            "wall": n * sim.dt / max(res["real_time_factor"], 1e-12)}


def track_chunk(sim, chunk, force=None):
    """:func:`track` of each ``(x_d, k_p)`` pair of ``chunk`` (world arrays (T+1, 3), (T, 3)), one after the other on
    ``sim``: a list of its dicts, in order.  Each resets ``sim``, so an engine may cut a population anyhow
    (:meth:`dspolicy._engine.Engine.map_sim`)."""
    return [track(sim, x_d, k_p, force) for x_d, k_p in chunk]


def _check_population(X_d, K):
    X_d, K = np.asarray(X_d, float), np.asarray(K, float)
    if X_d.ndim != 4 or K.shape != X_d.shape[:2] + (X_d.shape[2] - 1, 3):
        raise ValueError(f"X_d must be (P, S, T+1, 3) and K (P, S, T, 3), got {X_d.shape} and {K.shape}")
    return X_d, K


def _pairs(X_d, K):
    return [(X_d[p, s], K[p, s]) for p in range(X_d.shape[0]) for s in range(X_d.shape[1])]


def track_population(sim, X_d, K, force=None):
    """:func:`track` of every sample from every start, one after the other on ``sim``.

    Parameters
    ----------
    sim : PandaSim
    X_d : array (P, S, T+1, 3)
        World coordinates, at the arm's step.
    K : array (P, S, T, 3)
        Diagonal stiffness, world axes (N/m).
    force : array (3,) or None

    Returns
    -------
    list (P) of lists (S) of :func:`track`'s dicts.
    """
    X_d, K = _check_population(X_d, K)
    return rows(track_chunk(sim, _pairs(X_d, K), force), X_d.shape[1])


# --- the task's coordinates -------------------------------------------------------------------------

def plane_frame(plane, d):
    """``(origin (3,), E (3, d))`` with ``world = origin + E p``: a 2-D task's plane, or the identity for d = 3.

    ``plane`` is ``task.arm.plane`` (``origin``, ``e_u``, ``e_v``; None for a 3-D task).  ValueError unless
    ``e_u`` and ``e_v`` are unit vectors along two different world axes.
    """
    if d == 3 and plane is None:
        return np.zeros(3), np.eye(3)
    if d != 2 or plane is None:
        raise ValueError(f"a {d}-D task {'needs' if plane is None else 'takes no'} plane on the arm (2-D: a plane, "
                         f"3-D: none)")
    E = np.column_stack([np.asarray(plane["e_u"], float), np.asarray(plane["e_v"], float)])
    if not (np.array_equal(np.sort(np.abs(E), axis=0), [[0, 0], [0, 0], [1, 1]])
            and np.abs(E).sum(axis=1).max() == 1):
        raise ValueError(f"plane: e_u and e_v must be unit vectors along two different world axes, got "
                         f"{plane['e_u']}, {plane['e_v']}")
    return np.asarray(plane["origin"], float), E


def to_world(p, origin, E):
    """Task points (..., d) -> world (..., 3): ``origin + E p``."""
    return origin + np.asarray(p, float) @ E.T


def to_task(x, origin, E):
    """World points (..., 3) -> the task's coordinates (..., d): ``E^T (x - origin)``, the part along the normal
    dropped."""
    return (np.asarray(x, float) - origin) @ E


def stiffness_to_world(k, E, k_normal=None):
    """Per-axis task stiffness (..., d) -> the world diagonal (..., 3), the normal axis at ``k_normal`` (d = 2)."""
    A = np.abs(E)  # a permutation of world axes: the diagonal stays diagonal
    out = np.asarray(k, float) @ A.T
    if E.shape[1] < 3:
        out = out + float(k_normal) * (1.0 - A.sum(axis=1))
    return out


class TrackingExecutor(SimExecutor):
    """The arm as the executor of the stiffness task (``task.rollouts = "panda"`` with ``task.impedance``).

    Parameters
    ----------
    base : array (3,)
        The robot base (world, on the table).
    plane : dict or None
        ``task.arm.plane`` for a 2-D task (``origin``, ``e_u``, ``e_v``, ``k_normal``); None: 3-D.
    d : int
        The task's dimension.
    scene : {"empty", "bucket"}
    engine : dspolicy._engine.Engine or None
        Where the rollouts run (:class:`~dspolicy.robot.executor.SimExecutor`): in chunks of :func:`track_chunk`
        on the engine's workers; the results are the same, bit for bit.

    :meth:`track` takes the task's arrays and returns trajectories in the task's coordinates; one :class:`PandaSim`,
    built on first use, runs them all.
    """

    def __init__(self, base, plane=None, d=3, scene="empty", engine=None):
        super().__init__(base, scene, engine)
        self.plane = plane
        self.d = int(d)
        self.origin, self.E = plane_frame(plane, self.d)
        self.k_normal = None if plane is None else float(plane["k_normal"])

    @classmethod
    def from_config(cls, task):
        """From a resolved ``task`` table: ``arm.base`` and ``arm.plane`` (a 2-D task has one), the empty scene."""
        plane = task["arm"]["plane"]
        return cls(task["arm"]["base"], plane, 2 if plane is not None else 3)

    def world(self, points):
        """Points (n, d) of the task's coordinates in the world's (n, 3), through the plane of a 2-D task."""
        return to_world(np.asarray(points, float).reshape(-1, self.d), self.origin, self.E).reshape(-1, 3)

    def track(self, X_d, K, force, dt):
        """The samples' targets ``X_d`` (P, S, T+1, d) and stiffness ``K`` (P, S, T, d) under ``force`` (d,), in the
        task's coordinates, at the step ``dt`` (the arm's).

        Returns a list (P) of lists (S) of :func:`track`'s dicts with ``x`` (T+1, d) and ``command`` (T, d) in the
        task's coordinates (``x_world`` (T+1, 3), ``command_world`` (T, 3) as the arm ran them) and ``k_p``, the
        task's ``K`` (T, d).
        """
        if abs(float(dt) - PANDA_STEP) > 1e-12:
            raise ValueError(f"dt must be the arm's step {PANDA_STEP:g} s, got {dt!r}")
        X_d, K = np.asarray(X_d, float), np.asarray(K, float)
        f = None if force is None else to_world(force, 0.0, self.E)
        Xw, Kw = _check_population(to_world(X_d, self.origin, self.E), stiffness_to_world(K, self.E, self.k_normal))
        out = rows(self.map(track_chunk, _pairs(Xw, Kw), force=f), X_d.shape[1])
        for p, row in enumerate(out):
            for s, o in enumerate(row):
                o["x_world"], o["command_world"] = o["x"], o["command"]
                o["x"], o["command"], o["k_p"] = to_task(o["x"], self.origin, self.E), o["command"] @ self.E, K[p, s]
        return out

    def __repr__(self):
        return f"TrackingExecutor(base={self.base.tolist()}, d={self.d}, plane={self.plane})"
