"""A per-patient swivel predictor, beyond the dissertation: fitted on the patient's own recorded
reaches, it picks by blocked cross-validation the model that best predicts the reaches it has not
seen, among

- ``constant``: the calibration's circular mean (a patient who keeps the elbow where it is);
- ``mouth``: the mouth rule (eq. 5.22-5.24) with the patient's fitted mouth point (eq. 5.30);
- ``mouth+offset``: the rule and a constant offset (the elbow habitually higher or lower);
- ``linear``: a ridge regression on the hand's position relative to the shoulder (clipped to the
  box of the calibration's positions: outside it the model does not extrapolate);
- ``mouth+linear``: the rule corrected by that regression;
- ``elbow-low+offset``, ``elbow-low+linear``: the swivel that puts the elbow lowest (the elbow
  toward ``vertical``'s opposite: the least effort against gravity), with an offset or the
  regression (only when the fit is given the ``vertical``);

the ridge weight chosen the same way. The folds are contiguous blocks of the calibration in time,
so that the score says how the model does on a part of the movement it was not fitted on, not on
the neighbours of its training samples. The score (mean absolute error, rad) is stored with the
fit. docs/swivel.md gives the figures on real motion.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from controller import jit
from controller.errors import InputError
from controller.swivel.angle import broadcast_points, measured, swivel_kernel
from controller.swivel.mouth import fit_mouth_point, wrap

KINDS = ("constant", "mouth", "mouth+offset", "linear", "mouth+linear", "elbow-low+offset", "elbow-low+linear")
RIDGE = (1e-3, 1e-2, 1e-1)  # ridge weights tried (per sample, on positions in arm lengths)
FOLDS = 5
MIN_POSES = 20  # fewer calibration poses than this cannot be cross-validated in 5 blocks


# ``Predictor.packed``: base rule (0 none, 1 mouth, 2 elbow low), mouth (3), vertical (3), offset,
# coef (4), scale, box lo (3), box hi (3)
N_PACKED = 19
_BASE_CODE = {"mouth": 1.0, "elbow-low": 2.0}


@jit.kernel
def predict_kernel(m, sx, sy, sz, wx, wy, wz, ux, uy, uz) -> float:
    """One pose's predicted swivel (rad) from a packed predictor ``m`` (N_PACKED,): the base rule
    (eq. 1.10's angle of P_s + P_w - P_m for the mouth rule, of the point below the shoulder for
    the elbow-low one), plus the offset and the regression on the hand's clipped position."""
    base = 0.0
    if m[0] == 1.0:
        base = swivel_kernel(sx, sy, sz, sx + wx - m[1], sy + wy - m[2], sz + wz - m[3], wx, wy, wz, ux, uy, uz)
    elif m[0] == 2.0:
        base = swivel_kernel(sx, sy, sz, sx - m[4], sy - m[5], sz - m[6], wx, wy, wz, ux, uy, uz)
        if not math.isfinite(base):  # the arm hanging exactly plumb: no preference
            base = 0.0
    h = (wx - sx, wy - sy, wz - sz)
    x = m[8]
    for k in range(3):
        x += m[9 + k] * min(m[16 + k], max(m[13 + k], h[k] / m[12]))
    phi = base + m[7] + x
    return math.atan2(math.sin(phi), math.cos(phi))


@jit.kernel
def _predict_many(m, s, w, u, out) -> None:
    for i in range(out.shape[0]):
        out[i] = predict_kernel(m, s[i, 0], s[i, 1], s[i, 2], w[i, 0], w[i, 1], w[i, 2], u[i, 0], u[i, 1], u[i, 2])


def circular_mean(angle_rad: np.ndarray) -> float:
    return float(np.angle(np.mean(np.exp(1j * np.asarray(angle_rad)))))


