"""The live 3D view on every signed-in page and the patient's screen (never a signed-out page): the device from its exported URDF moving with the
joint angles, force arrows at the four sensors, the elbow's swivel circle with the swivel the
patient's accepted fit predicts, and the current protocol's targets. Updated from snapshots (never the loop's objects) by the UI's updater."""

from __future__ import annotations

import io
import math
import time
import warnings

import numpy as np

from controller import kinematics as K
from controller.errors import ExoError
from controller.model import SENSOR_NAMES
from controller.urdf import urdf_text

NEWTONS_TO_M = 0.004  # arrow length per newton (25 N -> 10 cm)
CIRCLE_SEGMENTS = 48
SCENE_HZ = 10.0  # the 3D view's updates at most this often (each is a re-render of every page)
SHOWN_Q_RAD = 1e-3  # joint motion below this (0.06 deg) is not sent to the pages
SHOWN_ARROW_M = 5e-3  # nor a force arrow's tip moving less than this (1.25 N: above the sensors' noise)
SENSOR_COLORS = np.array([[230, 80, 60], [240, 160, 40], [60, 140, 230], [120, 60, 200]], dtype=np.uint8)


class _View:
    """One page's copy of the scene (``target``: its viser client)."""

    def __init__(self, target, urdf_model, n_targets_shown: list, name: str = "arm", offset_m=(0.0, 0.0, 0.0),
                 floor: bool = True):
        from viser.extras import ViserUrdf

        s = target.scene
        self.target, self.name = target, name
        # the arm's world frame (its shoulder) in the scene: a second arm beside the first
        self.base = s.add_frame(f"/{name}", show_axes=False, position=tuple(float(x) for x in offset_m))
        self.grid = s.add_grid("/floor", width=2.0, height=2.0, position=(0.0, 0.3, -0.9)) if floor else None
        self.urdf = ViserUrdf(target, urdf_model, root_node_name=f"/{name}/urdf")
        zeros = np.zeros((4, 2, 3), dtype=np.float32)
        self.forces = s.add_line_segments(f"/{name}/forces", points=zeros,
                                          colors=SENSOR_COLORS[:, None, :].repeat(2, 1), thickness=0.008)
        self.circle = s.add_line_segments(f"/{name}/swivel_circle", points=np.zeros((CIRCLE_SEGMENTS, 2, 3), np.float32),
                                          colors=(40, 170, 90), thickness=0.004)
        # the swivel the patient's accepted fit predicts for this wrist, on the elbow's circle
        self.predicted = s.add_icosphere(f"/{name}/swivel_predicted", radius=0.015, color=(235, 140, 30), visible=False)
        self.targets: list = []
        self.show_targets(n_targets_shown)

    def show_targets(self, positions_m: list) -> None:
        for h in self.targets:
            h.remove()
        self.targets = [self.target.scene.add_icosphere(f"/{self.name}/targets/t{i}", radius=0.02, color=(200, 40, 40),
                                                        position=tuple(float(x) for x in p))
                        for i, p in enumerate(positions_m)]

    def remove(self) -> None:
        for h in [self.forces, self.circle, self.predicted] + self.targets + ([self.grid] if self.grid else []):
            h.remove()
        with warnings.catch_warnings():  # ViserUrdf removes each child after its parent took it along
            warnings.simplefilter("ignore", UserWarning)
            self.urdf.remove()
            self.base.remove()


