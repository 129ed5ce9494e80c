"""Rigid-body dynamics of one seven-joint chain in world coordinates, compiled: Featherstone's
articulated-body algorithm (``aba_chain``, forward dynamics) and the recursive Newton-Euler
algorithm (``rnea_chain``, inverse dynamics), over the per-joint table ``dynamics_table`` builds
from a Pinocchio model. Oracles: Pinocchio's ``aba`` and ``rnea`` (tests/server)."""

from __future__ import annotations


import numpy as np
import pinocchio as pin

from controller import jit

N = 7  # joints per chain


SCRATCH = 74  # floats per body for aba_chain


@jit.kernel_fast
def aba_chain(links, axes_world, dyn, qd, tau, gravity, qdd, scratch) -> None:
    """Articulated-body forward dynamics of one chain of revolute joints (Featherstone's ABA),
    every spatial quantity in world coordinates about the world origin, ordered [angular; linear]:
    joint i's motion subspace S_i = [a_i; o_i x a_i] (a_i its world axis, o_i its point, from
    ``controller.frames``), body i's spatial inertia from its mass m, its centre of mass
    c = o_i + R_i lever and its rotational inertia about c, R_i I R_i^T:
    [[R I R^T + m (|c|^2 1 - c c^T), m [c]x], [-m [c]x, m 1]]. ``dyn`` (n, 15) per joint: m, lever
    (3), I (9, row-major, in the joint's frame, as Pinocchio's ``model.inertias``), armature (added
    to D_i), isotropic flag. The base accelerates at -gravity. Writes qdd (n,); ``scratch`` (n, SCRATCH)."""
    n = links.shape[0]
    # scratch per body: 0:36 IA (6x6), 36:42 pA, 42:48 c, 48:54 S, 54:60 v, 60:66 U, 66 D, 67 u, 68:74 I v
    for i in range(n):
        sc = scratch[i]
        ax, ay, az = axes_world[i, 0], axes_world[i, 1], axes_world[i, 2]
        ox, oy, oz = links[i, 0, 3], links[i, 1, 3], links[i, 2, 3]
        sc[48], sc[49], sc[50] = ax, ay, az
        sc[51], sc[52], sc[53] = oy * az - oz * ay, oz * ax - ox * az, ox * ay - oy * ax
        for k in range(6):  # v_i = v_parent + S_i qd_i
            sc[54 + k] = (scratch[i - 1, 54 + k] if i > 0 else 0.0) + sc[48 + k] * qd[i]
        w0, w1, w2, l0, l1, l2 = sc[54], sc[55], sc[56], sc[57], sc[58], sc[59]
        s0, s1, s2 = sc[48] * qd[i], sc[49] * qd[i], sc[50] * qd[i]
        t0, t1, t2 = sc[51] * qd[i], sc[52] * qd[i], sc[53] * qd[i]
        # c_i = v_i x (S_i qd_i): (w, l) x (s, t) = (w x s, w x t + l x s)
        sc[42], sc[43], sc[44] = w1 * s2 - w2 * s1, w2 * s0 - w0 * s2, w0 * s1 - w1 * s0
        sc[45] = w1 * t2 - w2 * t1 + l1 * s2 - l2 * s1
        sc[46] = w2 * t0 - w0 * t2 + l2 * s0 - l0 * s2
        sc[47] = w0 * t1 - w1 * t0 + l0 * s1 - l1 * s0
        _body_inertia(links[i], dyn[i], sc)
        for a in range(6):  # I v
            acc = 0.0
            for b in range(6):
                acc += sc[6 * a + b] * sc[54 + b]
            sc[68 + a] = acc
        h0, h1, h2, h3, h4, h5 = sc[68], sc[69], sc[70], sc[71], sc[72], sc[73]
        # pA = v x* (I v): (w, l) x* (n, f) = (w x n + l x f, w x f)
        sc[36] = w1 * h2 - w2 * h1 + l1 * h5 - l2 * h4
        sc[37] = w2 * h0 - w0 * h2 + l2 * h3 - l0 * h5
        sc[38] = w0 * h1 - w1 * h0 + l0 * h4 - l1 * h3
        sc[39] = w1 * h5 - w2 * h4
        sc[40] = w2 * h3 - w0 * h5
        sc[41] = w0 * h4 - w1 * h3
    for i in range(n - 1, -1, -1):
        sc = scratch[i]
        for a in range(6):  # U = IA S
            acc = 0.0
            for b in range(6):
                acc += sc[6 * a + b] * sc[48 + b]
            sc[60 + a] = acc
        d = dyn[i, 13]
        st = 0.0
        for a in range(6):
            d += sc[48 + a] * sc[60 + a]
            st += sc[48 + a] * sc[36 + a]
        sc[66] = d
        sc[67] = tau[i] - st
        if i > 0:
            pc = scratch[i - 1]
            for a in range(6):
                acc = 0.0
                for b in range(6):
                    ia = sc[6 * a + b] - sc[60 + a] * sc[60 + b] / d  # Ia = IA - U U^T / D
                    pc[6 * a + b] += ia
                    acc += ia * sc[42 + b]
                pc[36 + a] += sc[36 + a] + acc + sc[60 + a] * sc[67] / d  # pA + Ia c + U u / D
    a0, a1, a2, a3, a4, a5 = 0.0, 0.0, 0.0, -gravity[0], -gravity[1], -gravity[2]
    for i in range(n):
        sc = scratch[i]
        a0 += sc[42]
        a1 += sc[43]
        a2 += sc[44]
        a3 += sc[45]
        a4 += sc[46]
        a5 += sc[47]
        ua = sc[60] * a0 + sc[61] * a1 + sc[62] * a2 + sc[63] * a3 + sc[64] * a4 + sc[65] * a5
        x = (sc[67] - ua) / sc[66]
        qdd[i] = x
        a0 += sc[48] * x
        a1 += sc[49] * x
        a2 += sc[50] * x
        a3 += sc[51] * x
        a4 += sc[52] * x
        a5 += sc[53] * x


