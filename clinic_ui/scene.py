"""The live 3D view shared by every client: the device from its exported URDF moving with the
joint angles, force arrows at the four sensors, the elbow's swivel circle, and the current
protocol's targets. Updated from snapshots (never the loop's objects) by the UI's updater."""

from __future__ import annotations

import io
import math

import numpy as np

from controller import kinematics as K
from controller.errors import ExoError
from controller.model import SENSOR_NAMES
from controller.urdf import urdf_text

NEWTONS_TO_M = 0.004  # arrow length per newton (25 N -> 10 cm)
CIRCLE_SEGMENTS = 48
SENSOR_COLORS = np.array([[230, 80, 60], [240, 160, 40], [60, 140, 230], [120, 60, 200]], dtype=np.uint8)


class ArmScene:
    def __init__(self, viser_server, arm):
        import yourdfpy
        from viser.extras import ViserUrdf

        self.arm = arm
        s = viser_server.scene
        s.add_grid("/floor", width=2.0, height=2.0, position=(0.0, 0.3, -0.9))
        urdf = yourdfpy.URDF.load(io.StringIO(urdf_text(arm)))
        self.urdf = ViserUrdf(viser_server, urdf, root_node_name="/arm")
        self.names = self.urdf.get_actuated_joint_names()
        self.order = [self.names.index(f"joint{k + 1}") for k in range(7)] if all(
            f"joint{k + 1}" in self.names for k in range(7)) else list(range(7))
        zeros = np.zeros((4, 2, 3), dtype=np.float32)
        self.forces = s.add_line_segments("/forces", points=zeros, colors=SENSOR_COLORS[:, None, :].repeat(2, 1),
                                          thickness=0.008)
        self.circle = s.add_line_segments("/swivel_circle", points=np.zeros((CIRCLE_SEGMENTS, 2, 3), np.float32),
                                          colors=(40, 170, 90), thickness=0.004)
        self.server = viser_server
        self.targets: list = []

    def update(self, q_rad, wrench_sensor) -> None:
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return
        cfg = np.zeros(len(self.names))
        for k, i in enumerate(self.order):
            cfg[i] = q[k]
        self.urdf.update_cfg(cfg)
        fk = K.forward(self.arm, q)
        w = np.asarray(wrench_sensor, dtype=float).reshape(4, 6)
        pts = np.zeros((4, 2, 3))
        for k, name in enumerate(SENSOR_NAMES):
            pose = fk.frames[name]
            f_world = pose[:3, :3] @ w[k, :3]
            pts[k, 0] = pose[:3, 3]
            pts[k, 1] = pose[:3, 3] + NEWTONS_TO_M * f_world
        self.forces.points = pts.astype(np.float32)
        try:
            c = K.elbow_circle(self.arm, fk.wrist)
            center, u, v, r = (np.array(c.center_m), np.array(c.u), np.array(c.v), c.radius_m)
            a = np.linspace(0.0, 2 * math.pi, CIRCLE_SEGMENTS + 1)
            ring = center + r * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
            self.circle.points = np.stack([ring[:-1], ring[1:]], axis=1).astype(np.float32)
        except ExoError:  # a straight elbow has no circle
            pass

    def show_targets(self, positions_m: list) -> None:
        for h in self.targets:
            h.remove()
        self.targets = [self.server.scene.add_icosphere(f"/targets/t{i}", radius=0.02, color=(200, 40, 40),
                                                        position=tuple(float(x) for x in p))
                        for i, p in enumerate(positions_m)]
