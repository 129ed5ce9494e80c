"""Kinematics benchmark: per-call cost of FK, IK, Jacobians and the swivel angle, and the closed
form IK against Pinocchio's iterative CLIK reaching the same 1e-9 accuracy on the same poses.

    python bench/kinematics.py --json [--poses 200] [--side right]

CLIK is Pinocchio's documented inverse-kinematics example (log6 error, Jlog6, damped
least squares, pin.integrate), run twice: with the example's step DT = 0.1 and with a full
Gauss-Newton step DT = 1.0 (the fastest setting of the same loop). Both start from the middle of
the joint limits and stop when the 6-D error is below 1e-9 (m and rad).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np
import pinocchio as pin

from controller import kinematics as K
from controller import model
from controller.gravity import pinocchio_model


def per_call_us(fn, args_list, repeat: int = 3) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for args in args_list:
            fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best / len(args_list) * 1e6


def clik(pm, data, frame_id, target: np.ndarray, q0: np.ndarray, step: float, eps: float = 1e-9,
         damp: float = 1e-12, max_iter: int = 5000):
    goal = pin.SE3(target)
    q = q0.copy()
    for it in range(max_iter):
        pin.framesForwardKinematics(pm, data, q)
        i_m_d = data.oMf[frame_id].actInv(goal)
        err = pin.log(i_m_d).vector
        if np.linalg.norm(err) < eps:
            return q, it, True
        jac = pin.computeFrameJacobian(pm, data, q, frame_id)
        jac = -pin.Jlog6(i_m_d.inverse()) @ jac
        v = -jac.T @ np.linalg.solve(jac @ jac.T + damp * np.eye(6), err)
        q = pin.integrate(pm, q, v * step)
    return q, max_iter, False


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--poses", type=int, default=200)
    p.add_argument("--side", choices=model.SIDES, default="right")
    args = p.parse_args()

    a = model.arm(args.side)
    rng = np.random.default_rng(0)
    qs = [q for q in model.random_configurations(a, args.poses * 2, rng) if q[3] > math.radians(2)][: args.poses]
    fks = [K.forward(a, q) for q in qs]
    swivels = [K.swivel_angle(a, q) for q in qs]
    out = {
        "side": args.side, "poses": len(qs), "python": platform.python_version(), "numpy": np.__version__,
        "pinocchio": pin.__version__,
        "forward_us": per_call_us(K.forward, [(a, q) for q in qs]),
        "forward_poe_numpy_us": per_call_us(K.forward_poe, [(a, q) for q in qs]),
        "inverse_us": per_call_us(K.inverse, [(a, f.tool, s) for f, s in zip(fks, swivels)]),
        "swivel_angle_us": per_call_us(K.swivel_angle, [(a, q) for q in qs]),
    }
    for frame in model.SENSOR_NAMES:
        out[f"jacobian_{frame}_us"] = per_call_us(lambda f, name=frame: f.jacobian(name), [(f,) for f in fks])

    def forward_and_jacobians(q):
        fk = K.forward(a, q)
        return [fk.jacobian(n) for n in model.SENSOR_NAMES]

    out["forward_plus_4_jacobians_us"] = per_call_us(forward_and_jacobians, [(q,) for q in qs])
    worst_ik = max(float(np.max(np.abs(K.inverse(a, f.tool, s) - q))) for f, s, q in zip(fks, swivels, qs))
    out["inverse_round_trip_worst_rad"] = worst_ik

    pm = pinocchio_model(a)
    data = pm.createData()
    fid = pm.getFrameId("tool")
    q0 = a.joint_limits_rad.mean(axis=1)
    for label, step in (("clik_example_dt0p1", 0.1), ("clik_gauss_newton_dt1", 1.0)):
        iters, ok = [], 0
        t0 = time.perf_counter()
        for f in fks:
            q_sol, it, success = clik(pm, data, fid, f.tool, q0, step)
            iters.append(it)
            ok += success
        us = (time.perf_counter() - t0) / len(fks) * 1e6
        out[f"{label}_us"] = us
        out[f"{label}_iterations_median"] = float(np.median(iters))
        out[f"{label}_converged_fraction"] = ok / len(fks)
        out[f"speedup_closed_form_vs_{label}"] = us / out["inverse_us"]
    out["target_speedup"] = 20.0
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:45s} {v:.4g}" if isinstance(v, float) else f"{k:45s} {v}")


if __name__ == "__main__":
    main()
