"""Gravity identification on the mock device (issue 14, build item 4; dissertation section 1.5.2):
the procedure of ``server.app.identify`` (the one the real device runs) on a mock clinic server
in simulated time, the device alone (no patient) with the engineer's enable switch held, and its
fit compared with the mock's own gravity (``MockDevice.true_arm``) and with table A.3.
"""

from __future__ import annotations

import asyncio
import tempfile
from pathlib import Path

import numpy as np

from controller import model, validate
from controller.gravity import GravityFit, GravityModel
from server.app import identify as I
from server.sim.model_error import ModelError, true_arm


def identify_mock(n_poses: int = 30, seed: int = 0, side: str = "right", model_error=ModelError()) -> dict:
    """Identify the mock's gravity parameters from ``n_poses`` held poses (one device moved between
    them by the pose mode) and compare them with the mock's own and with table A.3 on 200 other poses."""
    from server.app.clinic import ClinicServer, ServerConfig

    n_poses = validate.integer(n_poses, "n_poses", 8, 500)
    a = model.arm(side)
    targets = I.poses(a, n_poses, seed)

    async def run(folder: Path):
        options = {"patient": None, "side": side, "start_q": targets[0], "model_error": model_error}
        async with ClinicServer(ServerConfig(realtime=False, data_dir=folder, device_options=options)) as server:
            server.set_mode("hold")  # before the switch: manual mode would let the arm fall
            server.device_call("hold_enable", True)  # the engineer's hand on the switch
            return await I.measure(server, targets)

    with tempfile.TemporaryDirectory(prefix="exo-identify-") as tmp:
        measured_q, held, spread = asyncio.run(run(Path(tmp)))
    fit = I.fit(a, measured_q, held, spread)
    truth = GravityModel(true_arm(a, ModelError.from_option(model_error)))  # the mock's own arm
    return {"fit": fit, "truth": truth, "table": GravityModel(a), "noise_std_nm": I.noise_std(spread),
            **compare(fit, truth, GravityModel(a), I.poses(a, 200, seed + 1))}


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