@jit.kernel_fast
def rnea_chain(links, axes_world, dyn, qd, qdd, gravity, tau, scratch) -> None:
    """Inverse dynamics of one chain (recursive Newton-Euler), in the same world coordinates as
    ``aba_chain``: forward, v_i = v_p + S_i qd_i and a_i = a_p + S_i qdd_i + v_i x S_i qd_i
    (the base at -gravity); f_i = I_i a_i + v_i x* I_i v_i; backward, tau_i = S_i . f_i (+ armature
    qdd_i) and f_p += f_i. Writes tau (n,)."""
    n = links.shape[0]
    # scratch per body: 0:36 I (6x6), 36:42 f, 48:54 S, 54:60 v, 60:66 a
    for i in range(n):
        sc = scratch[i]
        _body_inertia(links[i], dyn[i], sc)
        ax, ay, az = axes_world[i, 0], axes_world[i, 1], axes_world[i, 2]
        ox, oy, oz = links[i, 0, 3], links[i, 1, 3], links[i, 2, 3]
        sc[48], sc[49], sc[50] = ax, ay, az
        sc[51], sc[52], sc[53] = oy * az - oz * ay, oz * ax - ox * az, ox * ay - oy * ax
        for k in range(6):
            sc[54 + k] = (scratch[i - 1, 54 + k] if i > 0 else 0.0) + sc[48 + k] * qd[i]
            base = scratch[i - 1, 60 + k] if i > 0 else (-gravity[k - 3] if k >= 3 else 0.0)
            sc[60 + k] = base + sc[48 + k] * qdd[i]
        w0, w1, w2, l0, l1, l2 = sc[54], sc[55], sc[56], sc[57], sc[58], sc[59]
        s0, s1, s2 = sc[48] * qd[i], sc[49] * qd[i], sc[50] * qd[i]
        t0, t1, t2 = sc[51] * qd[i], sc[52] * qd[i], sc[53] * qd[i]
        sc[60] += w1 * s2 - w2 * s1
        sc[61] += w2 * s0 - w0 * s2
        sc[62] += w0 * s1 - w1 * s0
        sc[63] += w1 * t2 - w2 * t1 + l1 * s2 - l2 * s1
        sc[64] += w2 * t0 - w0 * t2 + l2 * s0 - l0 * s2
        sc[65] += w0 * t1 - w1 * t0 + l0 * s1 - l1 * s0
        for a in range(6):
            ia = 0.0
            iv = 0.0
            for b in range(6):
                ia += sc[6 * a + b] * sc[60 + b]
                iv += sc[6 * a + b] * sc[54 + b]
            sc[36 + a] = ia
            sc[68 + a] = iv
        h0, h1, h2, h3, h4, h5 = sc[68], sc[69], sc[70], sc[71], sc[72], sc[73]
        sc[36] += w1 * h2 - w2 * h1 + l1 * h5 - l2 * h4
        sc[37] += w2 * h0 - w0 * h2 + l2 * h3 - l0 * h5
        sc[38] += w0 * h1 - w1 * h0 + l0 * h4 - l1 * h3
        sc[39] += w1 * h5 - w2 * h4
        sc[40] += w2 * h3 - w0 * h5
        sc[41] += w0 * h4 - w1 * h3
    for i in range(n - 1, -1, -1):
        sc = scratch[i]
        t = dyn[i, 13] * qdd[i]
        for a in range(6):
            t += sc[48 + a] * sc[36 + a]
        tau[i] = t
        if i > 0:
            for a in range(6):
                scratch[i - 1, 36 + a] += sc[36 + a]


