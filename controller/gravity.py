"""Gravity compensation torques and their identification (dissertation section 1.5.2).

The gravity torque is linear in each link's mass m_k and first moment m_k c_k (c_k its centre of
mass in link k's frame): tau_g(q) = Y(q) pi, with pi = [m_1, m_1 c_1, ..., m_7, m_7 c_7] (28).
Y(q) is the static part of Pinocchio's joint-torque regressor (v = a = 0) of the model built
from the exported URDF (``controller.urdf``): no hand-written dynamics. The dissertation says its
gravity model was fit experimentally; ``identify`` does that by least squares from static poses
(joint angles and the torques that hold them). Not every one of the 28 parameters is
identifiable from gravity torques (link 1's first moment along axis 1, for instance, never
produces torque); ``identify`` returns the minimum-norm solution, which predicts the same
torques as any other least-squares solution, and reports the rank.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller import jit, validate
from controller.errors import InputError
from controller.model import GRAVITY_MPS2, N_JOINTS, Arm, random_configurations
from controller.urdf import urdf_text

N_PARAMS = 4 * N_JOINTS
_PARAM_COLUMNS = np.array([10 * k + c for k in range(N_JOINTS) for c in range(4)])


@jit.kernel
def gravity_torque(links, axes_world, params, gravity, out) -> None:
    """tau_g (7,) = Y(q) pi from the link poses (7, 4, 4) and world axes (7, 3) of
    ``controller.frames``: the joint torques that hold the arm against gravity ``gravity`` (3,).

    Link k's first moment about joint j's point o_j is m_k (o_k - o_j) + R_k h_k, with h_k = m_k c_k
    its first moment in its own frame (the parameters, per link [m, h_x, h_y, h_z]); gravity's torque
    on joint j is w_j . sum_{k >= j} (m_k (o_k - o_j) + R_k h_k) x g, and the holding torque its
    negative. Pinocchio's regressor (``GravityModel.regressor``) is the oracle (tests, to 1e-10)."""
    n = links.shape[0]
    gx, gy, gz = gravity[0], gravity[1], gravity[2]
    for j in range(n):
        ox, oy, oz = links[j, 0, 3], links[j, 1, 3], links[j, 2, 3]
        sx = sy = sz = 0.0
        for k in range(j, n):
            m, hx, hy, hz = params[4 * k], params[4 * k + 1], params[4 * k + 2], params[4 * k + 3]
            lk = links[k]
            sx += m * (lk[0, 3] - ox) + lk[0, 0] * hx + lk[0, 1] * hy + lk[0, 2] * hz
            sy += m * (lk[1, 3] - oy) + lk[1, 0] * hx + lk[1, 1] * hy + lk[1, 2] * hz
            sz += m * (lk[2, 3] - oz) + lk[2, 0] * hx + lk[2, 1] * hy + lk[2, 2] * hz
        tx, ty, tz = sy * gz - sz * gy, sz * gx - sx * gz, sx * gy - sy * gx
        out[j] = -(axes_world[j, 0] * tx + axes_world[j, 1] * ty + axes_world[j, 2] * tz)


def pinocchio_model(a: Arm) -> pin.Model:
    """The Pinocchio model of arm ``a``, built from its URDF, gravity -9.81 m/s^2 along z."""
    m = pin.buildModelFromXML(urdf_text(a))
    m.gravity.linear = np.array([0.0, 0.0, -GRAVITY_MPS2])
    return m


def table_parameters(a: Arm) -> np.ndarray:
    """pi (28,) from table A.3: per link [m, m c_x, m c_y, m c_z], c in the link frame."""
    com_local = a.link_com0_m - a.axis_points_m
    return np.column_stack([a.link_mass_kg, a.link_mass_kg[:, None] * com_local]).ravel()


class GravityModel:
    """tau_g(q) = Y(q) pi for one arm; ``params`` defaults to table A.3."""

    def __init__(self, a: Arm, params=None):
        self.arm = a
        self.model = pinocchio_model(a)
        self.data = self.model.createData()
        self.params = np.array(table_parameters(a) if params is None else validate.vector(params, "params", N_PARAMS))
        self.params.flags.writeable = False  # fixed for the model's life: a new fit is a new model
        self._zero = np.zeros(N_JOINTS)
        self._params_full = np.zeros(self.model.nv * 10)  # params over all of Pinocchio's regressor columns
        self._params_full[_PARAM_COLUMNS] = self.params
        self._frames = None  # a FrameSet, made on first use
        self._g = np.array([0.0, 0.0, -GRAVITY_MPS2])

    def regressor(self, q) -> np.ndarray:
        """Y(q), 7 x 28: joint torque per unit of each parameter, at rest."""
        q = validate.vector(q, "q", N_JOINTS)
        full = pin.computeJointTorqueRegressor(self.model, self.data, q, self._zero, self._zero)
        return full[:, _PARAM_COLUMNS]

    def torque(self, q) -> np.ndarray:
        """Joint torques (N m) that hold the arm still against gravity at ``q`` (the compiled
        ``gravity_torque``; ``torque_pinocchio`` is its oracle)."""
        q = validate.vector(q, "q", N_JOINTS)
        if self._frames is None:
            from controller.frames import FrameSet

            self._frames = FrameSet(self.arm)
        self._frames.update(q)
        out = np.empty(N_JOINTS)
        gravity_torque(self._frames.links, self._frames.axes, self.params, self._g, out)
        return out

    def torque_pinocchio(self, q) -> np.ndarray:
        """The same from Pinocchio's joint-torque regressor: Y(q) pi (the oracle)."""
        q = validate.vector(q, "q", N_JOINTS)
        y = pin.computeJointTorqueRegressor(self.model, self.data, q, self._zero, self._zero)
        return y @ self._params_full  # Y(q) pi, without selecting Y's columns first


