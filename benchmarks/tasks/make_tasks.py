"""Generate the policy-improvement task suite: ``benchmarks/tasks/*.toml``, ``data/*.csv`` and ``README.md``.

Run it from anywhere (``python benchmarks/tasks/make_tasks.py``); it rewrites
every file it owns and nothing else.  It is deterministic and uses numpy only
(plus the package's own loader, :func:`dspolicy.data.load_demonstrations`, to
read the LASA shapes); it fits nothing.  ``check_tasks.py`` then fits each
task and checks that the imitated DS does not already solve it.

How points are placed (all on the *mean demonstration*: the sample-wise mean
of the demonstrations, after ``model.subsample``):

- a position on the path is its arc-length fraction ``s`` (0 = the mean start,
  1 = the goal);
- the *extent* ``E`` is the diagonal of the bounding box of the demonstrations
  and the goal (the task's workspace diagonal, which scales the 1 % success
  tolerances);
- a via-point lies at ``s``, moved by ``offset * E`` perpendicular to the path:
  in 2-D along the left normal (the tangent turned by +90 degrees, so a
  positive offset is to the left of the direction of motion); in 3-D along a
  named direction made perpendicular to the tangent;
- an obstacle is centred on the path at ``s``, with radius / half-sizes given
  as fractions of ``E``;
- the *turn* at ``s`` is the change of the path's heading over ``s +- 0.04``
  (2-D): a corner is a point of large turn.

Every obstacle is checked to clear the starts (the demos' first samples and
any random-start box), the goal and the via-points by at least
``MARGIN * E``.  The choice of ``s`` and the offsets was made once, by
rolling out the fitted (unimproved) DS of each shape: a via-point must be
missed (error above the 1 % tolerance) but by at most about 5 % of ``E``, and
an obstacle must be hit from some (here: all) of the starts.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
DATA = HERE / "data"
#: ``model.source`` is resolved against the current directory: the suite is run from the repository root
SOURCE_PREFIX = "benchmarks/tasks/data/"
#: the fit settings of every task (LASA: 1000 samples a demo, 3-D data: 400; both halved)
N_COMPONENTS, OBJECTIVE, SUBSAMPLE = 5, "mse", 2
#: obstacles clear the starts, the goal and the via-points by this fraction of the extent
MARGIN = 0.02
#: the arc-length window (fraction of the path, each side) over which the turn is measured
TURN_WINDOW = 0.04
#: a turn of this many degrees or more is a corner
CORNER = 45.0


# --- 3-D demonstrations (metres, seconds) -------------------------------------------------------

N_SAMPLES, DT = 400, 0.01  # 4 s a demonstration
#: per-demonstration variations (a, b), each in [-1, 1]: five demonstrations
VARIATIONS = [(-1.0, 0.5), (-0.5, -1.0), (0.0, 0.0), (0.5, 1.0), (1.0, -0.5)]


#: the recording starts this far (a fraction of its duration) into a minimum-jerk motion: the arm is already
#: moving.  Demonstrations that start at rest teach the DS a near-zero field around the starts, and from
#: random starts there it crawls or drifts away for seconds before it turns to the goal.
PHASE_START = 0.25


def _phase():
    """The path parameter u(t) in [0, 1]: the last 75 % of a minimum-jerk profile (moving at the start, at rest
    at the goal)."""
    tau = PHASE_START + (1.0 - PHASE_START) * np.linspace(0.0, 1.0, N_SAMPLES)
    mj = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    return (mj - mj[0]) / (1.0 - mj[0])


def helix_demos():
    """A conical spiral descending onto the goal: 1.25 turns, radius 13 cm -> 0, height 28 cm -> 0."""
    g, u = np.array([0.45, 0.0, 0.12]), _phase()
    demos = []
    for a, b in VARIATIONS:
        r0, h0, th0 = 0.13 * (1 + 0.08 * a), 0.28 * (1 + 0.06 * b), np.pi / 2 + 0.2 * b
        th = th0 + 2 * np.pi * 1.25 * u
        demos.append(g + np.c_[r0 * (1 - u) * np.cos(th), r0 * (1 - u) * np.sin(th), h0 * (1 - u)])
    return g, demos


def lift_demos():
    """Pick and place over a ridge: 44 cm along y, lifted by an arc 20 cm high, set down at the goal."""
    g, u = np.array([0.40, 0.22, 0.10]), _phase()
    demos = []
    for a, b in VARIATIONS:
        x0 = np.array([0.40 + 0.02 * a, -0.22 + 0.015 * b, 0.10 + 0.01 * b])
        p = x0 + (g - x0) * u[:, None]
        p[:, 2] += 0.20 * (1 + 0.07 * b) * np.sin(np.pi * u)
        p[:, 0] += 0.01 * a * np.sin(np.pi * u)
        demos.append(p)
    return g, demos


def scurve_demos():
    """An S-curve in the horizontal plane (+-8 cm about the straight line), descending 15 cm."""
    g, u = np.array([0.40, 0.20, 0.15]), _phase()
    demos = []
    for a, b in VARIATIONS:
        x0 = np.array([0.55 + 0.015 * b, -0.25 + 0.02 * a, 0.30 + 0.015 * a])
        axis = g - x0
        lateral = np.array([-axis[1], axis[0], 0.0]) / np.hypot(axis[0], axis[1])
        demos.append(x0 + axis * u[:, None] + 0.08 * (1 + 0.08 * b) * np.sin(2 * np.pi * u)[:, None] * lateral)
    return g, demos


DATASETS_3D = {"helix": helix_demos, "lift": lift_demos, "scurve": scurve_demos}


def write_csv(path, demos, comment):
    """The long CSV format of docs/data_format.md, velocities by second-order finite differences."""
    t = np.arange(N_SAMPLES) * DT
    lines = [f"# {c}" for c in comment] + ["demo,t,x1,x2,x3,dx1,dx2,dx3"]
    for i, p in enumerate(demos):
        v = np.gradient(p, t, axis=0)
        for k in range(N_SAMPLES):
            lines.append(f"{i},{t[k]:.2f}," + ",".join(_num(x, 6) for x in (*p[k], *v[k])))
    path.write_text("\n".join(lines) + "\n")


# --- the mean demonstration and points on it ----------------------------------------------------

class MeanPath:
    """The mean demonstration of ``positions`` (n_demos, T, d) and the goal, parametrised by arc length."""

    def __init__(self, positions, goal):
        self.demos = np.asarray(positions, float)
        self.goal = np.asarray(goal, float)
        self.d = self.demos.shape[-1]
        self.path = self.demos.mean(axis=0)
        seg = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        self.length = np.r_[0.0, np.cumsum(seg)]
        self.length /= self.length[-1]
        pts = np.vstack([self.demos.reshape(-1, self.d), self.goal[None]])
        self.low, self.high = pts.min(axis=0), pts.max(axis=0)
        self.extent = float(np.linalg.norm(self.high - self.low))
        self.starts = self.demos[:, 0]

    def point(self, s):
        return np.array([np.interp(s, self.length, self.path[:, j]) for j in range(self.d)])

    def tangent(self, s, h=0.01):
        t = self.point(min(s + h, 1.0)) - self.point(max(s - h, 0.0))
        return t / np.linalg.norm(t)

    def turn(self, s):
        """Degrees the heading turns over ``s +- TURN_WINDOW`` (2-D; the angle between the tangents in 3-D)."""
        a, b = self.tangent(max(s - TURN_WINDOW, 0.01)), self.tangent(min(s + TURN_WINDOW, 0.99))
        if self.d == 2:
            return float(np.degrees(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b)))
        return float(np.degrees(np.arccos(np.clip(a @ b, -1, 1))))

    def offset_point(self, s, offset, direction=None):
        """The point at ``s`` moved by ``offset * extent`` perpendicular to the path."""
        t = self.tangent(s)
        if self.d == 2:
            n = np.array([-t[1], t[0]])
        else:
            n = np.asarray(direction, float)
            n = n - (n @ t) * t
            n /= np.linalg.norm(n)
        return self.point(s) + offset * self.extent * n


# --- obstacles (numpy signed distances, as dspolicy.improve.obstacles) ---------------------------

def sdf(ob, x):
    x = np.atleast_2d(x)
    c = np.asarray(ob["center"])
    if ob["type"] == "sphere":
        return np.linalg.norm(x - c, axis=-1) - ob["radius"]
    q = np.abs(x - c) - np.asarray(ob["half_sizes"])
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)


def box_clearance(ob, low, high):
    """Distance from an obstacle to the box [low, high] (0 if they overlap)."""
    low, high = np.asarray(low), np.asarray(high)
    c = np.asarray(ob["center"])
    if ob["type"] == "sphere":
        return max(float(np.linalg.norm(c - np.clip(c, low, high))) - ob["radius"], 0.0)
    gap = np.abs(c - 0.5 * (low + high)) - np.asarray(ob["half_sizes"]) - 0.5 * (high - low)
    return float(np.linalg.norm(np.maximum(gap, 0)))


# --- the tasks ------------------------------------------------------------------------------------

# Each task: the data, what it asks, and where its points are (``at`` = arc-length fraction ``s``).
#   via: (s, offset) in 2-D, (s, offset, direction) in 3-D
#   sphere / box: (s, radius) / (s, half-size), fractions of the extent; a box may give one per axis
#   random: n random starts (seed 0) in the demos' starts' bounding box, padded by ``pad`` * extent and
#           clipped to the demonstrated region
TASKS = [
    # 1. via-points on LASA shapes
    dict(name="via-angle", data="lasa:Angle", via=[(0.45, -0.05)],
         asks="pass a via-point just inside the apex of the angle"),
    dict(name="via-lshape", data="lasa:LShape", via=[(0.60, -0.02)],
         asks="pass a via-point just outside the corner of the L"),
    dict(name="via-wshape", data="lasa:WShape", via=[(0.50, -0.02)],
         asks="pass a via-point just below (inside) the middle peak of the W"),
    dict(name="via-zshape", data="lasa:Zshape", via=[(0.32, -0.02), (0.83, 0.04)],
         asks="two via-points: inside the upper-right corner of the Z, and beside its bottom stroke"),
    dict(name="via-rshape", data="lasa:RShape", via=[(0.13, -0.02), (0.70, 0.02)],
         asks="two via-points: inside the first corner of the R, and beside its final stroke"),
    # 2. obstacles on the path of LASA shapes
    dict(name="disc-spoon", data="lasa:Spoon", sphere=[(0.50, 0.06)],
         asks="avoid a disc on the slope down into the spoon's bowl"),
    dict(name="disc-saeghe", data="lasa:Saeghe", sphere=[(0.34, 0.06)],
         asks="avoid a disc on the Saeghe shape's first stroke, just before its loop"),
    dict(name="box-zshape", data="lasa:Zshape", box=[(0.42, 0.05)],
         asks="avoid a square on the diagonal stroke of the Z"),
    dict(name="box-jshape", data="lasa:JShape", box=[(0.34, 0.06)],
         asks="avoid a square on the descending stroke of the J"),
    dict(name="obstacles-sshape", data="lasa:Sshape", sphere=[(0.22, 0.05)], box=[(0.90, 0.06)],
         asks="avoid two obstacles: a disc on the upper bend of the S and a square on its last stroke"),
    # 4. combinations (2-D)
    dict(name="via-box-rshape", data="lasa:RShape", via=[(0.13, -0.02)], box=[(0.60, 0.05)],
         asks="pass a via-point inside the first corner of the R and avoid a square on its final stroke"),
    dict(name="via-disc-wshape", data="lasa:WShape", via=[(0.50, -0.02)], sphere=[(0.82, 0.05)],
         asks="pass a via-point just below the middle peak of the W and avoid a disc in its last valley"),
    dict(name="random-disc-worm", data="lasa:Worm", sphere=[(0.46, 0.05)], random=(5, 0.02),
         asks="avoid a disc on the hump of the worm, from the demos' starts and 5 random starts"),
    # 3. 3-D demonstrations (metres)
    dict(name="via-helix3d", data="helix", via=[(0.70, 0.03, "radial")],
         asks="pass a via-point just outside the descending spiral, two thirds of a turn down"),
    dict(name="ball-scurve3d", data="scurve", sphere=[(0.50, 0.06)],
         asks="avoid a ball at the inflection of the S-curve"),
    dict(name="box-lift3d", data="lift", box=[(0.30, 0.05)],
         asks="avoid a box on the rising part of the pick-and-place arc"),
    dict(name="random-ball-helix3d", data="helix", sphere=[(0.30, 0.05)], random=(5, 0.0),
         asks="avoid a ball a quarter of a turn down the spiral, from the demos' starts and 5 random starts"),
]


def _num(v, decimals):
    v = round(float(v), decimals)
    return repr(0.0 if v == 0 else v)


def _vec(v, decimals):
    return "[" + ", ".join(_num(x, decimals) for x in v) + "]"


def _direction(mp, s, name):
    """A named perpendicular direction in 3-D: ``radial`` (away from the vertical axis through the goal) or ``up``."""
    if name == "up":
        return np.array([0.0, 0.0, 1.0])
    if name == "radial":
        r = mp.point(s) - mp.goal
        r[2] = 0.0
        return r
    raise ValueError(f"unknown direction {name!r}")


def load(data):
    """(positions (n, T, d) after the subsample, goal, label, decimals) of a task's data."""
    if data.startswith("lasa:"):
        from dspolicy.data import load_demonstrations

        demos = load_demonstrations(data)
        return np.asarray(demos.positions)[:, ::SUBSAMPLE], np.asarray(demos.goal), data, 3
    goal, demos = DATASETS_3D[data]()
    return np.asarray(demos)[:, ::SUBSAMPLE], goal, SOURCE_PREFIX + f"{data}.csv", 5


