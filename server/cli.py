"""The ``exo-clinic`` command line.

Exit codes: 0 success, 1 runtime failure (device, store, recording), 2 bad usage or input
(argparse's own convention), 3 refused for safety (a fault that needs a deliberate reset).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from controller import model
from controller.errors import ExoError, InputError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_SAFETY = 0, 1, 2, 3


def _cmd_model(args) -> int:
    a = model.arm(args.side)
    info = {
        "side": a.side,
        "upper_length_m": a.upper_length_m,
        "lower_length_m": a.lower_length_m,
        "axes": a.axes.round(6).tolist(),
        "joint_limits_deg": np.degrees(a.joint_limits_rad).round(3).tolist(),
        "link_mass_kg": a.link_mass_kg.tolist(),
        "frames_at_zero_m": {k: v[1][:3, 3].round(4).tolist() for k, v in a.frames0.items()},
    }
    if args.json:
        print(json.dumps(info))
    else:
        print(f"EXO-UL7 {a.side} arm: U = {a.upper_length_m} m, L = {a.lower_length_m} m")
        for k, (lo, hi) in enumerate(info["joint_limits_deg"], start=1):
            print(f"  joint {k}: axis {info['axes'][k - 1]}, limits {lo:g} .. {hi:g} deg, "
                  f"link mass {a.link_mass_kg[k - 1]} kg")
        for name, xyz in info["frames_at_zero_m"].items():
            print(f"  {name:15s} at q = 0: {xyz} m")
    return EXIT_OK


def _cmd_urdf(args) -> int:
    from controller.urdf import urdf_text

    text = urdf_text(model.arm(args.side))
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="exo-clinic", description="EXO-UL7 clinic platform")
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("model", help="print the device model of one arm")
    m.add_argument("--side", choices=model.SIDES, default="right")
    m.add_argument("--json", action="store_true", help="print JSON")
    m.set_defaults(func=_cmd_model)
    u = sub.add_parser("urdf", help="export one arm as URDF")
    u.add_argument("--side", choices=model.SIDES, default="right")
    u.add_argument("--out", help="file to write (default: standard output)")
    u.set_defaults(func=_cmd_urdf)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ExoError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main", "build_parser"]