class ArmScene:
    """The 3D view, drawn only on the pages ``attach``ed (signed-in therapists, the patient's
    screen): a page that has not signed in does not see the patient's arm. One computation per
    update, sent to every attached page. A two-arm device has one per arm: ``name`` its scene
    node, ``offset_m`` its shoulder in the scene (the trunk frame), ``floor`` whether it draws the floor."""

    def __init__(self, arm, name: str = "arm", offset_m=(0.0, 0.0, 0.0), floor: bool = True):
        import yourdfpy

        self.arm = arm
        self.name, self.offset_m, self.floor = name, tuple(float(x) for x in offset_m), bool(floor)
        self.urdf_model = yourdfpy.URDF.load(io.StringIO(urdf_text(arm)))
        names = list(self.urdf_model.actuated_joint_names)
        self.names = names
        self.order = [names.index(f"joint{k + 1}") for k in range(7)] if all(
            f"joint{k + 1}" in names for k in range(7)) else list(range(7))
        self.views: dict = {}  # client id -> _View
        self.predictor = None
        self.target_positions: list = []
        self._reset_shown()

    def _reset_shown(self) -> None:
        self.shown_q = np.full(7, np.inf)
        self.shown_t = -np.inf
        self.shown_arrows = np.full((4, 2, 3), np.inf)

    def attach(self, client, key=None) -> "_View":
        """Draw the scene on this page (a client handle, or anything with a viser ``scene``, under
        ``key``: its client id by default); its next update shows everything."""
        key = client.client_id if key is None else key
        if key not in self.views:
            view = _View(client, self.urdf_model, self.target_positions, self.name, self.offset_m, self.floor)
            view.predicted.visible = self.predictor is not None
            self.views[key] = view
            self._reset_shown()
        return self.views[key]

    def detach(self, client_id: int) -> None:
        view = self.views.pop(client_id, None)
        if view is not None:
            try:
                view.remove()
            except Exception:  # a page that has gone takes its scene with it
                pass

    def update(self, q_rad, wrench_sensor, now_s: float | None = None) -> None:
        """Show the arm at ``q_rad`` with its sensors' wrenches, unless the last update was less than
        0.9 / SCENE_HZ ago (``now_s``: monotonic seconds, the wall clock's by default)."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return
        now_s = time.monotonic() if now_s is None else now_s
        if now_s - self.shown_t < 0.9 / SCENE_HZ:  # (0.9: every third of the updater's 30 Hz frames, not every fourth)
            return
        self.shown_t = now_s
        fk = K.forward(self.arm, q)
        w = np.asarray(wrench_sensor, dtype=float).reshape(4, 6)
        pts = np.zeros((4, 2, 3))
        for k, name in enumerate(SENSOR_NAMES):
            pose = fk.frames[name]
            f_world = pose[:3, :3] @ w[k, :3]
            pts[k, 0] = pose[:3, 3]
            pts[k, 1] = pose[:3, 3] + NEWTONS_TO_M * f_world
        # only what a viewer would see change is sent: every message is a re-render of every page
        # (software-rendered here: an arm at rest kept each page's main thread busy, the E-STOP late)
        views = list(self.views.values())
        if np.max(np.abs(pts - self.shown_arrows)) > SHOWN_ARROW_M:
            self.shown_arrows = pts
            for view in views:
                view.forces.points = pts.astype(np.float32)
        if np.max(np.abs(q - self.shown_q)) <= SHOWN_Q_RAD:
            return
        self.shown_q = q.copy()
        cfg = np.zeros(len(self.names))
        for k, i in enumerate(self.order):
            cfg[i] = q[k]
        for view in views:
            view.urdf.update_cfg(cfg)
        try:
            c = K.elbow_circle(self.arm, fk.wrist)
            center, u, v, r = (np.array(c.center_m), np.array(c.u), np.array(c.v), c.radius_m)
            a = np.linspace(0.0, 2 * math.pi, CIRCLE_SEGMENTS + 1)
            ring = center + r * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
            ring_points = np.stack([ring[:-1], ring[1:]], axis=1).astype(np.float32)
            elbow = None
            if self.predictor is not None:
                phi = float(self.predictor.predict(self.arm.shoulder_m, fk.wrist, self.arm.axes[0])[0])
                elbow = tuple(float(x) for x in c.elbow(phi))
            for view in views:
                view.circle.points = ring_points
                if elbow is not None:
                    view.predicted.position = elbow
        except ExoError:  # a straight elbow has no circle
            pass

    def show_prediction(self, predictor) -> None:
        """Draw the swivel ``predictor`` (``controller.swivel.Predictor``, the patient's accepted
        fit) gives for the current wrist as a marker on the elbow's circle; None hides it."""
        self.predictor = predictor
        for view in list(self.views.values()):
            view.predicted.visible = predictor is not None
        self.shown_q = np.full(7, np.inf)  # drawn at the next update

    def show_targets(self, positions_m: list) -> None:
        self.target_positions = [np.asarray(p, dtype=float) for p in positions_m]
        for view in list(self.views.values()):
            view.show_targets(self.target_positions)
