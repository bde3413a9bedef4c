"""Obstacles in 2-D and 3-D as signed distance functions (JAX-friendly).

Every obstacle has ``sdf(x)``: the signed distance from ``x`` (..., d) to its
surface, negative inside, positive outside, zero on the surface, vectorized
over the leading dimensions.  A point is *in collision* when ``sdf(x) < 0``
(:meth:`Obstacle.contains`); the surface itself is free.

==========  ================================================================
``Sphere``  ``Sphere(center, radius)``: a ball (a disc in 2-D)
``Box``     ``Box(center, half_sizes)``: axis-aligned rectangle / box
``Cylinder``  ``Cylinder(center, radius, height)``: solid, axis along z,
            ``center`` is the *bottom* centre, it spans
            ``z in [center_z, center_z + height]``; in 2-D a disc of
            ``radius`` around ``center`` (``height`` is ignored)
``Bucket``  ``Bucket(center, radius, height, wall=0.01, bottom=0.01)``: an
            open-topped cylindrical container, ``center`` the bottom centre.
            Its walls are the annulus ``radius <= rho <= radius + wall``
            for ``z in [center_z, center_z + height]``; its bottom plate is
            the disc ``rho <= radius + wall`` for
            ``z in [center_z, center_z + bottom]``.  The inside of the cup
            (``rho < radius``, ``z > center_z + bottom``) is free space, so
            a goal at the bottom centre, slightly above the plate, is
            reachable.  In 2-D it is the cross-section (a "U"): ``rho`` is
            ``|x_0 - center_0|`` and the second coordinate plays ``z``.
==========  ================================================================

The signed distances are exact (for the revolved shapes, distance in the
meridian plane ``(rho, z)``; the bucket is the union of walls and bottom,
``min`` of two exact SDFs, exact outside and of the right sign inside).

Each type stores a flat parameter vector (:meth:`Obstacle.params`), and
:meth:`Obstacle.sdf_from_params` is a pure function of it, so compiled
rollouts take obstacle parameters as arguments and do not recompile when an
obstacle moves.  ``to_dict`` / :func:`obstacle_from_dict` read and write
configuration entries such as ``{"type": "sphere", "center": [0, 0, 0.3],
"radius": 0.05}``.  :func:`make_collide` and :func:`make_collide_segment`
are the rollout kernels' collision tests, on the packed (obstacle, tool
sphere) pairs of :func:`pair_clearance`.
"""

from __future__ import annotations

import numpy as np

from .._jax import jnp

__all__ = ["Obstacle", "Sphere", "Box", "Cylinder", "Bucket", "obstacle_from_dict", "obstacles_from_config",
           "check_free", "OBSTACLE_TYPES", "pair_clearance", "make_collide", "make_collide_segment"]


def _box_sdf(q, xp):
    """SDF of a box from ``q = |x - c| - h`` (..., n) -> (...)."""
    outside = xp.sqrt(xp.sum(xp.maximum(q, 0.0) ** 2, axis=-1))
    inside = xp.minimum(xp.max(q, axis=-1), 0.0)
    return outside + inside


def _box2(a, b, xp):
    """2-D box SDF from the two slab distances ``a``, ``b`` (...)."""
    oa, ob = xp.maximum(a, 0.0), xp.maximum(b, 0.0)
    return xp.sqrt(oa * oa + ob * ob) + xp.minimum(xp.maximum(a, b), 0.0)


def _rho_z(x, c, xp):
    """Radial distance from the axis and height, for 2-D (U cross-section) or 3-D points."""
    d = x.shape[-1]
    if d == 2:
        return xp.abs(x[..., 0] - c[0]), x[..., 1]
    dx, dy = x[..., 0] - c[0], x[..., 1] - c[1]
    return xp.sqrt(dx * dx + dy * dy), x[..., 2]


def _positive(name, value, field):
    if isinstance(value, (str, bool, np.bool_)):  # float("1") and float(True) would pass
        raise ValueError(f"{name}: {field} must be a positive number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {field} must be a positive number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: {field} must be a positive number, got {value!r}")
    return v


