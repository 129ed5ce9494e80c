"""Extract the muscle-path geometry of the seven chapter-6 muscles from the DAS4 OpenSim model.

Writes controller/emg/das4_paths.json, which controller/emg/paths.py reads: the shoulder girdle
and arm's joints (thorax to radius), each muscle element's path points and its wrap objects,
and each element's published maximal force and lengths (starting values for a fit). Run:

    python scripts/das4_geometry.py ../shared/data/muscles/das4_v4.osim

The model is the Delft/DAS (Dynamic Arm Simulator) upper-limb model, DAS4 v4, MIT licence
(../shared/data/muscles/das4_LICENSE_MIT.txt); the licence text is copied into the JSON.
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "controller" / "emg" / "das4_paths.json"
CHAIN = ("sc1", "sc2", "sc3", "ac1", "ac2", "ac3", "gh1", "gh2", "gh3", "hu", "ur")
# The seven muscles of section 6.2.1 and the DAS4 elements that make each (docs/emg.md). The
# deltoid's scapular elements are split by origin: 8-11 sit on the acromion (within 3 cm behind
# the shoulder centre), 1-7 along the scapular spine.
GROUPS = {
    "biceps": ("bic_l", "bic_b_1", "bic_b_2"),
    "triceps": ("tric_long_1", "tric_long_2", "tric_long_3", "tric_long_4", "tric_lat_1", "tric_lat_2",
                "tric_lat_3", "tric_lat_4", "tric_lat_5", "tric_med_1", "tric_med_2", "tric_med_3",
                "tric_med_4", "tric_med_5"),
    "pect_sternal": tuple(f"pect_maj_t_{i}" for i in range(1, 7)),
    "pect_clavicular": ("pect_maj_c_1", "pect_maj_c_2"),
    "delt_clavicular": tuple(f"delt_clav_{i}" for i in range(1, 5)),
    "delt_acromial": ("delt_scap_8", "delt_scap_9", "delt_scap10", "delt_scap11"),
    "delt_scapular": tuple(f"delt_scap_{i}" for i in range(1, 8)),
}


def _vec(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def main(osim_path: str) -> None:
    root = ET.parse(osim_path).getroot()
    joints = {j.get("name"): j for j in root.iter("CustomJoint")}
    chain = []
    for name in CHAIN:
        j = joints[name]
        frames = {f.get("name"): f for f in j.find("frames")}
        parent = frames[j.findtext("socket_parent_frame").strip()]
        child = frames[j.findtext("socket_child_frame").strip()]
        if any(v != 0.0 for v in _vec(child.findtext("translation")) + _vec(child.findtext("orientation"))):
            raise SystemExit(f"{name}: a child offset frame is not the body frame; paths.py assumes it is")
        moving = [ta for ta in j.find("SpatialTransform") if (ta.findtext("coordinates") or "").strip()]
        if len(moving) != 1 or not moving[0].get("name").startswith("rotation"):
            raise SystemExit(f"{name}: expected one rotation driven by one coordinate")
        ta = moving[0]
        if _vec(ta.find("LinearFunction").findtext("coefficients")) != [1.0, 0.0]:
            raise SystemExit(f"{name}: the coordinate's function is not the identity")
        coord = j.find("coordinates").find("Coordinate")
        chain.append({
            "joint": name, "parent": parent.findtext("socket_parent").split("/")[-1],
            "child": child.findtext("socket_parent").split("/")[-1],
            "translation_m": _vec(parent.findtext("translation")),
            "orientation_xyz_rad": _vec(parent.findtext("orientation")),
            "axis": _vec(ta.findtext("axis")), "coordinate": coord.get("name"),
            "default_rad": float(coord.findtext("default_value")),
            "range_rad": _vec(coord.findtext("range")),
        })
    wraps = {}
    for kind in ("WrapSphere", "WrapCylinder"):
        for body in root.iter("Body"):
            for w in body.iter(kind):
                wraps[w.get("name")] = {
                    "type": kind, "body": body.get("name"),
                    "rotation_xyz_rad": _vec(w.findtext("xyz_body_rotation")),
                    "translation_m": _vec(w.findtext("translation")),
                    "quadrant": w.findtext("quadrant").strip(), "radius_m": float(w.findtext("radius")),
                    "length_m": float(w.findtext("length")) if w.find("length") is not None else None}
    muscles = {m.get("name"): m for m in root.iter("Schutte1993Muscle_Deprecated")}
    elements, used = {}, set()
    for group in GROUPS.values():
        for name in group:
            m = muscles[name]
            path = m.find("GeometryPath")
            points = []
            for p in path.find("PathPointSet").find("objects"):
                if p.tag != "PathPoint":
                    raise SystemExit(f"{name}: {p.tag} is not supported (fixed path points only)")
                points.append({"body": p.findtext("socket_parent_frame").split("/")[-1],
                               "location_m": _vec(p.findtext("location"))})
            wrap_names = [w.findtext("wrap_object").strip() for w in path.find("PathWrapSet").find("objects")]
            for w in path.find("PathWrapSet").find("objects"):
                if _vec(w.findtext("range") or "-1 -1") != [-1.0, -1.0]:
                    raise SystemExit(f"{name}: a wrap range is set; paths.py wraps over the whole path")
            used.update(wrap_names)
            elements[name] = {"points": points, "wraps": wrap_names,
                              "max_isometric_force_n": float(m.findtext("max_isometric_force")),
                              "optimal_fiber_length_m": float(m.findtext("optimal_fiber_length")),
                              "tendon_slack_length_m": float(m.findtext("tendon_slack_length"))}
    licence = (Path(osim_path).parent / "das4_LICENSE_MIT.txt").read_text()
    out = {"source": "DAS4 v4 OpenSim model (das4_v4.osim), extracted by scripts/das4_geometry.py",
           "licence": licence, "chain": chain, "wraps": {k: wraps[k] for k in sorted(used)},
           "groups": {k: list(v) for k, v in GROUPS.items()}, "elements": elements}
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {OUT} ({len(elements)} elements, {len(used)} wrap objects)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/muscles/das4_v4.osim")
