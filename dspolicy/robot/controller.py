"""1 kHz Cartesian impedance controller for the simulated Panda.

In the style of mjctrl's ``opspace.py``: compact, every array preallocated,
one call per physics step::

    tau = J_p^T (K_P (x_d - x) + K_D (xdot_d - xdot) + F_ff)
        + J_r^T (K_R e_R - D_R omega)                  # keep the tool pointing down
        + N (K_N (q_0 - q) - D_N qdot)                 # nullspace posture
        + qfrc_bias                                     # gravity + Coriolis

with ``N = I - J^T J^{+T}`` (``J^+ = J^T (J J^T)^{-1}``, the 6-D Jacobian of the
tool site), so the posture term never produces a wrench at the tool and the
steady-state deviation under an external tool force ``F`` is exactly
``-F / K_P``.  ``K_P`` may change at every step; the translational damping is
``K_D = 2 zeta sqrt(K_P m)`` with ``m`` the tool's effective mass estimated
at :meth:`reset`.  Torques are clipped to the Panda's limits.

Also here: :func:`apply_tool_force` (an external force at the tool point
through ``data.xfrc_applied``) and :class:`ContactCounter` (robot-vs-bucket
contact pairs).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

#: Panda torque limits (N m), joints 1..7 (Franka datasheet).
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Panda joint speed limits (rad/s), joints 1..7 (Franka datasheet).
QDOT_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


def _as_slice(idx):
    """A slice for contiguous indices (cheaper than fancy indexing), else the array."""
    if len(idx) and np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _full_inertia(model, data, out):
    """Dense mass matrix; MuJoCo 3 takes ``data.qM``, MuJoCo 4 takes ``data``."""
    if hasattr(data, "qM"):
        mujoco.mj_fullM(model, out, data.qM)
    else:
        mujoco.mj_fullM(model, data, out)
    return out


class ImpedanceController:
    """Cartesian impedance with orientation hold and nullspace posture.

    Parameters
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    site_id : int
        The tool site.
    dof : array of int
        The 7 arm dof addresses (also the actuator order).
    k_rot, zeta, zeta_rot : float
        Rotational stiffness (N m / rad) and damping ratios.
    k_null : float
        Nullspace posture stiffness (N m / rad), damping ``2 sqrt(k_null)``.
    """

    def __init__(self, model, data, site_id, dof, qadr=None, *, k_rot=60.0, zeta=1.0, zeta_rot=1.0, k_null=10.0):
        self.m, self.d, self.site = model, data, int(site_id)
        self.dof = np.asarray(dof, dtype=int)
        self.qadr = self.dof if qadr is None else np.asarray(qadr, dtype=int)
        self.sl, self.qsl = _as_slice(self.dof), _as_slice(self.qadr)
        self._quat, self._quat_conj, self._quat_err = np.zeros(4), np.zeros(4), np.zeros(4)
        self.quat_d = np.array([1.0, 0, 0, 0])
        self._rot_err = np.zeros(3)
        self._A = np.zeros((6, 6))
        self._y = np.zeros(6)
        nv, n = model.nv, len(self.dof)
        self.k_rot, self.zeta, self.k_null = float(k_rot), float(zeta), float(k_null)
        self.d_null = 2.0 * np.sqrt(self.k_null)
        self.zeta_rot = float(zeta_rot)
        self.jac = np.zeros((6, nv))
        self.J = np.zeros((6, n))
        self._JT = self.J.T
        self.F = np.zeros(6)
        self.tau = np.zeros(n)
        self.eye = np.eye(n)
        self.R_d = np.eye(3)
        self.q0 = np.zeros(n)
        self.mass = 1.0
        self.inertia_rot = 0.05
        self.d_rot = 1.0
        self.x = np.zeros(3)
        self.xdot = np.zeros(3)

    def reset(self, R_d=None, q0=None):
        """Take the current tool orientation (or ``R_d``) and posture (or ``q0``) as targets.

        Also estimates the effective tool mass and rotational inertia from
        the operational-space inertia ``(J M^-1 J^T)^-1`` at this posture.
        """
        m, d = self.m, self.d
        mujoco.mj_forward(m, d)
        self.R_d[:] = d.site_xmat[self.site].reshape(3, 3) if R_d is None else R_d
        self.q0[:] = d.qpos[self.qadr] if q0 is None else q0
        mujoco.mju_mat2Quat(self.quat_d, np.ascontiguousarray(self.R_d).ravel())
        mujoco.mj_jacSite(m, d, self.jac[:3], self.jac[3:], self.site)
        M = np.zeros((m.nv, m.nv))
        _full_inertia(m, d, M)
        Ja = self.jac[:, self.dof]
        Ma = M[np.ix_(self.dof, self.dof)]
        lam = np.linalg.inv(Ja @ np.linalg.solve(Ma, Ja.T))
        self.mass = float(np.trace(lam[:3, :3]) / 3.0)
        self.inertia_rot = float(np.trace(lam[3:, 3:]) / 3.0)
        self.d_rot = 2.0 * self.zeta_rot * np.sqrt(self.k_rot * self.inertia_rot)

    def compute(self, x_d, xdot_d, k_p, f_ff=None):
        """Torques for this step (``k_p``: a scalar or a (3,) diagonal, N/m), written to ``data.ctrl`` (MuJoCo clamps them
        to the actuators' ``ctrlrange``, the Panda's torque limits); returns them."""
        m, d, J, F, s = self.m, self.d, self.J, self.F, self.sl
        mujoco.mj_jacSite(m, d, self.jac[:3], self.jac[3:], self.site)
        J[:] = self.jac[:, s]
        qd = d.qvel[s]
        v = J @ qd
        x = self.x
        x[:] = d.site_xpos[self.site]
        self.xdot[:] = v[:3]
        if np.ndim(k_p):  # diagonal stiffness (world axes), damping per axis
            k_d = 2.0 * self.zeta * np.sqrt(k_p * self.mass)
        else:
            k_d = 2.0 * self.zeta * math.sqrt(k_p * self.mass)
        F[:3] = k_p * (x_d - x) + k_d * (xdot_d - v[:3])
        if f_ff is not None:
            F[:3] += f_ff
        # orientation error: the rotation vector of q_d q^-1 (as mjctrl opspace.py)
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self.site])
        mujoco.mju_negQuat(self._quat_conj, self._quat)
        mujoco.mju_mulQuat(self._quat_err, self.quat_d, self._quat_conj)
        mujoco.mju_quat2Vel(self._rot_err, self._quat_err, self.k_rot)
        F[3:] = self._rot_err - self.d_rot * v[3:]
        # nullspace posture t0 projected with N = I - J^T (J J^T)^-1 J:
        # tau = J^T (F - (J J^T)^-1 J t0) + t0 + bias
        t0 = self.k_null * (self.q0 - d.qpos[self.qsl]) - self.d_null * qd
        A = self._A
        np.matmul(J, J.T, out=A)
        mujoco.mju_cholFactor(A, 1e-9)
        mujoco.mju_cholSolve(self._y, A, J @ t0)
        F -= self._y
        tau = self.tau
        np.matmul(self._JT, F, out=tau)
        tau += t0
        tau += d.qfrc_bias[s]
        F += self._y
        d.ctrl[:] = tau
        return tau


def apply_tool_force(model, data, body_id, site_id, force):
    """Apply ``force`` (N, world frame) at the tool point via ``data.xfrc_applied``.

    ``xfrc_applied`` acts at the body's centre of mass, so the torque
    ``(p_tool - p_com) x F`` is added to make it a pure force at the tool.
    """
    xfrc = data.xfrc_applied[body_id]
    if force is None:
        xfrc[:] = 0.0
        return
    fx, fy, fz = float(force[0]), float(force[1]), float(force[2])
    p, c = data.site_xpos[site_id], data.xipos[body_id]
    rx, ry, rz = float(p[0] - c[0]), float(p[1] - c[1]), float(p[2] - c[2])
    # (p_tool - p_com) x F, written out: np.cross costs ~20 us a call, more than the physics step
    xfrc[0], xfrc[1], xfrc[2] = fx, fy, fz
    xfrc[3], xfrc[4], xfrc[5] = ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx


class ContactCounter:
    """Counts contact pairs between robot geoms and bucket geoms.

    Uses boolean lookup tables over geom ids, so a step without contacts
    costs one integer comparison.
    """

    def __init__(self, model, robot_geoms, bucket_geoms):
        self.robot = np.zeros(model.ngeom, dtype=bool)
        self.bucket = np.zeros(model.ngeom, dtype=bool)
        self.robot[list(robot_geoms)] = True
        self.bucket[list(bucket_geoms)] = True
        self.enabled = bool(self.bucket.any())

    def __call__(self, data):
        if not self.enabled or data.ncon == 0:
            return 0
        g = data.contact.geom[: data.ncon]
        g1, g2 = g[:, 0], g[:, 1]
        return int(np.count_nonzero((self.robot[g1] & self.bucket[g2]) | (self.bucket[g1] & self.robot[g2])))

    def robot_geoms_in_contact(self, data):
        """Robot geom ids of the current robot-bucket contact pairs (one per pair)."""
        if not self.enabled or data.ncon == 0:
            return []
        g = data.contact.geom[: data.ncon]
        g1, g2 = g[:, 0], g[:, 1]
        a = self.robot[g1] & self.bucket[g2]
        b = self.bucket[g1] & self.robot[g2]
        return [int(x) for x in g1[a]] + [int(x) for x in g2[b]]