@jit.kernel_fast
def _body_inertia(link, d, sc) -> None:
    """Body i's spatial inertia (world, about the origin, [angular; linear]) into sc[0:36]:
    [[R I R^T + m (|c|^2 1 - c c^T), m [c]x], [-m [c]x, m 1]], c its centre of mass.
    ``d[14]`` = 1 marks an isotropic I (R I R^T = I: the rotation skipped)."""
    m = d[0]
    cx = link[0, 3] + link[0, 0] * d[1] + link[0, 1] * d[2] + link[0, 2] * d[3]
    cy = link[1, 3] + link[1, 0] * d[1] + link[1, 1] * d[2] + link[1, 2] * d[3]
    cz = link[2, 3] + link[2, 0] * d[1] + link[2, 1] * d[2] + link[2, 2] * d[3]
    if d[14] == 1.0:
        for a in range(3):
            for b in range(3):
                sc[6 * a + b] = d[4 + 3 * a + b]
    else:
        for a in range(3):  # T = R I, then T R^T
            for l in range(3):
                sc[6 * a + 3 + l] = link[a, 0] * d[4 + l] + link[a, 1] * d[7 + l] + link[a, 2] * d[10 + l]
        for a in range(3):
            for b in range(3):
                sc[6 * a + b] = sc[6 * a + 3] * link[b, 0] + sc[6 * a + 4] * link[b, 1] + sc[6 * a + 5] * link[b, 2]
    cc = cx * cx + cy * cy + cz * cz
    sc[0] += m * (cc - cx * cx)
    sc[7] += m * (cc - cy * cy)
    sc[14] += m * (cc - cz * cz)
    sc[1] -= m * cx * cy
    sc[2] -= m * cx * cz
    sc[6] -= m * cy * cx
    sc[8] -= m * cy * cz
    sc[12] -= m * cz * cx
    sc[13] -= m * cz * cy
    sc[3], sc[4], sc[5] = 0.0, -m * cz, m * cy
    sc[9], sc[10], sc[11] = m * cz, 0.0, -m * cx
    sc[15], sc[16], sc[17] = -m * cy, m * cx, 0.0
    for a in range(3):
        for b in range(3):
            sc[6 * (3 + a) + b] = sc[6 * b + 3 + a]
            sc[6 * (3 + a) + 3 + b] = m if a == b else 0.0


def dynamics_table(m: pin.Model, armature) -> np.ndarray:
    """(7, 15) per joint: mass, lever (3), rotational inertia (9), armature, and 1 where the
    inertia is isotropic (the kernel then skips its rotation), from a chain's model.

    The kernel's ABA takes each joint frame as world-parallel at q = 0 at the joint's axis point,
    as ``controller.urdf`` writes them; checked here."""
    out = np.zeros((N, 15))
    for i in range(1, N + 1):
        rot = m.jointPlacements[i].rotation
        if np.abs(rot - np.eye(3)).max() > 1e-12:
            raise ValueError(f"joint {i} of {m.name}: a rotated joint placement is not supported by the kernel")
        inertia = m.inertias[i]
        out[i - 1, 0] = inertia.mass
        out[i - 1, 1:4] = inertia.lever
        out[i - 1, 4:13] = np.asarray(inertia.inertia).ravel()
        out[i - 1, 13] = armature[i - 1]
        inertia3 = np.asarray(inertia.inertia)
        out[i - 1, 14] = float(np.array_equal(inertia3, inertia3[0, 0] * np.eye(3)))
    return out