@dataclass(frozen=True)
class Predictor:
    """A fitted swivel model (module docstring). ``coef`` (4,) weighs [1, hand - shoulder] with
    the hand's position in units of ``scale_m`` (the arm's length); ``score_rad`` is its blocked
    cross-validated mean absolute error on the calibration, ``kind`` which model won."""

    kind: str
    mouth_m: tuple | None
    offset_rad: float
    coef: tuple
    scale_m: float
    box: tuple  # (lo, hi): the calibration's hand positions (arm lengths); the regression never extrapolates past them
    vertical: tuple | None  # up against gravity, in the calibration's frame (the elbow-low rule's)
    score_rad: float
    poses: int
    scores_rad: dict  # every candidate's cross-validated error, for the record

    def predict(self, shoulder, wrist, up) -> np.ndarray:
        """The predicted swivel (N,) rad; arguments (N, 3) or (3,) in the calibration's frame."""
        s, w, u = broadcast_points(shoulder=shoulder, wrist=wrist, up=up)
        out = np.empty(len(s))
        _predict_many(self.packed(), s, w, u, out)
        return out

    def packed(self) -> np.ndarray:
        """The predictor as N_PACKED numbers, for ``predict_kernel`` (the swivel-admittance mode's
        per-tick prediction, and ``predict``)."""
        m = np.zeros(N_PACKED)
        m[0] = next((c for k, c in _BASE_CODE.items() if self.kind.startswith(k)), 0.0)
        if self.mouth_m is not None:
            m[1:4] = self.mouth_m
        if self.vertical is not None:
            m[4:7] = self.vertical
        m[7], m[8:12], m[12] = self.offset_rad, self.coef, self.scale_m
        m[13:16], m[16:19] = self.box
        return m

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mouth_m"] = None if self.mouth_m is None else list(self.mouth_m)
        d["coef"] = list(self.coef)
        d["box"] = [list(self.box[0]), list(self.box[1])]
        d["vertical"] = None if self.vertical is None else list(self.vertical)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Predictor:
        try:
            kind = str(d["kind"])
            if kind not in KINDS:
                raise InputError("kind", f"is {kind!r}", ", ".join(KINDS))
            mouth = None if d.get("mouth_m") is None else tuple(float(x) for x in d["mouth_m"])
            coef = tuple(float(x) for x in d["coef"])
            if len(coef) != 4 or (mouth is not None and len(mouth) != 3):
                raise InputError("coef", f"has {len(coef)} terms", "4 terms and a 3-vector mouth point")
            box = tuple(tuple(float(x) for x in d["box"][i]) for i in (0, 1))
            if any(len(b) != 3 for b in box):
                raise InputError("box", f"is {d['box']!r}", "two 3-vectors")
            vertical = None if d.get("vertical") is None else tuple(float(x) for x in d["vertical"])
            return cls(kind, mouth, float(d["offset_rad"]), coef, float(d["scale_m"]), box, vertical,
                       float(d["score_rad"]),
                       int(d["poses"]), {str(k): float(v) for k, v in dict(d.get("scores_rad", {})).items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError("swivel fit", f"is not a stored predictor ({exc})", "a dict from Predictor.to_dict") from None


def _base(kind: str, s, w, u, mouth, vertical) -> np.ndarray:
    """The rule a kind corrects (the mouth rule, the elbow-low swivel, or zeros), by the same
    kernel as ``Predictor.predict``: a packed predictor with no offset and no regression."""
    m = np.zeros(N_PACKED)
    m[0] = next((c for k, c in _BASE_CODE.items() if kind.startswith(k)), 0.0)
    if mouth is not None:
        m[1:4] = mouth
    if vertical is not None:
        m[4:7] = vertical
    m[12], m[13:16], m[16:19] = 1.0, -1e9, 1e9
    out = np.empty(len(s))
    _predict_many(m, np.ascontiguousarray(s), np.ascontiguousarray(w), np.ascontiguousarray(u), out)
    return out


def _fit_one(kind: str, ridge: float, s, w, u, phi, scale: float, mouth, vertical) -> Predictor:
    n = len(phi)
    resid = wrap(phi - _base(kind, s, w, u, mouth, vertical))
    offset, coef = 0.0, np.zeros(4)
    hand = (w - s) / scale
    box = (tuple(float(v) for v in hand.min(axis=0)), tuple(float(v) for v in hand.max(axis=0)))
    if kind == "constant" or kind.endswith("+offset"):
        offset = circular_mean(resid)
    elif kind.endswith("linear"):
        offset = circular_mean(resid)
        x = np.column_stack([np.ones(n), hand])
        reg = ridge * n * np.diag([0.0, 1.0, 1.0, 1.0])
        coef = np.linalg.solve(x.T @ x + reg, x.T @ wrap(resid - offset))
    return Predictor(kind, None if not kind.startswith("mouth") else tuple(float(v) for v in mouth), offset,
                     tuple(float(c) for c in coef), scale, box,
                     None if not kind.startswith("elbow-low") else tuple(float(v) for v in vertical), math.nan, n, {})


def _candidates(vertical):
    for kind in KINDS:
        if kind.startswith("elbow-low") and vertical is None:
            continue
        for ridge in (RIDGE if kind.endswith("linear") else (0.0,)):
            yield kind, ridge


def fit_predictor(shoulder, elbow, wrist, up, mouth=None, vertical=None) -> Predictor:
    """Fit the per-patient predictor on calibration poses (each (N, 3) or (3,), one trunk-fixed
    frame, in time order): every candidate of the module docstring is scored by leaving out each
    of 5 contiguous blocks in turn; the best is refitted on all poses. ``mouth`` (3,) m fixes the
    mouth point instead of fitting it (eq. 5.30) in each fold; ``vertical`` (3,), up against
    gravity in the same frame, adds the elbow-low candidates. Poses with an undefined swivel
    (straight elbow) are left out."""
    s, e, w, u = broadcast_points(shoulder=shoulder, elbow=elbow, wrist=wrist, up=up)
    phi = measured(s, e, w, u)
    keep = np.isfinite(phi)
    if keep.sum() < MIN_POSES:
        raise InputError("elbow", f"gives {int(keep.sum())} calibration poses with a defined swivel",
                         f"at least {MIN_POSES} poses with a bent elbow")
    s, e, w, u, phi = s[keep], e[keep], w[keep], u[keep], phi[keep]
    scale = float(np.mean(np.linalg.norm(e - s, axis=1) + np.linalg.norm(w - e, axis=1)))
    fixed = None if mouth is None else broadcast_points(mouth=mouth)[0][0]
    if vertical is not None:
        vertical = broadcast_points(vertical=vertical)[0][0]
        vertical = vertical / np.linalg.norm(vertical)

    def mouth_for(idx):
        return fixed if fixed is not None else fit_mouth_point(s[idx], e[idx], w[idx], u[idx], grid=7).point_m

    blocks = np.array_split(np.arange(len(phi)), FOLDS)
    errors = {c: [] for c in _candidates(vertical)}
    for b in blocks:
        train = np.setdiff1d(np.arange(len(phi)), b)
        m = mouth_for(train)
        for (kind, ridge), errs in errors.items():
            p = _fit_one(kind, ridge, s[train], w[train], u[train], phi[train], scale, m, vertical)
            errs.extend(np.abs(wrap(phi[b] - p.predict(s[b], w[b], u[b]))))
    scores = {c: float(np.mean(v)) for c, v in errors.items()}
    kind, ridge = min(scores, key=scores.get)
    best = _fit_one(kind, ridge, s, w, u, phi, scale, mouth_for(np.arange(len(phi))), vertical)
    named = {(k if r == 0.0 else f"{k} (ridge {r:g})"): round(v, 6) for (k, r), v in scores.items()}
    return Predictor(best.kind, best.mouth_m, best.offset_rad, best.coef, scale, best.box, best.vertical,
                     scores[(kind, ridge)], len(phi), named)


@jit.warms
def _warm() -> None:
    p = Predictor("mouth+linear", (-0.17, 0.09, 0.16), 0.0, (0.0, 0.0, 0.0, 0.0), 0.57, ((-1.0,) * 3, (1.0,) * 3), None,
                  0.0, 1, {})
    p.predict((0.0, 0.0, 0.0), (0.2, 0.3, -0.3), (0.7, -0.5, -0.5))
    predict_kernel(p.packed(), 0.0, 0.0, 0.0, 0.2, 0.3, -0.3, 0.7, -0.5, -0.5)