def _vector(name, value, field, positive=False):
    try:
        if np.asarray(value).dtype.kind not in "iuf":  # strings and booleans are not numbers
            raise TypeError
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {field} must be a list of numbers, got {value!r}") from None
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: {field} must be a non-empty list of finite numbers, got {value!r}")
    if positive and np.any(v <= 0):
        raise ValueError(f"{name}: {field} must be positive, got {v.tolist()}")
    return v


class Obstacle:
    """Base class: a solid region given by a signed distance function."""

    #: the ``"type"`` of the configuration entry
    kind = "obstacle"
    #: dimensions the type supports (None: any)
    dims = None
    #: fields of the configuration entry besides ``type`` and ``center`` (name -> default or None if required)
    fields: dict = {}

    center: np.ndarray

    @property
    def dim(self):
        return int(self.center.shape[0])

    def params(self):
        """The flat parameter vector read by :meth:`sdf_from_params`."""
        raise NotImplementedError

    @staticmethod
    def sdf_from_params(params, x, xp=jnp):
        """Signed distance of ``x`` (..., d) for parameters ``params``; ``xp`` is jnp or numpy."""
        raise NotImplementedError

    def sdf(self, x):
        """Signed distance to the surface, negative inside.

        Parameters
        ----------
        x : array (..., d)

        Returns
        -------
        jax array (...)
        """
        x = jnp.asarray(x)
        return self.sdf_from_params(jnp.asarray(self.params()), x, jnp)

    def sdf_numpy(self, x):
        """:meth:`sdf` computed in numpy, (..., d) -> (...)."""
        return self.sdf_from_params(self.params(), np.asarray(x, float), np)

    def contains(self, x):
        """Whether points ``x`` (..., d) are strictly inside, bool (...) (numpy)."""
        x = np.asarray(x, float)
        if x.shape[-1] != self.dim:
            raise ValueError(f"{self.kind}: points have dimension {x.shape[-1]}, obstacle has {self.dim}")
        return self.sdf_numpy(x) < 0.0

    def validate(self, dim):
        """Check the obstacle for a workspace of dimension ``dim``.

        Raises
        ------
        ValueError
            Naming the field: a ``center`` of the wrong length, a
            dimension this type does not support, or a non-positive size.
        """
        self._check_sizes()
        dim = int(dim)
        if self.dims is not None and dim not in self.dims:
            raise ValueError(f"{self.kind}: dimension {dim} not supported (only {'/'.join(map(str, self.dims))}-D)")
        if self.dim != dim:
            raise ValueError(f"{self.kind}: center has {self.dim} entries, expected {dim}")
        return self

    def _check_sizes(self):
        pass

    def to_dict(self):
        """The configuration entry (JSON-able)."""
        out = {"type": self.kind, "center": self.center.tolist()}
        for f in self.fields:
            v = getattr(self, f)
            out[f] = v.tolist() if isinstance(v, np.ndarray) else float(v)
        return out

    @classmethod
    def from_dict(cls, doc):
        """Build from a configuration entry; unknown or missing fields raise ValueError."""
        if not isinstance(doc, dict):
            raise ValueError(f"{cls.kind}: an obstacle must be a mapping, got {type(doc).__name__}")
        doc = dict(doc)
        kind = doc.pop("type", cls.kind)
        if kind != cls.kind:
            raise ValueError(f"{cls.kind}: entry has type {kind!r}")
        allowed = {"center", *cls.fields}
        unknown = sorted(set(doc) - allowed)
        if unknown:
            raise ValueError(f"{cls.kind}: unknown field(s) {unknown}; expected {sorted(allowed)}")
        args = {}
        for f in ["center", *cls.fields]:
            if f in doc:
                args[f] = doc[f]
            elif f == "center" or cls.fields[f] is None:
                raise ValueError(f"{cls.kind}: missing field '{f}'")
        return cls(**args)

    def __eq__(self, other):
        return type(self) is type(other) and np.array_equal(self.params(), other.params())

    def __hash__(self):
        return hash((self.kind, tuple(self.params().tolist())))

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items() if k != "type")
        return f"{type(self).__name__}({args})"