def build(spec):
    """The TOML text of one task and its README row."""
    P, goal, source, dec = load(spec["data"])
    mp = MeanPath(P, goal)
    E = mp.extent
    unit = "mm" if spec["data"].startswith("lasa:") else "m"
    notes, how = [], []
    via = []
    for v in spec.get("via", []):
        s, off = v[0], v[1]
        p = mp.offset_point(s, off, None if mp.d == 2 else _direction(mp, s, v[2]))
        via.append(p)
        turn = mp.turn(s)
        if mp.d == 3:
            side = {"radial": "outward from the vertical axis through the goal",
                    "up": "upward"}[v[2]] if off > 0 else {"radial": "inward, towards the vertical axis through the goal",
                                                        "up": "downward"}[v[2]]
            notes.append(f"via-point at s = {s:.2f} (turn {turn:.0f} deg), moved {100 * abs(off):.0f} % of E {side}, "
                         f"perpendicular to the path")
            how.append(f"via s={s:.2f}, {100 * abs(off):.0f}% {'outward' if off > 0 else 'inward'}"
                       if v[2] == "radial" else f"via s={s:.2f}, {100 * abs(off):.0f}% {'up' if off > 0 else 'down'}")
        else:
            side = "left" if off > 0 else "right"
            corner = ""
            if abs(turn) >= CORNER:  # the inside of a corner is the side the path turns to
                corner = "inside" if (off > 0) == (turn > 0) else "outside"
            notes.append(f"via-point at s = {s:.2f} (turn {turn:+.0f} deg), {100 * abs(off):.0f} % of E to the {side} "
                         f"of the path" + (f" ({corner} the corner)" if corner else ""))
            how.append(f"via s={s:.2f} (turn {turn:+.0f}&deg;), {100 * abs(off):.0f}% {side}"
                       + (f" ({corner})" if corner else ""))
    obstacles = []
    for kind in ("sphere", "box"):
        for s, size in spec.get(kind, []):
            c = mp.point(s)
            size = np.broadcast_to(np.asarray(size, float), (mp.d,)) if kind == "box" else float(size)
            ob = ({"type": "sphere", "center": c, "radius": size * E} if kind == "sphere"
                  else {"type": "box", "center": c, "half_sizes": size * E})
            obstacles.append(ob)
            what = ("disc" if mp.d == 2 else "ball") if kind == "sphere" else "box"
            sz = (f"radius {100 * size:.0f} % of E" if kind == "sphere"
                  else "half-sizes " + "/".join(f"{100 * h:.0f}" for h in size) + " % of E")
            notes.append(f"{what} centred on the path at s = {s:.2f}, {sz}")
            how.append(f"{what} s={s:.2f}, {'r' if kind == 'sphere' else 'half'} "
                       + "/".join(f"{100 * h:.0f}" for h in np.atleast_1d(size)) + "%")
    starts = '"demos"'
    box = None
    if "random" in spec:
        n, pad = spec["random"]
        low = np.maximum(mp.starts.min(axis=0) - pad * E, mp.low)
        high = np.minimum(mp.starts.max(axis=0) + pad * E, mp.high)
        box = (low, high)
        starts = f'["demos", {{random = {n}, low = {_vec(low, dec)}, high = {_vec(high, dec)}, seed = 0}}]'
        padded = f" padded by {100 * pad:.0f} % of E" if pad else ""
        notes.append(f"{n} random starts (seed 0) in the demos' starts' bounding box{padded}, clipped to the "
                     f"demonstrated region")
        how.append(f"+{n} random starts in the demo starts' box" + (f" +{100 * pad:.0f}%" if pad else ""))
    # the margins: every start, the goal, every via-point and the random box clear every obstacle
    clearance = {}
    for i, ob in enumerate(obstacles):
        free = {"the starts": sdf(ob, mp.starts).min(), "the goal": sdf(ob, goal).min()}
        if via:
            free["the via-points"] = sdf(ob, np.array(via)).min()
        if box is not None:
            free["the random-start box"] = box_clearance(ob, *box)
        for what, gap in free.items():
            if gap < MARGIN * E:
                raise SystemExit(f"{spec['name']}: obstacle {i} clears {what} by {gap / E:.1%} of the extent, "
                                 f"less than {MARGIN:.0%}")
            clearance[what] = min(clearance.get(what, np.inf), gap / E)
    if obstacles:
        notes.append("the obstacles clear " + ", ".join(f"{w} by {100 * g:.1f} %" for w, g in clearance.items())
                     + " of E")
    lines = [f"# {spec['name']}: {spec['asks']}.",
             "# Generated by benchmarks/tasks/make_tasks.py (do not edit); run from the repository root.",
             f"# Data: {spec['data']}; extent E (workspace diagonal) = {E:.4g} {unit}; s = arc-length fraction",
             "# of the mean demonstration (0 = start, 1 = goal)."]
    lines += [f"# - {n}" for n in notes]
    lines += ["", "[model]", f'source = "{source}"', f"n_components = {N_COMPONENTS}", f'objective = "{OBJECTIVE}"',
              f"subsample = {SUBSAMPLE}", "", "[task]", f"starts = {starts}"]
    if via:
        lines.append("via_points = [" + ", ".join(_vec(p, dec) for p in via) + "]")
    if obstacles:
        entries = []
        for ob in obstacles:
            size = (f"radius = {_num(ob['radius'], dec)}" if ob["type"] == "sphere"
                    else f"half_sizes = {_vec(ob['half_sizes'], dec)}")
            entries.append(f'{{type = "{ob["type"]}", center = {_vec(ob["center"], dec)}, {size}}}')
        lines.append("obstacles = [" + ", ".join(entries) + "]")
    row = (f"| `{spec['name']}` | {spec['data'] if spec['data'].startswith('lasa:') else 'data/' + spec['data'] + '.csv'}"
           f" | {spec['asks']} | {'; '.join(how)} |")
    return "\n".join(lines) + "\n", row