@dataclass(frozen=True)
class GravityFit:
    params: np.ndarray  # (28,)
    rank: int  # identifiable combinations
    residual_rms_nm: np.ndarray  # (7,) per joint, on the fitting poses
    n_poses: int


def identify(a: Arm, q_poses, torque_poses_nm, noise_std_nm=None) -> GravityFit:
    """Least-squares fit of pi from N static poses: ``q_poses`` (N, 7) rad, ``torque_poses_nm``
    (N, 7) holding torques. Needs N >= 5 poses that excite every joint.

    ``noise_std_nm`` (7,): the standard deviation of each joint's torque measurement. Rows are
    weighted by its inverse (weighted least squares): without it the large torques of the
    shoulder joints drown the wrist's, whose parameters they also contain.
    """
    q_poses = np.asarray(q_poses, dtype=float)
    tau = np.asarray(torque_poses_nm, dtype=float)
    if q_poses.ndim != 2 or q_poses.shape[1] != N_JOINTS or q_poses.shape[0] < 5:
        raise InputError("q_poses", f"has shape {q_poses.shape}", "(N, 7) with N >= 5 poses")
    if tau.shape != q_poses.shape:
        raise InputError("torque_poses_nm", f"has shape {tau.shape}", f"the shape of q_poses, {q_poses.shape}")
    if not (np.all(np.isfinite(q_poses)) and np.all(np.isfinite(tau))):
        raise InputError("q_poses / torque_poses_nm", "contain NaN or infinity", "finite numbers")
    weight = np.ones(N_JOINTS) if noise_std_nm is None else 1.0 / validate.vector(noise_std_nm, "noise_std_nm", N_JOINTS)
    if np.any(weight <= 0):
        raise InputError("noise_std_nm", "has a value <= 0", "7 positive standard deviations (N m)")
    g = GravityModel(a)
    y = np.vstack([g.regressor(q) * weight[:, None] for q in q_poses])
    params, _, rank, _ = np.linalg.lstsq(y, (tau * weight).ravel(), rcond=None)
    y = y / np.tile(weight, len(q_poses))[:, None]
    resid = (y @ params - tau.ravel()).reshape(tau.shape)
    return GravityFit(params=params, rank=int(rank), residual_rms_nm=np.sqrt(np.mean(resid ** 2, axis=0)),
                      n_poses=len(q_poses))


@jit.warms
def _warm() -> None:
    from controller.model import arm

    GravityModel(arm("right")).torque(np.zeros(N_JOINTS))


def fit_document(fits: dict, how: str) -> dict:
    """The gravity fit file's contents: ``fits`` side -> ``GravityFit``; ``how`` says where it came
    from (the device, the procedure)."""
    return {"kind": "exo-ul7 gravity fit", "how": how,
            "arms": {side: {"params": [float(x) for x in f.params], "rank": f.rank, "n_poses": f.n_poses,
                            "residual_rms_nm": [float(x) for x in f.residual_rms_nm]} for side, f in fits.items()}}


def params_from_document(doc, where: str = "gravity fit") -> dict:
    """side -> pi (28,) from a ``fit_document``; a malformed one is refused naming the field."""
    if not isinstance(doc, dict) or doc.get("kind") != "exo-ul7 gravity fit" or not isinstance(doc.get("arms"), dict):
        raise InputError(where, "is not a gravity fit", "the JSON `exo-clinic identify-gravity --out` writes")
    out = {}
    for side, entry in doc["arms"].items():
        validate.choice(side, f"{where}: arms", ("right", "left"))
        p = validate.vector(entry.get("params") if isinstance(entry, dict) else None, f"{where}: arms.{side}.params",
                            N_PARAMS)
        out[side] = p
    return out


PLAUSIBLE_NM = 3.0  # a fit may differ from table A.3 by this much on any joint at any of the check poses


def check_plausible(a: Arm, params, where: str = "gravity fit") -> np.ndarray:
    """``params`` if its torques stay within ``PLAUSIBLE_NM`` of table A.3's at 64 poses across
    the joint range (a fit of another device, or of a device with a tool left on, is refused)."""
    params = validate.vector(params, f"{where}: params", N_PARAMS)
    fitted, table = GravityModel(a, params), GravityModel(a)
    worst = max(float(np.max(np.abs(fitted.torque(q) - table.torque(q))))
                for q in random_configurations(a, 64, np.random.default_rng(0)))
    if worst > PLAUSIBLE_NM:
        raise InputError(f"{where}: params", f"predict torques {worst:.2f} N m from table A.3's",
                         f"a fit of this device (within {PLAUSIBLE_NM:g} N m on every joint)")
    return params


def models_for(arms, params_by_side: dict | None):
    """The loop's gravity models (``LoopCore(gravity=...)``): None (table A.3) without a fit, else
    one fitted model per arm; every arm needs its side's fit."""
    if not params_by_side:
        return None
    out = []
    for a in arms:
        if a.side not in params_by_side:
            raise InputError("gravity fit", f"has no {a.side} arm (it has {sorted(params_by_side)})",
                             "a fit of each arm of this device")
        out.append(GravityModel(a, check_plausible(a, params_by_side[a.side])))
    return tuple(out)
