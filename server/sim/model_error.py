"""The mock's device is not the controller's model of it (issue 14, dissertation section 1.5.3).

The controller compensates gravity and friction with table A.3's masses and centres of mass and
its own friction estimates (``controller.joint_control.FrictionModel``). A real EXO-UL7 differs:
its links weigh a few percent more or less than the CAD said, its centres of mass sit a few
millimetres elsewhere, its friction drifts with temperature and wear, and it carries the two
cuffs and the peg, which the table does not hold. ``ModelError`` says by how much the simulated
device differs; ``true_arm`` and ``true_params`` make that device. The geometry (axes, lengths,
frames) is the model's: the kinematics are calibrated, the inertial parameters are not.

The cuffs and the peg are carried by the link that holds them (the cuff on the device's side of
its force sensor, as a point mass at the sensor's frame; the peg as a point mass halfway between
the handle and the tool tip): their weight is a torque the gravity model does not know, not a
force the sensors read.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from controller import validate
from controller.errors import InputError
from controller.model import Arm
from server.sim.physics import DeviceParams


# The ``model_error`` option of a device with nothing strapped on: the links' and friction's error
# alone, without the cuffs' and the peg's weight (tests that need the bare device say why).
NO_LOAD = {"cuff_kg": 0.0, "peg_kg": 0.0}


@dataclass(frozen=True)
class ModelError:
    """How far the simulated device is from the controller's model. Each link's mass is scaled by
    1 + U(-mass_frac, mass_frac), its centre of mass moved by U(-com_m, com_m) along each axis,
    each joint's friction (viscous and Coulomb) scaled by 1 + U(-friction_frac, friction_frac);
    the draws come from ``seed`` (the same device every run). ``cuff_kg`` is each cuff's mass
    (upper arm, forearm), ``peg_kg`` the peg's."""

    mass_frac: float = 0.04
    com_m: float = 0.004
    friction_frac: float = 0.05
    cuff_kg: float = 0.15  # a cuff's weight (its sensor's is in its link's mass)
    peg_kg: float = 0.08  # the peg's
    seed: int = 1

    def __post_init__(self):
        validate.scalar(self.mass_frac, "model_error.mass_frac", 0.0, 0.5)
        validate.scalar(self.com_m, "model_error.com_m", 0.0, 0.05, " m")
        validate.scalar(self.friction_frac, "model_error.friction_frac", 0.0, 0.9)
        validate.scalar(self.cuff_kg, "model_error.cuff_kg", 0.0, 2.0, " kg")
        validate.scalar(self.peg_kg, "model_error.peg_kg", 0.0, 2.0, " kg")
        validate.integer(self.seed, "model_error.seed", 0, 2 ** 31 - 1)

    @classmethod
    def from_option(cls, value) -> "ModelError | None":
        """A device option: a ``ModelError``, a mapping of its fields, ``None`` or ``False`` (the
        device is exactly the model), or ``True`` (the default error)."""
        if value is None or value is False:
            return None
        if value is True:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = set(value) - set(asdict(cls()))
            if unknown:
                raise InputError("model_error", f"has unknown keys {sorted(unknown)}", ", ".join(asdict(cls())))
            return cls(**value)
        raise InputError("model_error", f"is {value!r}", "a table of mass_frac, com_m, friction_frac, cuff_kg, peg_kg, "
                         "seed; true for the default; false for none")

    def draws(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mass scale (7,), centre-of-mass shift (7, 3) m, friction scale (7,))."""
        rng = np.random.default_rng(self.seed)
        mass = 1.0 + rng.uniform(-self.mass_frac, self.mass_frac, 7)
        shift = rng.uniform(-self.com_m, self.com_m, (7, 3))
        friction = 1.0 + rng.uniform(-self.friction_frac, self.friction_frac, 7)
        return mass, shift, friction


def _add_point_mass(mass: np.ndarray, com: np.ndarray, link: int, m_kg: float, at_m: np.ndarray) -> None:
    """Link ``link`` (0-based) gains a point mass: its mass and centre of mass (q = 0, world) updated."""
    total = mass[link] + m_kg
    if total > 0:
        com[link] = (mass[link] * com[link] + m_kg * at_m) / total
    mass[link] = total


def true_arm(a: Arm, err: ModelError | None) -> Arm:
    """The simulated device's arm: ``a`` with its links' masses and centres of mass off by ``err``
    and the cuffs and the peg on their links (``a`` itself when ``err`` is None)."""
    if err is None:
        return a
    scale, shift, _ = err.draws()
    mass = np.array(a.link_mass_kg) * scale
    com = np.array(a.link_com0_m) + shift
    for name in ("upper_sensor", "forearm_sensor"):
        parent, pose = a.frames0[name]
        _add_point_mass(mass, com, parent - 1, err.cuff_kg, pose[:3, 3])
    parent, handle = a.frames0["handle"]
    _, tool = a.frames0["tool"]
    _add_point_mass(mass, com, parent - 1, err.peg_kg, 0.5 * (handle[:3, 3] + tool[:3, 3]))
    mass.flags.writeable = com.flags.writeable = False
    return replace(a, link_mass_kg=mass, link_com0_m=com)


def true_params(p: DeviceParams, err: ModelError | None) -> DeviceParams:
    """The simulated device's joint friction: ``p``'s off by ``err`` (``p`` itself when None)."""
    if err is None:
        return p
    _, _, scale = err.draws()
    return replace(p, friction_viscous_nms=tuple(float(x) for x in np.array(p.friction_viscous_nms) * scale),
                   friction_coulomb_nm=tuple(float(x) for x in np.array(p.friction_coulomb_nm) * scale))