class Sphere(Obstacle):
    """A ball ``|x - center| < radius`` (a disc in 2-D).

    ``sdf(x) = |x - center| - radius``.
    """

    kind = "sphere"
    fields = {"radius": None}

    def __init__(self, center, radius):
        self.center = _vector(self.kind, center, "center")
        self.radius = _positive(self.kind, radius, "radius")

    def params(self):
        return np.concatenate([self.center, [self.radius]])

    @staticmethod
    def sdf_from_params(params, x, xp=jnp):
        d = x.shape[-1]
        diff = x - params[:d]
        return xp.sqrt(xp.sum(diff * diff, axis=-1)) - params[d]


class Box(Obstacle):
    """An axis-aligned box ``|x_i - center_i| < half_sizes_i`` for all i.

    ``sdf = |max(q, 0)| + min(max_i q_i, 0)`` with ``q = |x - center| - half_sizes``.
    """

    kind = "box"
    fields = {"half_sizes": None}

    def __init__(self, center, half_sizes):
        self.center = _vector(self.kind, center, "center")
        self.half_sizes = _vector(self.kind, half_sizes, "half_sizes", positive=True)
        self._check_sizes()

    def _check_sizes(self):
        if self.half_sizes.shape != self.center.shape:
            raise ValueError(f"box: half_sizes has {self.half_sizes.size} entries, center has {self.center.size}")

    def params(self):
        return np.concatenate([self.center, self.half_sizes])

    @staticmethod
    def sdf_from_params(params, x, xp=jnp):
        d = x.shape[-1]
        return _box_sdf(xp.abs(x - params[:d]) - params[d:2 * d], xp)


class Cylinder(Obstacle):
    """A solid cylinder, axis along z, ``center`` at the bottom centre (3-D).

    Spans ``rho < radius`` and ``center_z < z < center_z + height`` where
    ``rho`` is the distance from the axis.  In 2-D it is the disc
    ``|x - center| < radius`` (``height`` is ignored).
    """

    kind = "cylinder"
    dims = (2, 3)
    fields = {"radius": None, "height": None}

    def __init__(self, center, radius, height):
        self.center = _vector(self.kind, center, "center")
        self.radius = _positive(self.kind, radius, "radius")
        self.height = _positive(self.kind, height, "height")

    def params(self):
        return np.concatenate([self.center, [self.radius, self.height]])

    @staticmethod
    def sdf_from_params(params, x, xp=jnp):
        d = x.shape[-1]
        c, r, h = params[:d], params[d], params[d + 1]
        if d == 2:
            diff = x - c
            return xp.sqrt(xp.sum(diff * diff, axis=-1)) - r
        rho, z = _rho_z(x, c, xp)
        return _box2(rho - r, xp.abs(z - (c[2] + 0.5 * h)) - 0.5 * h, xp)


class Bucket(Obstacle):
    """An open-topped cylindrical container, ``center`` at the bottom centre.

    Solid parts: the wall ``radius <= rho <= radius + wall`` for
    ``center_z <= z <= center_z + height``, and the bottom plate
    ``rho <= radius + wall`` for ``center_z <= z <= center_z + bottom``.
    The cup inside is free.  In 2-D, the "U" cross-section (see the module
    docstring).
    """

    kind = "bucket"
    dims = (2, 3)
    fields = {"radius": None, "height": None, "wall": 0.01, "bottom": 0.01}

    def __init__(self, center, radius, height, wall=0.01, bottom=0.01):
        self.center = _vector(self.kind, center, "center")
        self.radius = _positive(self.kind, radius, "radius")
        self.height = _positive(self.kind, height, "height")
        self.wall = _positive(self.kind, wall, "wall")
        self.bottom = _positive(self.kind, bottom, "bottom")
        self._check_sizes()

    def _check_sizes(self):
        if self.bottom >= self.height:
            raise ValueError(f"bucket: bottom ({self.bottom}) must be smaller than height ({self.height})")

    def params(self):
        return np.concatenate([self.center, [self.radius, self.height, self.wall, self.bottom]])

    @property
    def inside_bottom(self):
        """Centre of the cup's floor (top of the bottom plate), (d,)."""
        p = self.center.copy()
        p[-1] += self.bottom
        return p

    @staticmethod
    def sdf_from_params(params, x, xp=jnp):
        d = x.shape[-1]
        c, r, h, wall, bottom = params[:d], params[d], params[d + 1], params[d + 2], params[d + 3]
        rho, z = _rho_z(x, c, xp)
        zc = c[d - 1]
        walls = _box2(xp.abs(rho - (r + 0.5 * wall)) - 0.5 * wall, xp.abs(z - (zc + 0.5 * h)) - 0.5 * h, xp)
        plate = _box2(rho - (r + wall), xp.abs(z - (zc + 0.5 * bottom)) - 0.5 * bottom, xp)
        return xp.minimum(walls, plate)