README = """\
# Policy-improvement task suite

{n} task configs for `dspolicy improve` (and the Python API): via-points and
obstacles on LASA shapes (2-D, millimetres) and on three 3-D demonstration
sets of robot-arm scale (metres). Each config holds only a `[model]` section
(`n_components = 5`, `objective = "mse"`, `subsample = 2`) and a `[task]`
section (`starts`, `via_points`, `obstacles`): the time step, the horizon,
the costs, the optimizer and the success tolerances are the defaults.

Run a task from the repository root (the 3-D tasks' `model.source` is a
path relative to it):

```
dspolicy improve benchmarks/tasks/via-angle.toml --out runs/via-angle
```

## The tasks

*s* is the arc-length fraction of the mean demonstration (0 = its start,
1 = the goal); sizes and offsets are fractions of the extent *E*, the
diagonal of the bounding box of the demonstrations (the workspace diagonal
that scales the 1 % success tolerances). 2-D via-points are moved
perpendicular to the mean path, to the left or right of the direction of
motion; the angle in brackets is how much the path turns over *s* +- 0.04
(a corner: 45 degrees or more); the inside of a corner is the side the path
turns to. 3-D via-points are moved along a named direction made
perpendicular to the path ("outward": away from the vertical axis through
the goal). Obstacles are centred on the mean path; boxes are axis-aligned.
Random starts (`starts = ["demos", {{random = 5, low, high, seed = 0}}]`)
are drawn in the bounding box of the demonstrations' starts, clipped to the
demonstrated region. Every start (and the whole random-start box), the goal
and every via-point clears every obstacle by at least 2 % of *E* (checked
by `make_tasks.py`).

| task | data | asks | points |
|------|------|------|--------|
{rows}

The positions (*s*, offsets, sizes) were chosen by rolling out the fitted,
unimproved DS of each data set (`check_tasks.py`): a via-point must be
missed by more than the 1 % tolerance but by no more than about 5 % of *E*
(from the worst start), and an obstacle must be hit from the demonstrations'
starts. Each TOML file's header comment says the same in full.

## The 3-D data

`data/*.csv` (the CSV format of `docs/data_format.md`, with velocities by
finite differences): five demonstrations each, {n_samples} samples at
dt = {dt} s (4 s), all ending exactly at the goal, at rest. The timing along
the path is the last 75 % of a minimum-jerk motion: the arm is already
moving (0.15-0.25 m/s) when the recording starts, peaks at about 0.33 m/s
and comes to rest at the goal. (Demonstrations that start at rest teach the
DS a near-zero field around the starts, where it then crawls, or drifts
away for seconds, from random starts.)

- `helix.csv`: a conical spiral descending onto the goal (0.45, 0, 0.12) m:
  1.25 turns, radius 13 cm to 0, 28 cm of descent (extent 0.41 m);
- `lift.csv`: pick and place over a ridge: 44 cm along y with an arc 20 cm
  high, set down at (0.40, 0.22, 0.10) m (extent 0.51 m);
- `scurve.csv`: an S-curve in the horizontal plane (+-8 cm about the
  straight line) descending 15 cm onto (0.40, 0.20, 0.15) m (extent 0.52 m).

The demonstrations differ in their start (a few cm), radius, height or
amplitude (up to 8 %).

## Regenerate and check

```
.venv/bin/python benchmarks/tasks/make_tasks.py    # rewrites *.toml, data/*.csv and this README
.venv/bin/python benchmarks/tasks/check_tasks.py   # fits each task and rolls out the unimproved DS
```

`make_tasks.py` is deterministic (numpy only; it reads the LASA shapes with
`dspolicy.data.load_demonstrations` and fits nothing). `check_tasks.py`
prints, per task, the collisions per start (`X` = collided), the via-point
errors (worst start) against the via tolerance, and the goal errors, with
and without the task's obstacles; `check_tasks.py NAME ...` checks some of
them.
"""


def main():
    DATA.mkdir(parents=True, exist_ok=True)
    for name, fn in DATASETS_3D.items():
        goal, demos = fn()
        write_csv(DATA / f"{name}.csv", demos,
                  [f"{name}: {fn.__doc__.strip()}", "units: m, m/s, s; generated by benchmarks/tasks/make_tasks.py",
                   f"goal {goal.tolist()}"])
    rows = []
    for spec in TASKS:
        text, row = build(spec)
        (HERE / f"{spec['name']}.toml").write_text(text)
        rows.append(row)
        print(f"{spec['name']:20s} " + "; ".join(ln[4:] for ln in text.splitlines() if ln.startswith("# - ")))
    stale = sorted(p.name for p in HERE.glob("*.toml") if p.stem not in {s["name"] for s in TASKS})
    if stale:
        print(f"note: not part of the suite (left alone): {', '.join(stale)}", file=sys.stderr)
    (HERE / "README.md").write_text(README.format(n=len(TASKS), rows="\n".join(rows), n_samples=N_SAMPLES, dt=DT))
    print(f"wrote {len(TASKS)} tasks and {len(DATASETS_3D)} data files under {HERE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
