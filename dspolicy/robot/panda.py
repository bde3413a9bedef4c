"""A simulated Franka Emika Panda in MuJoCo, tracking Cartesian targets.

The arm model is the Panda that ``gymnasium-robotics`` ships (the
``kitchen_franka`` assets); it is located inside the installed package at
run time, loaded with :class:`mujoco.MjSpec`, corrected (mesh paths, joint
damping, joint-6 range, finger joints removed, torque motors added) and
attached into a scene built here: floor, table, and the bucket of the
obstacle task.  See ``docs/robot.md``.

Scene layout (metres, world frame)::

    table top        z = 0, the plane the robot base stands on
    robot base       (0, 0, 0) by default; ``PandaSim(base=...)`` moves it
    bucket           :data:`dspolicy.scenes.BUCKET`: base centre (0.5, 0, 0), inner
                     radius 0.15, height 0.15, walls and bottom 0.01
    floor            z = -TABLE_HEIGHT

so the coordinates of the obstacle task's :class:`dspolicy.improve.obstacles.Bucket`
are world coordinates here (one definition, :data:`dspolicy.scenes.BUCKET`).
"""

from __future__ import annotations

import importlib.util
import os
import time

import mujoco
import numpy as np

from ..learn import load_model
from ..learn.field import limit_speed
from ..scenes import BUCKET as _BUCKET
from ..scenes import PANDA_STEP
from .controller import QDOT_MAX, TAU_MAX, ContactCounter, ImpedanceController, apply_tool_force

DT = PANDA_STEP
TABLE_HEIGHT = 0.75
BUCKET_CENTER = tuple(_BUCKET["center"])
BUCKET_RADIUS = _BUCKET["radius"]
BUCKET_HEIGHT = _BUCKET["height"]
BUCKET_WALL = _BUCKET["wall"]
BUCKET_BOTTOM = _BUCKET["bottom"]
BUCKET_SEGMENTS = 24

#: Where the Panda lives inside the gymnasium-robotics package.
GYM_PANDA_DIR = ("envs", "assets", "kitchen_franka", "franka_assets")
#: The gymnasium Panda's joint 6 and 7 zeros differ from the real arm's:
#: q_real = q_model + JOINT_OFFSET (the ready pose [0, -pi/4, 0, -3pi/4, 0,
#: pi/2, pi/4] of the real arm is [0, -pi/4, 0, -3pi/4, 0, 0, 0] here).
JOINT_OFFSET = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.57, np.pi / 4])
#: Real Panda joint limits (rad), Franka datasheet.
Q_MIN_REAL = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX_REAL = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: Ready pose in model coordinates: tool pointing down, fingertips at about
#: (0.307, 0, 0.437) from the base (the ``end_effector`` site at z = 0.487).
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, 0.0, 0.0])
#: Tool pointing down (tool z = -world z), tool x = world x.
R_DOWN = np.diag([1.0, -1.0, -1.0])
SHOULDER = np.array([0.0, 0.0, 0.333])
ARM_PREFIX = "panda/"
#: The tool point (``tool="fingertip"``, the default): the centre of the tips
#: of the closed fingers, on the hand's axis this far (m) from the link-7
#: frame; the lowest point of the finger collision capsules (measured).  The
#: package's ``end_effector`` site (``tool="end_effector"``) is at 0.21 m,
#: about 5 cm above the fingertips, inside the fingers.
FINGERTIP_Z = 0.2597
TOOLS = {"fingertip": "fingertip", "end_effector": "end_effector"}


