"""A virtual patient described by a TOML file (``patients/*.toml``), read into frozen data.

Every value is checked on load: a wrong key or an out-of-range number names the TOML field and
the allowed range. See ``patients/p01_mild.toml`` for the annotated layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller import validate
from controller.errors import InputError

PATIENTS_DIR = Path(__file__).parent / "patients"
MUSCLES = ("biceps", "triceps", "pect_sternal", "pect_clavicular", "delt_clavicular", "delt_acromial",
           "delt_scapular")


@dataclass(frozen=True)
class Muscle:
    """Ground truth of one muscle (the patient's own model, ``muscles.py``).

    moment_arm_shoulder_m: anatomical moment arms (flexion about +x, abduction, internal rotation
    about the humerus) at the mid posture (``muscles.MID_POSTURE_RAD``), mirrored for the left arm.
    shoulder_arm_gradient_m: how the moment arms about joints 1-3 change with those joints' angles
    there, d r_j / d q_k (m/rad), the upper triangle of the symmetric 3 x 3 (H11 H12 H13 H22 H23
    H33; symmetric, so the length stays one function of q). elbow_moment_arm_m: (a, b): r = a + b sin(q4).
    """

    name: str
    f_max_n: float
    optimal_fiber_m: float
    tendon_slack_m: float
    v_max_per_s: float  # optimal fibre lengths per second
    moment_arm_shoulder_m: tuple
    elbow_moment_arm_m: tuple
    emg_mvc_v: float  # amplifier output at full activation (RMS, V)
    electrode_impedance_kohm: float
    shoulder_arm_gradient_m: tuple = (0.0,) * 6


SWIVEL_HABITS = ("mouth", "constant", "elbow-low")


@dataclass(frozen=True)
class PatientConfig:
    id: str
    description: str
    side: str
    height_m: float
    mass_kg: float
    upper_arm_m: float
    forearm_m: float
    misalignment_m: tuple
    device_height_m: float
    strength: tuple  # per joint scale of healthy maximum torque, 0..1
    mouth_m: tuple  # mouth point relative to the shoulder (world frame of the arm)
    swivel_habit: str  # "mouth", "constant" or "elbow-low" (server.sim.patient.habit_swivel)
    swivel_deg: float  # the constant habit's swivel, or an offset added to the other habits' rule
    reach_speed: float  # 1 = a healthy self-paced reach
    reaction_s: float
    comfortable_force_n: float  # beyond this strap force the patient slows its reach (0: it never does)
    emd_s: float
    activation_tau_s: float
    muscles: tuple
    emg_rate_hz: float
    emg_hum_v: float
    emg_baseline_v: float
    strap_stiffness_n_per_m: float
    strap_damping_ns_per_m: float
    strap_rot_stiffness_nm_per_rad: float
    strap_rot_damping_nms_per_rad: float
    strap_along_stiffness_n_per_m: float  # the cuffs along the limb (the sensor frame's z), default as across
    strap_along_rot_stiffness_nm_per_rad: float  # about the limb's axis (torsion), default as the other axes
    grip_stiffness_n_per_m: float
    grip_rot_stiffness_nm_per_rad: float
    sensor_force_noise_n: float
    sensor_torque_noise_nm: float
    sensor_force_bias_n: float
    sensor_torque_bias_nm: float
    seed: int
    source: str = field(default="", compare=False)


def _get(table: dict, key: str, where: str, lower: float, upper: float, unit: str = "", default=None) -> float:
    """``table[key]`` in lower .. upper (``default``, if given, when the key is absent)."""
    if key not in table and default is None:
        raise InputError(f"{where}.{key}", "is missing", f"{lower:g} .. {upper:g}{unit}")
    return validate.scalar(table.get(key, default), f"{where}.{key}", lower, upper, unit)


def _vec(table: dict, key: str, where: str, size: int, lower: float, upper: float) -> tuple:
    v = validate.vector(table.get(key), f"{where}.{key}", size)
    if np.any(v < lower) or np.any(v > upper):
        raise InputError(f"{where}.{key}", f"is {v.tolist()}", f"{size} numbers in {lower:g} .. {upper:g}")
    return tuple(float(x) for x in v)


def _section(doc: dict, name: str) -> dict:
    s = doc.get(name)
    if not isinstance(s, dict):
        raise InputError(name, "is missing", f"a [{name}] table")
    return s


DEFAULT_COMFORTABLE_FORCE_N = 0.0  # server.sim.patient's pace: by default a patient keeps its plan

SECTION_KEYS = {  # a key a table does not know is refused (a misspelt one was silently ignored)
    "anthropometry": ("height_m", "mass_kg", "upper_arm_m", "forearm_m", "misalignment_mm", "device_height_m"),
    "strength": ("joint_scale",),
    "habit": ("mouth_m", "swivel", "swivel_deg", "reach_speed", "reaction_s", "comfortable_force_n"),
    "emg": ("rate_hz", "emd_s", "activation_tau_s", "hum_v", "baseline_v"),
    "straps": ("stiffness_n_per_m", "damping_ns_per_m", "rot_stiffness_nm_per_rad", "rot_damping_nms_per_rad",
               "along_stiffness_n_per_m", "along_rot_stiffness_nm_per_rad", "grip_stiffness_n_per_m",
               "grip_rot_stiffness_nm_per_rad"),
    "sensors": ("force_noise_n", "torque_noise_nm", "force_bias_n", "torque_bias_nm"),
    "muscle": ("f_max_n", "optimal_fiber_m", "tendon_slack_m", "v_max_per_s", "moment_arm_shoulder_m",
               "shoulder_arm_gradient_m", "elbow_moment_arm_m", "emg_mvc_v", "electrode_impedance_kohm"),
}


def _known(table: dict, where: str, kind: str) -> None:
    for key in table:
        if key not in SECTION_KEYS[kind]:
            raise InputError(f"{where}.{key}", "is not a known key", ", ".join(SECTION_KEYS[kind]))


def parse(doc: dict, source: str = "") -> PatientConfig:
    """Check and convert a parsed TOML document."""
    known = {"id", "description", "side", "anthropometry", "strength", "habit", "emg", "muscles", "straps",
             "sensors", "seed"}
    for k in doc:
        if k not in known:
            raise InputError(k, "is not a known key", ", ".join(sorted(known)))
    if not isinstance(doc.get("id"), str) or not doc["id"]:
        raise InputError("id", f"is {doc.get('id')!r}", "a non-empty pseudonymous id string")
    side = validate.choice(doc.get("side"), "side", ("right", "left"))
    an, st, hb = _section(doc, "anthropometry"), _section(doc, "strength"), _section(doc, "habit")
    emg, mus, sp, se = _section(doc, "emg"), _section(doc, "muscles"), _section(doc, "straps"), _section(doc, "sensors")
    for name, table in (("anthropometry", an), ("strength", st), ("habit", hb), ("emg", emg), ("straps", sp),
                        ("sensors", se)):
        _known(table, name, name)
    muscles = []
    for name in MUSCLES:
        m = mus.get(name)
        where = f"muscles.{name}"
        if not isinstance(m, dict):
            raise InputError(where, "is missing", f"a table for each of {', '.join(MUSCLES)}")
        _known(m, where, "muscle")
        muscles.append(Muscle(
            name=name,
            f_max_n=_get(m, "f_max_n", where, 10, 3000, " N"),
            optimal_fiber_m=_get(m, "optimal_fiber_m", where, 0.02, 0.4, " m"),
            tendon_slack_m=_get(m, "tendon_slack_m", where, 0.0, 0.4, " m"),
            v_max_per_s=_get(m, "v_max_per_s", where, 1, 20, " L_opt/s"),
            moment_arm_shoulder_m=_vec(m, "moment_arm_shoulder_m", where, 3, -0.06, 0.06),
            elbow_moment_arm_m=_vec(m, "elbow_moment_arm_m", where, 2, -0.08, 0.08),
            emg_mvc_v=_get(m, "emg_mvc_v", where, 0.01, 5, " V"),
            electrode_impedance_kohm=_get(m, "electrode_impedance_kohm", where, 0.1, 200, " kOhm"),
            shoulder_arm_gradient_m=_vec(m, "shoulder_arm_gradient_m", where, 6, -0.1, 0.1)
            if "shoulder_arm_gradient_m" in m else (0.0,) * 6,
        ))
    extra = set(mus) - set(MUSCLES)
    if extra:
        raise InputError(f"muscles.{sorted(extra)[0]}", "is not a modelled muscle", ", ".join(MUSCLES))
    return PatientConfig(
        id=doc["id"], description=str(doc.get("description", "")), side=side,
        height_m=_get(an, "height_m", "anthropometry", 1.2, 2.2, " m"),
        mass_kg=_get(an, "mass_kg", "anthropometry", 30, 200, " kg"),
        upper_arm_m=_get(an, "upper_arm_m", "anthropometry", 0.22, 0.38, " m"),
        forearm_m=_get(an, "forearm_m", "anthropometry", 0.2, 0.34, " m"),
        misalignment_m=tuple(x / 1000 for x in _vec(an, "misalignment_mm", "anthropometry", 3, -20, 20)),
        device_height_m=_get(an, "device_height_m", "anthropometry", 0.6, 1.1, " m"),
        strength=_vec(st, "joint_scale", "strength", 7, 0.05, 1.5),
        mouth_m=_vec(hb, "mouth_m", "habit", 3, -0.5, 0.5),
        swivel_habit=validate.choice(hb.get("swivel", "mouth"), "habit.swivel", SWIVEL_HABITS),
        swivel_deg=validate.scalar(hb.get("swivel_deg", 0.0), "habit.swivel_deg", -180.0, 180.0, " deg"),
        reach_speed=_get(hb, "reach_speed", "habit", 0.3, 2.0),
        reaction_s=_get(hb, "reaction_s", "habit", 0.05, 2.0, " s"),
        comfortable_force_n=validate.scalar(hb.get("comfortable_force_n", DEFAULT_COMFORTABLE_FORCE_N),
                                            "habit.comfortable_force_n", 0.0, 500.0, " N"),
        emd_s=_get(emg, "emd_s", "emg", 0.05, 0.1, " s"),
        activation_tau_s=_get(emg, "activation_tau_s", "emg", 0.005, 0.1, " s"),
        muscles=tuple(muscles),
        emg_rate_hz=_get(emg, "rate_hz", "emg", 1000, 10000, " Hz"),
        emg_hum_v=_get(emg, "hum_v", "emg", 0, 1, " V"),
        emg_baseline_v=_get(emg, "baseline_v", "emg", 0, 1, " V"),
        strap_stiffness_n_per_m=_get(sp, "stiffness_n_per_m", "straps", 200, 20000, " N/m"),
        strap_damping_ns_per_m=_get(sp, "damping_ns_per_m", "straps", 0, 500, " N s/m"),
        strap_rot_stiffness_nm_per_rad=_get(sp, "rot_stiffness_nm_per_rad", "straps", 0.1, 100, " N m/rad"),
        strap_rot_damping_nms_per_rad=_get(sp, "rot_damping_nms_per_rad", "straps", 0, 10, " N m s/rad"),
        strap_along_stiffness_n_per_m=_get(sp, "along_stiffness_n_per_m", "straps", 200, 20000, " N/m",
                                           default=sp.get("stiffness_n_per_m")),
        strap_along_rot_stiffness_nm_per_rad=_get(sp, "along_rot_stiffness_nm_per_rad", "straps", 0.1, 100, " N m/rad",
                                                  default=sp.get("rot_stiffness_nm_per_rad")),
        grip_stiffness_n_per_m=_get(sp, "grip_stiffness_n_per_m", "straps", 200, 20000, " N/m"),
        grip_rot_stiffness_nm_per_rad=_get(sp, "grip_rot_stiffness_nm_per_rad", "straps", 0.1, 100, " N m/rad"),
        sensor_force_noise_n=_get(se, "force_noise_n", "sensors", 0, 5, " N"),
        sensor_torque_noise_nm=_get(se, "torque_noise_nm", "sensors", 0, 0.5, " N m"),
        sensor_force_bias_n=_get(se, "force_bias_n", "sensors", 0, 10, " N"),
        sensor_torque_bias_nm=_get(se, "torque_bias_nm", "sensors", 0, 1, " N m"),
        seed=validate.integer(doc.get("seed", 0), "seed", 0, 2**31),
        source=source,
    )


def load(name_or_path: str | Path) -> PatientConfig:
    """A shipped patient by name (``p01_mild``) or any TOML file by path."""
    doc, source = validate.toml_file(name_or_path, "patient", PATIENTS_DIR, "patient")
    return parse(doc, source)


def shipped() -> list[str]:
    return sorted(p.stem for p in PATIENTS_DIR.glob("*.toml"))
