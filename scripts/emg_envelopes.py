"""Section 6.1.1's cascade on real surface EMG: the pyomeca box lift (Delsys Trigno, 2 kHz;
tests/data/mocap/markers_analogs.c3d). Draws each muscle's raw signal, its envelope normalised by
its largest half-second (the recording holds no MVC trial) and its activation for A = 0.5, and
prints the channel check and the figures quoted in docs/emg.md.
Run: python scripts/emg_envelopes.py [--out docs/img/emg-envelopes.png]
"""

import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controller.emg import activation as A
from server.storage.mocap import read_c3d_analogs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
C3D = os.path.join(ROOT, "tests", "data", "mocap", "markers_analogs.c3d")
MUSCLES = ["Delt_ant", "Delt_med", "Delt_post", "Biceps", "Triceps", "Pec"]
SHAPE_A = 0.5


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "img", "emg-envelopes.png"))
    args = ap.parse_args()
    rate, names, volts = read_c3d_analogs(C3D)
    checks = A.check_channels(volts, rate, names)
    rate, names, emg = read_c3d_analogs(C3D, MUSCLES)
    mvc = A.mvc_from_effort(emg, rate)
    u = A.envelope(emg, rate, mvc)
    a = A.activation(emg, rate, mvc, SHAPE_A)
    t = np.arange(len(emg)) / rate
    fig, axes = plt.subplots(len(MUSCLES), 1, figsize=(9, 1.6 * len(MUSCLES)), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t, emg[:, k] / np.abs(emg[:, k]).max(), color="#bbbbbb", lw=0.4, label="raw (scaled to its peak)")
        ax.plot(t, u[:, k], color="#222222", lw=1.2, label="envelope u / MVC")
        ax.plot(t, a[:, k], color="#c0392b", lw=1.2, label=f"activation, A = {SHAPE_A:g}")
        ax.set_ylim(-1.05, 1.05)
        ax.set_ylabel(names[k].split(".")[0], fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, loc="lower right", ncol=3)
    axes[-1].set_xlabel("time (s)", fontsize=8)
    fig.suptitle("Section 6.1.1 on real EMG (pyomeca box lift, Delsys 2 kHz)", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(json.dumps({
        "figure": os.path.relpath(args.out, ROOT), "muscles": names,
        "mvc_uv": [round(1e6 * m, 1) for m in mvc],
        "envelope_min": round(float(u.min()), 4), "envelope_below_zero_fraction": round(float(np.mean(u < 0)), 4),
        "activation_min": float(a.min()), "activation_max": float(a.max()),
        "channels_checked": len(checks), "channels_failing": {c["channel"]: c["problems"] for c in checks if not c["ok"]},
    }, indent=1))


if __name__ == "__main__":
    main()