def panda_asset_dir():
    """The directory of the Panda model inside the installed ``gymnasium-robotics``.

    Found without importing the package (its import pulls in gymnasium).  Raises
    :class:`ModuleNotFoundError` (an :class:`ImportError`) when it is not installed.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("dspolicy.robot needs the 'gymnasium-robotics' package, which the robot extra "
                                  "installs: pip install 'dspolicy[robot]'", name="gymnasium_robotics")
    path = os.path.join(spec.submodule_search_locations[0], *GYM_PANDA_DIR)
    if not os.path.isfile(os.path.join(path, "chain.xml")):
        raise ImportError(f"no Panda model found in gymnasium-robotics at {path}")
    return path


def load_panda_spec(*, damping=0.1, frictionloss=0.1, armature=0.1):
    """The gymnasium-robotics Panda as an :class:`mujoco.MjSpec`, corrected.

    * mesh files pointed at ``franka_assets/meshes`` (the package's own
      ``meshdir`` is relative to the kitchen scene, not to the arm);
    * joint damping (100 / 10 N m s/rad in the package, a position-servo
      setting) replaced by ``damping``; ``frictionloss`` and ``armature``
      (reflected rotor inertia) set on the 7 arm joints;
    * joint 6 range set to the real arm's, shifted to the model's zero;
    * the two finger joints removed (fingers rigid, closed);
    * no actuators (the package's position servos live in a separate file
      that is not included); :func:`build_spec` adds torque motors.
    """
    d = panda_asset_dir()
    xml = (f'<mujoco model="panda"><include file="{d}/assets.xml"/>'
           f'<worldbody><include file="{d}/chain.xml"/></worldbody></mujoco>')
    spec = mujoco.MjSpec.from_string(xml)
    for mesh in spec.meshes:
        mesh.file = os.path.join(d, "meshes", os.path.relpath(mesh.file, d))
    q_lo, q_hi = Q_MIN_REAL - JOINT_OFFSET, Q_MAX_REAL - JOINT_OFFSET
    arm = 0
    for joint in list(spec.joints):
        if "finger" in joint.name:
            spec.delete(joint)
            continue
        joint.damping = [damping, 0.0, 0.0] if np.ndim(joint.damping) else damping
        joint.frictionloss = frictionloss
        joint.armature = armature
        if arm == 5:
            joint.range = [q_lo[5], q_hi[5]]
        arm += 1
    ee = next(site for site in spec.sites if site.name == "end_effector")
    ee.parent.add_site(name="fingertip", pos=[0.0, 0.0, FINGERTIP_Z], quat=list(ee.quat), size=[0.005, 0, 0],
                       rgba=[0.1, 0.8, 0.1, 1.0], group=3)
    spec.option.timestep = DT
    spec.nuser_actuator = -1
    return spec


def _add_bucket(spec, center=BUCKET_CENTER):
    body = spec.worldbody.add_body(name="bucket", pos=[float(v) for v in center])
    rgba = [0.8, 0.45, 0.2, 1.0]
    r_out = BUCKET_RADIUS + BUCKET_WALL
    body.add_geom(name="bucket_bottom", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                  size=[r_out, BUCKET_BOTTOM / 2, 0], pos=[0, 0, BUCKET_BOTTOM / 2], rgba=rgba)
    half_w = r_out * np.tan(np.pi / BUCKET_SEGMENTS)
    r_c = BUCKET_RADIUS + BUCKET_WALL / 2
    for i in range(BUCKET_SEGMENTS):
        a = 2 * np.pi * i / BUCKET_SEGMENTS
        body.add_geom(name=f"bucket_wall{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[BUCKET_WALL / 2, half_w, BUCKET_HEIGHT / 2],
                      pos=[r_c * np.cos(a), r_c * np.sin(a), BUCKET_HEIGHT / 2],
                      quat=[np.cos(a / 2), 0, 0, np.sin(a / 2)], rgba=rgba)


def _in_arm(geom):
    body = geom.parent
    while body is not None and body.name != "world":
        if body.name.startswith(ARM_PREFIX):
            return True
        body = body.parent
    return False


def _as_base(base):
    b = np.zeros(3) if base is None else np.asarray(base, dtype=float)
    if b.shape != (3,) or not np.all(np.isfinite(b)):
        raise ValueError(f"base must be a finite 3-vector, got {base!r}")
    if abs(b[2]) > 1e-12:
        raise ValueError("the robot base stands on the table: base[2] must be 0")
    return b


def build_spec(scene="bucket", base=None, bucket_center=None, **joint_kw):
    """Our scene with the Panda attached at ``base`` (default the origin); ``scene`` is ``"bucket"`` or ``"empty"``.

    ``bucket_center`` (3,) moves the bucket (default :data:`BUCKET_CENTER`,
    on the table: ``z = 0``).

    The table is extended behind the robot when the base is moved beyond its
    back edge (x = -0.3).
    """
    if scene not in ("bucket", "empty"):
        raise ValueError(f"scene must be 'bucket' or 'empty', got {scene!r}")
    base = _as_base(base)
    spec = mujoco.MjSpec()
    spec.modelname = f"panda_{scene}"
    spec.option.timestep = DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    wb = spec.worldbody
    wb.add_light(pos=[0.5, -0.5, 2.5], dir=[0, 0.3, -1], diffuse=[0.7, 0.7, 0.7])
    wb.add_light(pos=[-0.5, 0.8, 2.0], dir=[0.4, -0.4, -1], diffuse=[0.4, 0.4, 0.4])
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1],
                pos=[0, 0, -TABLE_HEIGHT], rgba=[0.25, 0.3, 0.35, 1])
    x_lo = min(-0.3, base[0] - 0.2)
    y_half = max(0.6, abs(base[1]) + 0.2)
    wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[(1.0 - x_lo) / 2, y_half, 0.02],
                pos=[(1.0 + x_lo) / 2, 0, -0.02], rgba=[0.55, 0.5, 0.45, 1])
    for sx in (x_lo + 0.05, 0.95):
        for sy in (-(y_half - 0.05), y_half - 0.05):
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, (TABLE_HEIGHT - 0.04) / 2],
                        pos=[sx, sy, -0.04 - (TABLE_HEIGHT - 0.04) / 2], rgba=[0.4, 0.35, 0.3, 1])
    if scene == "bucket":
        c = np.array(BUCKET_CENTER if bucket_center is None else bucket_center, dtype=float).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"bucket_center must be 3 finite numbers, got {bucket_center!r}")
        if abs(c[2]) > 1e-12:
            raise ValueError("the bucket stands on the table: bucket_center[2] must be 0")
        _add_bucket(spec, c)
    panda = load_panda_spec(**joint_kw)
    frame = wb.add_frame(pos=base.tolist())
    spec.attach(panda, frame=frame, prefix=ARM_PREFIX)
    # contact filter: robot geoms (contype 2, conaffinity 0) touch the scene
    # (contype 1, conaffinity 1|2) but not each other (no self-collision)
    for geom in spec.geoms:
        if geom.name.startswith(ARM_PREFIX) or _in_arm(geom):
            if geom.contype or geom.conaffinity:
                geom.contype, geom.conaffinity = 2, 0
        else:
            geom.contype, geom.conaffinity = 1, 3
    for i, joint in enumerate(j for j in spec.joints if j.name.startswith(ARM_PREFIX)):
        spec.add_actuator(name=f"motor{i + 1}", target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gear=[1, 0, 0, 0, 0, 0], ctrllimited=True,
                          ctrlrange=[-TAU_MAX[i], TAU_MAX[i]])
    return spec


def _as_schedule(value, t, shape, name):
    """A per-step array of ``shape[1:]`` from a constant, an array or a function of time."""
    n = len(t)
    if callable(value):
        out = np.array([np.asarray(value(ti), dtype=float) for ti in t], dtype=float)
    else:
        out = np.asarray(value, dtype=float)
        if out.shape == shape[1:]:
            out = np.broadcast_to(out, shape)
    out = np.ascontiguousarray(np.broadcast_to(out, shape) if out.shape == shape else out)
    if out.shape != shape:
        raise ValueError(f"{name}: expected a constant of shape {shape[1:]}, an array of shape {shape} "
                         f"or a function of time, got shape {out.shape} (for {n} steps)")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} contains NaN or inf")
    return out


class PandaSim:
    """Panda under 1 kHz Cartesian impedance control, in a scene with a bucket.

    Parameters
    ----------
    scene : {"bucket", "empty"}
    damping, frictionloss, armature : float
        Per arm joint: viscous damping (N m s/rad), dry friction (N m),
        reflected rotor inertia (kg m^2).  ``frictionloss=0`` for exact
        stiffness checks.
    k_rot, k_null, zeta : float
        Controller settings, see :class:`ImpedanceController`.
    base : array (3,), optional
        Position of the robot base (``panda0_link0``) in world (= task)
        coordinates, on the table (``base[2] == 0``); default the origin.
        The scene (table, bucket) does not move with the base, so
        task coordinates stay world coordinates.
    bucket_center : array (3,), optional
        Another place for the bucket on the table (``z = 0``), e.g. for a new
        goal (:func:`dspolicy.learn.with_goal`).
    tool : {"fingertip", "end_effector"}
        The controlled tool point: ``"fingertip"`` (default), the centre of
        the tips of the closed fingers, the point that goes into the bucket;
        ``"end_effector"``, the package's site 5 cm higher, between the fingers.
    """

    def __init__(self, scene="bucket", *, damping=0.1, frictionloss=0.1, armature=0.1,
                 k_rot=60.0, k_null=10.0, zeta=1.0, base=None, tool="fingertip", bucket_center=None):
        if tool not in TOOLS:
            raise ValueError(f"tool must be one of {sorted(TOOLS)}, got {tool!r}")
        self.scene = scene
        self.base = _as_base(base)
        self.tool = tool
        self.spec = build_spec(scene, base=self.base, bucket_center=bucket_center, damping=damping,
                               frictionloss=frictionloss, armature=armature)
        self.model = m = self.spec.compile()
        self.data = mujoco.MjData(m)
        self.dt = m.opt.timestep
        self.site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, ARM_PREFIX + TOOLS[tool])
        self.tool_body = int(m.site_bodyid[self.site])
        joints = [j for j in range(m.njnt) if m.joint(j).name.startswith(ARM_PREFIX)]
        self.qadr = np.array([m.jnt_qposadr[j] for j in joints])
        self.dof = np.array([m.jnt_dofadr[j] for j in joints])
        self.q_min = m.jnt_range[joints, 0].copy()
        self.q_max = m.jnt_range[joints, 1].copy()
        robot_bodies = {b for b in range(m.nbody) if m.body(b).name.startswith(ARM_PREFIX)}
        robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in robot_bodies]
        bucket_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith("bucket")]
        self.contact_counter = ContactCounter(m, robot_geoms, bucket_geoms)
        #: robot geoms against every scene geom (bucket, table, floor): what stops a run with ``stop_on_contact``
        self.scene_counter = ContactCounter(m, robot_geoms, sorted(set(range(m.ngeom)) - set(robot_geoms)))
        self.controller = ImpedanceController(m, self.data, self.site, self.dof, self.qadr,
                                              k_rot=k_rot, k_null=k_null, zeta=zeta)
        self.reset(q=Q_HOME)

    # -- state ---------------------------------------------------------------
    @property
    def tool_position(self):
        return self.data.site_xpos[self.site].copy()

    @property
    def q(self):
        return self.data.qpos[self.qadr].copy()

    def reset(self, x0=None, q=None):
        """Reset to rest at posture ``q``, or at the IK posture that puts the tool at ``x0``.

        The tool points down.  Raises ``ValueError`` if ``x0`` is out of reach.
        Returns the joint posture.
        """
        if x0 is not None:
            q = self.ik(x0)
        q = Q_HOME if q is None else np.asarray(q, dtype=float)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qadr] = q
        self.controller.reset(R_d=R_DOWN, q0=q)
        return q.copy()

    def ik(self, x, q_init=None, *, tol=1e-4, max_iter=300, damping=1e-2):
        """Joint posture putting the tool at ``x`` pointing down (damped least squares).

        Raises ``ValueError`` when ``x`` is not reachable within the joint limits.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise ValueError(f"position must be a finite 3-vector, got {x!r}")
        if np.linalg.norm(x - self.base - SHOULDER) > 0.95 or x[2] < 0.02:
            raise ValueError(f"position {x.tolist()} is outside the Panda's reach "
                             "(too far from the shoulder or below the table)")
        m = self.model
        d = mujoco.MjData(m)
        jac = np.zeros((6, m.nv))
        err = np.zeros(6)
        seeds = [Q_HOME if q_init is None else np.asarray(q_init, dtype=float),
                 np.array([0.0, 0.3, 0.0, -1.8, 0.0, 0.6, 0.0])]
        for seed in seeds:
            q = seed.copy()
            for _ in range(max_iter):
                d.qpos[self.qadr] = q
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                R = d.site_xmat[self.site].reshape(3, 3)
                err[:3] = x - d.site_xpos[self.site]
                err[3:] = 0.5 * np.cross(R, R_DOWN, axis=0).sum(axis=1)
                if np.linalg.norm(err[:3]) < tol and np.linalg.norm(err[3:]) < 10 * tol:
                    if self.reachable(q):
                        return q
                    break
                mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self.site)
                J = jac[:, self.dof]
                dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), err)
                # pull toward the home posture in the nullspace
                dq += 0.05 * (np.eye(7) - np.linalg.pinv(J) @ J) @ (Q_HOME - q)
                q = np.clip(q + np.clip(dq, -0.2, 0.2), self.q_min, self.q_max)
        raise ValueError(f"position {x.tolist()} is outside the Panda's reach with the tool pointing down")

    def reachable(self, q):
        return bool(np.all(q >= self.q_min - 1e-9) and np.all(q <= self.q_max + 1e-9))

    # -- running ---------------------------------------------------------------
    def run(self, x_d, k_p=300.0, force=None, *, duration=None, xdot_d=None, f_ff=None,
            record_every=50, qdot_max=QDOT_MAX, stop_on_contact=False, stop_on_torque=False):
        """Track a Cartesian target at 1 kHz from the current state.

        Parameters
        ----------
        x_d : array (T, 3) (one target per 1 ms step), or function ``t -> (3,)``
            (then ``duration`` in seconds is required).
        k_p : float, array (T,), or function ``t -> float``; or per axis (world x, y, z):
            array (3,), array (T, 3), or function ``t -> (3,)``
            Translational stiffness K_P (N/m), a scalar or a diagonal matrix,
            may change at every step.  (An array of shape (3,) for a run of
            exactly 3 steps is read as one scalar per step.)
        force : None, array (3,), array (T, 3), or function ``t -> (3,)``
            External force (N, world frame) on the tool point.
        xdot_d : array (T, 3), optional
            Target velocity; by default finite differences of ``x_d``.
        f_ff : array (3,) or (T, 3), optional
            Feed-forward force of the controller.
        record_every : int
            Joint postures are kept every this many steps (for rendering).
        stop_on_contact, stop_on_torque : bool
            Stop at the first step with a robot-scene contact (any scene geom), or whose
            torque command exceeds the Panda's limits (before MuJoCo clamps it).

        Returns
        -------
        dict with ``t`` (T,), ``x`` (T, 3) tool trajectory, ``x_d`` (T, 3),
        ``command`` (T, 3) the controller's translational force ``K_P (x_d - x) + K_D (xdot_d - xdot) + F_ff`` (N),
        ``contacts`` (total robot-bucket contact pairs summed over steps),
        ``contact_steps`` (steps with at least one), ``contacts_per_step`` (T,),
        ``contact_bodies`` (robot body name -> contact pairs: which link,
        ``panda0_link7`` = wrist and hand, ``panda0_*finger`` = fingers),
        ``goal_error`` (final |x - x_d[-1]|), ``tracking_error_rms``,
        ``real_time_factor`` (simulated / wall time), ``stable`` (bool),
        ``joint_speed_peak`` (7,) (max |qdot| per joint, rad/s) and
        ``joint_speed_ratio`` (its max over joints of peak / limit),
        ``unstable_reason`` and ``unstable_step`` (None when stable; a torque stop is unstable),
        ``stop_step`` and ``stop_reason`` (``"contact"``, or the unstable reason; None if it ran to the end),
        ``qpos_frames`` (F, nq) and ``frame_dt``.  After an instability the
        arrays stop at the last finite step.
        """
        m, d, ctrl, dt = self.model, self.data, self.controller, self.dt
        if callable(x_d):
            if duration is None:
                raise ValueError("duration is required when x_d is a function")
            n = int(round(duration / dt))
            t = np.arange(n) * dt
            x_d = _as_schedule(x_d, t, (n, 3), "x_d")
        else:
            x_d = np.asarray(x_d, dtype=float)
            if x_d.ndim != 2 or x_d.shape[1] != 3 or len(x_d) < 1:
                raise ValueError(f"x_d must have shape (T, 3), got {x_d.shape}")
            n = len(x_d)
            t = np.arange(n) * dt
            x_d = _as_schedule(x_d, t, (n, 3), "x_d")
        if xdot_d is None:
            xdot_d = np.zeros_like(x_d)
            if n > 1:
                xdot_d[:-1] = np.diff(x_d, axis=0) / dt
                xdot_d[-1] = xdot_d[-2]
        else:
            xdot_d = _as_schedule(xdot_d, t, (n, 3), "xdot_d")
        kp_shape = np.shape(k_p(t[0]) if callable(k_p) else k_p)
        per_axis = kp_shape in ((3,), (n, 3)) and not (kp_shape == (3,) and n == 3 and not callable(k_p))
        k = _as_schedule(k_p, t, (n, 3) if per_axis else (n,), "k_p")
        if np.any(k < 0):
            raise ValueError("k_p must be >= 0")
        f_ext = None if force is None else _as_schedule(force, t, (n, 3), "force")
        ff = None if f_ff is None else _as_schedule(f_ff, t, (n, 3), "f_ff")
        record_every = max(1, int(record_every))

        x = np.zeros((n, 3))
        cmd = np.zeros((n, 3))
        F = ctrl.F
        contacts = np.zeros(n, dtype=int)
        frames = []
        qvel = d.qvel
        sl = self.controller.sl
        qdot_max = np.asarray(qdot_max, dtype=float)
        reason, bad, touched = None, None, None
        scene = self.scene_counter if stop_on_contact else None
        d.xfrc_applied[:] = 0.0
        badqacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        warn0 = badqacc.number
        count = self.contact_counter
        by_body = {}
        qd_peak = np.zeros(len(qdot_max) if qdot_max.ndim else 7)
        compute = ctrl.compute
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        t0 = time.perf_counter()
        for i in range(n):
            step1(m, d)
            if i % record_every == 0:
                frames.append(d.qpos.copy())
            tau = compute(x_d[i], xdot_d[i], k[i], None if ff is None else ff[i])
            cmd[i] = F[:3]
            if stop_on_torque and not (np.abs(tau) <= TAU_MAX).all():
                j = int(np.argmax(np.abs(tau) / TAU_MAX))
                x[i], bad, reason = ctrl.x, i, f"joint {j + 1} torque {abs(tau[j]):.1f} N m beyond the limit {TAU_MAX[j]:g}"
                break
            if f_ext is not None:
                apply_tool_force(m, d, self.tool_body, self.site, f_ext[i])
            x[i] = ctrl.x
            if d.ncon:
                contacts[i] = c = count(d)
                if c:
                    for g in count.robot_geoms_in_contact(d):
                        b = m.geom_bodyid[g]
                        by_body[b] = by_body.get(b, 0) + 1
                if scene is not None and scene(d):
                    touched = i
                    break
            step2(m, d)
            # one comparison catches NaN (compares False) and overspeed
            qd_abs = np.abs(qvel[sl])
            np.maximum(qd_peak, qd_abs, out=qd_peak)
            if not (qd_abs <= qdot_max).all() or badqacc.number != warn0:
                v = qvel[sl]
                bad = i
                if not np.isfinite(v).all() or badqacc.number != warn0:
                    reason = "non-finite state (NaN/inf or bad acceleration)"
                else:
                    j = int(np.argmax(np.abs(v) / qdot_max))
                    reason = f"joint {j + 1} speed {abs(v[j]):.2f} rad/s beyond the limit {qdot_max[j]:.2f}"
                break
        wall = time.perf_counter() - t0
        d.xfrc_applied[:] = 0.0
        stop = bad if bad is not None else touched
        n_done = n if stop is None else stop + 1
        x, xd_done, contacts, cmd = x[:n_done], x_d[:n_done], contacts[:n_done], cmd[:n_done]
        err = np.linalg.norm(x - xd_done, axis=1)
        return {
            "t": t[:n_done],
            "x": x,
            "x_d": xd_done,
            "k_p": k[:n_done],
            "command": cmd,
            "contacts": int(contacts.sum()),
            "contact_steps": int(np.count_nonzero(contacts)),
            "contacts_per_step": contacts,
            "contact_bodies": {m.body(b).name[len(ARM_PREFIX):]: v for b, v in sorted(by_body.items())},
            "goal_error": float(np.linalg.norm(x[-1] - x_d[-1])),
            "tracking_error_rms": float(np.sqrt(np.mean(err**2))),
            "real_time_factor": float(n_done * dt / max(wall, 1e-12)),
            "stable": bad is None,
            "joint_speed_peak": qd_peak.copy(),
            "joint_speed_ratio": float(np.max(qd_peak / qdot_max)) if np.all(np.isfinite(qd_peak)) else float("inf"),
            "unstable_reason": reason,
            "unstable_step": bad,
            "stop_step": stop,
            "stop_reason": reason if bad is not None else ("contact" if touched is not None else None),
            "qpos_frames": np.array(frames),
            "frame_dt": record_every * dt,
        }