OBSTACLE_TYPES = {cls.kind: cls for cls in (Sphere, Box, Cylinder, Bucket)}


def obstacle_from_dict(doc):
    """An obstacle from its configuration entry ``{"type": ..., ...}``.

    An :class:`Obstacle` is returned as is.

    Raises
    ------
    ValueError
        Unknown ``type``, unknown or missing fields, bad values.
    """
    if isinstance(doc, Obstacle):
        return doc
    if not isinstance(doc, dict):
        raise ValueError(f"an obstacle must be a mapping with a 'type', got {type(doc).__name__}")
    kind = doc.get("type")
    if kind not in OBSTACLE_TYPES:
        raise ValueError(f"unknown obstacle type {kind!r}; expected one of {sorted(OBSTACLE_TYPES)}")
    return OBSTACLE_TYPES[kind].from_dict(doc)


def obstacles_from_config(entries, dim=None):
    """A tuple of obstacles from a list of entries (dicts or obstacles), validated for ``dim``.

    Errors are prefixed with the entry's index: ``"obstacle 2: sphere: ..."``.
    """
    out = []
    for i, e in enumerate(entries or ()):
        try:
            ob = obstacle_from_dict(e)
            if dim is not None:
                ob.validate(dim)
        except ValueError as exc:
            raise ValueError(f"obstacle {i}: {exc}") from None
        out.append(ob)
    return tuple(out)


def as_tool_spheres(spheres, d):
    """Validate a tool model: spheres rigidly attached to the tool point.

    A real end effector is not a point.  Its body is approximated by spheres
    ``j`` with centres ``x + o_j`` (world-frame offsets from the tool point
    ``x``; valid while the controller holds the tool orientation, as
    :mod:`dspolicy.robot` does) and radii ``r_j``.  The tool at ``x`` is free
    when every sphere is outside every obstacle: ``sdf(x + o_j) - r_j >= 0``
    (:func:`tool_sdf`).  That is the distance to the obstacle inflated by
    ``r_j`` and shifted by ``-o_j``, still 1-Lipschitz in ``x``, so the
    conservative segment test (:func:`make_collide_segment`) stays valid (docs/method.md, section 3.4).

    Parameters
    ----------
    spheres : array_like (J, d + 1) or None
        Rows ``[o_1, ..., o_d, r]``, ``r >= 0``.  None: the point itself,
        ``[[0, ..., 0, 0]]``.
    d : int

    Returns
    -------
    ndarray (J, d + 1)

    Raises
    ------
    ValueError
        For a wrong shape, non-finite entries or a negative radius.
    """
    if spheres is None:
        return np.zeros((1, d + 1))
    try:
        S = np.array(spheres, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"tool spheres must be rows [offset ({d} numbers), radius]") from None
    if S.ndim == 1 and S.size:
        S = S[None]
    if S.ndim != 2 or S.shape[0] < 1 or S.shape[1] != d + 1:
        raise ValueError(f"tool spheres must have shape (J, {d + 1}) (rows: {d} offsets and a radius), "
                         f"got {S.shape}")
    if not np.all(np.isfinite(S)):
        raise ValueError("tool spheres contain NaN or inf")
    if np.any(S[:, d] < 0):
        raise ValueError(f"tool sphere radii must be >= 0, got {S[:, d].tolist()}")
    return S


