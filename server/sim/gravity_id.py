"""Gravity identification on the mock device (issue 14, build item 4; dissertation section 1.5.2).

The device alone (no patient, the cuffs and the peg mounted) is held still at N poses by the
loop's ``hold`` mode; once it has settled, the joint torque the loop commands is the torque that
holds it against gravity (at rest the friction term vanishes and the PID's proportional and
integral parts together make up whatever the model's feed-forward lacks). ``controller.gravity
.identify`` fits the gravity parameters to those torques at the poses the encoders measured.

On the real device an engineer moves the arm between the poses; on the mock each pose is a fresh
device started there (the same simulated device: its model error comes from a seed). Each joint's
measurement noise, for the weighted fit, is the spread of its commanded torque over the
averaging window, floored at 1 mN m.
"""

from __future__ import annotations

import numpy as np

from controller import gravity as G
from controller import model, validate
from controller.gravity import GravityFit, GravityModel
from server.devices.clock import SimClock
from server.realtime.loop import TICK_LAYOUT, LoopConfig, LoopCore
from server.realtime.runners import SimRunner
from server.sim.mock import MockDevice
from server.sim.model_error import ModelError, true_arm

SETTLE_S = 6.0  # three of the hold PID's integral time constants (k_p / k_i = 2 s): the creep, whose friction biases the torque, has died out
AVERAGE_S = 0.5
POSE_MARGIN_RAD = 0.2  # away from the end stops, whose springs would carry part of the weight


def poses(a: model.Arm, n: int, seed: int) -> np.ndarray:
    """``n`` poses drawn uniformly inside the joint limits shrunk by ``POSE_MARGIN_RAD``."""
    rng = np.random.default_rng(seed)
    lo = a.joint_limits_rad[:, 0] + POSE_MARGIN_RAD
    hi = a.joint_limits_rad[:, 1] - POSE_MARGIN_RAD
    return lo + (hi - lo) * rng.random((n, model.N_JOINTS))


def hold_torque(q_rad, side: str = "right", model_error=ModelError()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hold the mock (no patient) at ``q_rad``: (measured q (7,), holding joint torque (7,) N m,
    its standard deviation over the window (7,)), averaged over the last ``AVERAGE_S``."""
    clock = SimClock()
    dev = MockDevice(None, side=side, clock=clock, start_q=validate.vector(q_rad, "q_rad", 7), model_error=model_error)
    dev.enable_override = True  # the engineer's enable switch, held
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode="hold")), dev, clock)
    runner.run(SETTLE_S)
    runner.drain()
    runner.run(AVERAGE_S)
    rows, _, _ = runner.drain()
    if np.any(rows[:, TICK_LAYOUT.slices["faults"]] != 0) or np.any(rows[:, TICK_LAYOUT.slices["brakes"]] != 0):
        raise RuntimeError(f"the hold at {np.round(q_rad, 3).tolist()} faulted or braked; no torque measured")
    q = rows[:, TICK_LAYOUT.slices["q_rad"]]
    tau = rows[:, TICK_LAYOUT.slices["tau_joint_nm"]]
    return q.mean(axis=0), tau.mean(axis=0), tau.std(axis=0)


def identify_mock(n_poses: int = 30, seed: int = 0, side: str = "right", model_error=ModelError()) -> dict:
    """Identify the mock's gravity parameters from ``n_poses`` held poses and compare them with the
    mock's own (``MockDevice.true_arm``) and the controller's table A.3 on 200 other poses."""
    n_poses = validate.integer(n_poses, "n_poses", 8, 500)
    a = model.arm(side)
    measured_q, held, spread = [], [], []
    for q in poses(a, n_poses, seed):
        mq, tau, sd = hold_torque(q, side, model_error)
        measured_q.append(mq)
        held.append(tau)
        spread.append(sd)
    noise = np.maximum(np.median(spread, axis=0), 1e-3)
    fit = G.identify(a, np.array(measured_q), np.array(held), noise_std_nm=noise)
    truth = GravityModel(true_arm(a, ModelError.from_option(model_error)))  # the mock's own arm
    return {"fit": fit, "truth": truth, "table": GravityModel(a), "noise_std_nm": noise,
            **compare(fit, truth, GravityModel(a), poses(a, 200, seed + 1))}


def compare(fit: GravityFit, truth: GravityModel, table: GravityModel, q_test: np.ndarray) -> dict:
    """RMS torque error per joint on ``q_test`` of the fitted model and of table A.3 against the
    truth, and the distance of the fit's parameters from the truth's within the identifiable
    subspace (the part of the parameters gravity torques can see)."""
    fitted = GravityModel(table.arm, fit.params)
    err_fit = np.array([fitted.torque(q) - truth.torque(q) for q in q_test])
    err_table = np.array([table.torque(q) - truth.torque(q) for q in q_test])
    y = np.vstack([table.regressor(q) for q in q_test])
    _, s, vt = np.linalg.svd(y, full_matrices=False)
    basis = vt[s > s[0] * 1e-9]  # the identifiable directions of the 28 parameters
    seen = basis @ (fit.params - truth.params)
    return {"rms_fit_nm": np.sqrt(np.mean(err_fit ** 2, axis=0)), "rms_table_nm": np.sqrt(np.mean(err_table ** 2, axis=0)),
            "max_fit_nm": np.max(np.abs(err_fit), axis=0), "identifiable": len(basis),
            "param_error_identifiable": float(np.linalg.norm(seen)),
            "param_norm_identifiable": float(np.linalg.norm(basis @ truth.params))}


def summary(result: dict) -> dict:
    """The JSON the CLI prints."""
    r = {k: (np.round(v, 5).tolist() if isinstance(v, np.ndarray) else v) for k, v in result.items()
         if k not in ("fit", "truth", "table")}
    r["rank"] = result["fit"].rank
    r["n_poses"] = result["fit"].n_poses
    r["params"] = np.round(result["fit"].params, 6).tolist()
    return r