def start_ramp(model, x0, *, dt=DT, time_scale=1.0, max_acceleration=None, n_max=None):
    """The first steps of the target under a speed cap that grows at ``max_acceleration`` (m/s^2).

    Euler steps ``x <- x + dt v``, ``v = limit_speed(s f(x), a_max (t + dt))``
    (:func:`dspolicy.learn.field.limit_speed`, docs/method.md, section 2.8),
    while the cap is below the field's speed ``|s f(x)|``; the rest follows
    the field itself.  The target then starts from rest and its speed grows
    by at most ``a_max dt`` a step.  ``max_acceleration`` None: no steps.

    Returns
    -------
    xs : ndarray (m, 3), vs : ndarray (m, 3), x : ndarray (3,)
        The ramp's points and velocities (``m <= n_max`` steps) and the
        point where the field takes over.
    """
    x = np.asarray(x0, dtype=float).reshape(1, -1)
    xs, vs = [], []
    n_max = int(1e9) if n_max is None else int(n_max)
    field = model.runtime() if max_acceleration is not None else None  # f(x) for one state, without JAX dispatch
    while max_acceleration is not None and len(xs) < n_max:
        v = time_scale * field(x[0])[None]
        cap = max_acceleration * (len(xs) + 1) * dt
        if cap >= np.linalg.norm(v):
            break
        xs.append(x[0])
        vs.append(limit_speed(v, cap)[0])
        x = x + dt * vs[-1]
    return np.reshape(xs, (-1, x.shape[1])), np.reshape(vs, (-1, x.shape[1])), x[0]


