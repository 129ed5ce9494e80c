"""The motion-capture readers on the real recordings (tests/data/mocap): what each file is known
to hold, frames that are rigid where the body is, and files that are not what they claim."""

from pathlib import Path

import ezc3d
import numpy as np
import pytest

from controller.errors import InputError
from server.storage import mocap as M

DATA = Path(__file__).resolve().parents[1] / "data" / "mocap"
BVH, C3D = DATA / "137_26.bvh", DATA / "markers_analogs.c3d"


def test_the_cmu_bvh_reads_as_its_skeleton_in_metres_and_its_trunk_frame():
    m = M.read_bvh(BVH, M.CMU_UNIT_M)
    assert m.frames == 1575 and abs(m.rate_hz - 120.0) < 1e-3
    upper = np.linalg.norm(m.points["RightArm"] - m.points["RightForeArm"], axis=1)
    fore = np.linalg.norm(m.points["RightForeArm"] - m.points["RightHand"], axis=1)
    assert np.ptp(upper) < 1e-9 and np.ptp(fore) < 1e-9  # bones are rigid in any frame
    assert 0.27 < upper[0] < 0.33 and 0.17 < fore[0] < 0.30  # an adult's arm in metres (CMU's forearm bone is 0.20 m)
    assert np.allclose(m.points["Spine1"], 0.0, atol=1e-12)  # the trunk frame's origin
    t_pose = m.points["RightHand"][0] - m.points["RightArm"][0]
    assert abs(t_pose[1]) < 0.1 and np.linalg.norm(t_pose) > 0.45  # frame 0: arms out sideways
    assert np.all(m.points["Head"][:, 1] > 0.1)  # the head stays above the trunk's origin, walking or drinking
    # the trunk frame moves with the subject: in it the shoulders hardly move while she walks
    assert np.max(np.ptp(m.points["LeftArm"], axis=0)) < 0.1


def test_the_pyomeca_c3d_reads_in_metres_in_the_isb_thorax_frame():
    m = M.read_c3d(C3D)
    assert m.frames == 580 and m.rate_hz == 100.0
    raw = ezc3d.c3d(str(C3D))["data"]["points"][:3] / 1000.0
    labels = [s.split(":")[-1] for s in ezc3d.c3d(str(C3D))["parameters"]["POINT"]["LABELS"]["value"]]
    a, b = labels.index("EPICl"), labels.index("STYLr")
    lab = np.linalg.norm(raw[:, a] - raw[:, b], axis=0)
    ours = np.linalg.norm(m.points["EPICl"] - m.points["STYLr"], axis=1)
    assert np.nanmax(np.abs(lab - ours)) < 1e-9  # a rigid change of frame
    assert np.allclose(m.points["STER"], 0.0, atol=1e-12)
    acro = np.nanmean(m.points["ACRO_tip"], axis=0)
    assert acro[2] > 0.1 and acro[1] > 0.0  # right arm: the acromion to the right of and above the sternum
    assert np.nanmean(m.points["T1"][:, 0]) < -0.1  # the spine behind
    assert 0 < np.isnan(m.points["STYLu"][:, 0]).sum() < 100  # its gaps are NaN, not zeros


def test_files_that_are_not_what_they_claim_are_refused_with_the_reason(tmp_path):
    cut = tmp_path / "cut.bvh"
    cut.write_text(BVH.read_text()[:200_000])
    with pytest.raises(InputError, match="motion values"):
        M.read_bvh(cut)
    notes = tmp_path / "notes.bvh"
    notes.write_text("these are my notes\n")
    with pytest.raises(InputError, match="HIERARCHY"):
        M.read_bvh(notes)
    with pytest.raises(InputError, match="trunk.*Spine1"):
        M.read_bvh(BVH, trunk="Torso")
    fake = tmp_path / "fake.c3d"
    fake.write_bytes(b"\x00" * 700)
    with pytest.raises(InputError, match="fake.c3d"):
        M.read_c3d(fake)
    with pytest.raises(InputError, match="does not exist"):
        M.read_c3d(tmp_path / "missing.c3d")
    with pytest.raises(InputError, match="trunk_markers.*STER"):
        M.read_c3d(C3D, trunk_markers=("CHEST", "XIPH", "T1", "T10"))