def tool_sdf(obstacles, spheres, x):
    """Clearance of the tool at ``x``: ``min_{obstacle, j} sdf(x + o_j) - r_j`` (numpy).

    Parameters
    ----------
    obstacles : sequence of Obstacle
    spheres : array (J, d + 1) or None
        See :func:`as_tool_spheres`.
    x : array (..., d)

    Returns
    -------
    ndarray (...)
        ``+inf`` without obstacles.
    """
    x = np.asarray(x, float)
    S = as_tool_spheres(spheres, x.shape[-1])
    out = np.full(x.shape[:-1], np.inf)
    for ob in obstacles:
        for row in S:
            out = np.minimum(out, ob.sdf_numpy(x + row[:-1]) - row[-1])
    return out


def check_free(obstacles, points, names=None, tool_spheres=None):
    """Refuse obstacles that contain any of the named points.

    Parameters
    ----------
    obstacles : sequence of Obstacle
    points : array (n, d)
        E.g. the goal and the start states.
    names : sequence of str or None
        One per point, e.g. ``["goal", "start 0", ...]``; default
        ``"point i"``.
    tool_spheres : array (J, d + 1) or None
        With a tool model (:func:`as_tool_spheres`), a point counts as
        contained when any tool sphere there overlaps the obstacle.

    Raises
    ------
    ValueError
        ``"obstacle 0 (sphere) contains the goal"`` for the first offending
        pair (and when an obstacle has the wrong dimension).
    """
    points = np.atleast_2d(np.asarray(points, float))
    n, d = points.shape
    names = [f"point {j}" for j in range(n)] if names is None else list(names)
    if len(names) != n:
        raise ValueError(f"{len(names)} names for {n} points")
    for i, ob in enumerate(obstacles):
        try:
            ob.validate(d)
        except ValueError as exc:
            raise ValueError(f"obstacle {i}: {exc}") from None
        inside = ob.contains(points) if tool_spheres is None else tool_sdf([ob], tool_spheres, points) < 0.0
        for j in np.flatnonzero(inside):
            raise ValueError(f"obstacle {i} ({ob.kind}) contains the {names[j]}")


# --- the collision tests of the rollout kernels -------------------------------------------

def pair_clearance(kind, params, x, xp=jnp):
    """Clearance of one (obstacle, tool sphere) pair, (..., d) -> (...): ``params = [obstacle params, o (d), r]``.

    ``sdf(x + o) - r``; ``xp`` is jnp (the rollout kernels) or numpy.
    """
    d = x.shape[-1]
    return OBSTACLE_TYPES[kind].sdf_from_params(params[: -(d + 1)], x + params[-(d + 1):-1], xp) - params[-1]


def make_collide(obs_kinds, obs_params):
    """``hit(x)`` (N, d) -> bool (N,): a tool sphere inside an obstacle."""

    def hit(x):
        out = jnp.zeros(x.shape[0], dtype=bool)
        for kind, params in zip(obs_kinds, obs_params):
            out = out | (pair_clearance(kind, params, x) < 0.0)
        return out

    return hit


def make_collide_segment(obs_kinds, obs_params):
    """``hit(x0, x1)`` (N, d) x 2 -> bool (N,): the Euler step x0 -> x1 may touch an obstacle.

    Checking only the sampled states lets a fast rollout jump over a thin
    wall (a 1 cm bucket wall at 1.4 m/s and dt = 0.01 s).  The test here is
    conservative and never misses a crossing: with the (exact, outside)
    distances ``r0 = sdf(x0)``, ``r1 = sdf(x1)``, the segment lies in the
    union of the two free balls when ``|x1 - x0| <= r0 + r1``; otherwise,
    or when ``x1`` is inside, the step counts as a collision.  That needs
    every signed distance to be 1-Lipschitz; so are the tool spheres'
    clearances ``sdf(x + o_j) - r_j`` (docs/method.md, section 3.4).
    """

    def hit(x0, x1):
        L = jnp.sqrt(jnp.sum((x1 - x0) ** 2, axis=1))
        out = jnp.zeros(x0.shape[0], dtype=bool)
        for kind, params in zip(obs_kinds, obs_params):
            r0, r1 = pair_clearance(kind, params, x0), pair_clearance(kind, params, x1)
            out = out | (r1 < 0.0) | (r0 + r1 < L)
        return out

    return hit