def run_ds(sim, model, x0=None, *, duration=5.0, k_p=300.0, force=None, offset=None, time_scale=1.0,
           max_acceleration=None, **run_kw):
    """Execute a dspolicy DS on the simulated arm.

    ``model`` is a fitted 3-D DS or the path of a saved one
    (:func:`dspolicy.learn.load_model`).  The target ``x_d`` is integrated
    with the DS, ``x_d <- x_d + dt s f(x_d)`` (Euler, dt = 1 ms, the model's
    compiled ``simulate`` with step ``s dt``; the same numbers as calling
    ``predict`` on the current ``x_d`` at each step), and tracked with
    :meth:`PandaSim.run` (``xdot_d = s f(x_d)``).  ``time_scale`` ``s`` in
    (0, 1] slows the reproduction down by ``1/s`` without changing its path
    (the same points, visited ``1/s`` times later; the DS's speeds scaled by
    ``s``), to keep the joint speeds within the Panda's limits; give a
    ``duration`` about ``1/s`` times longer.  ``max_acceleration`` (m/s^2,
    or None) starts the target from rest under a speed cap that grows at
    that rate (:func:`start_ramp`; docs/method.md, section 2.8); the model's
    own ``max_speed`` caps it throughout.  ``offset`` (3,) maps DS
    coordinates to world coordinates (added).  The arm is reset at ``x0``
    (DS coordinates; default the current tool position).  Raises
    ``ValueError`` for a model that is not 3-D, a ``time_scale`` outside
    (0, 1] or a start out of reach, before anything runs.
    """
    s = float(time_scale)
    if not (0.0 < s <= 1.0):
        raise ValueError(f"time_scale must be in (0, 1], got {time_scale!r}")
    if max_acceleration is not None and not (np.isfinite(max_acceleration) and max_acceleration > 0):
        raise ValueError(f"max_acceleration must be a positive number (m/s^2) or None, got {max_acceleration!r}")
    if isinstance(model, (str, os.PathLike)):
        model = load_model(model)
    n_dims = getattr(model, "n_dims_", None)
    if n_dims != 3:
        raise ValueError(f"the robot needs a 3-D model (n_dims_ == 3), got n_dims_ = {n_dims}")
    off = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
    if x0 is None:
        x0 = sim.tool_position - off
    x0 = np.asarray(x0, dtype=float)
    sim.reset(x0=x0 + off)
    n = int(round(duration / sim.dt))
    ramp_x, ramp_v, x1 = start_ramp(model, x0, dt=sim.dt, time_scale=s, max_acceleration=max_acceleration,
                                    n_max=n - 1)
    # n - 1 steps whatever the ramp's length, cut after: the compiled simulate is reused from start to start
    xs = model.simulate(x1, dt=s * sim.dt, n_steps=n - 1, method="euler")[0][: n - len(ramp_x)]
    xdot = np.concatenate([ramp_v, s * model.predict(xs)])
    res = sim.run(np.concatenate([ramp_x, xs]) + off, k_p=k_p, force=force, xdot_d=xdot, **run_kw)
    res["time_scale"] = s
    res["max_acceleration"], res["ramp_steps"] = max_acceleration, len(ramp_x)
    res["attractor"] = np.asarray(model.attractor_, dtype=float) + off
    res["goal_error"] = float(np.linalg.norm(res["x"][-1] - res["attractor"]))
    return res
