"""The ``exo-clinic`` commands that reproduce the dissertation's experiments (headless, simulated
time) and identify the device's gravity model (the mock's, or the real one's): their handlers and
their parsers."""

from __future__ import annotations

import json
from pathlib import Path

from controller import model, validate
from server.app.cli import EXIT_OK, _print


def _cmd_experiment(args) -> int:
    if args.name == "swivel-mocap":
        from protocols import swivel_mocap as ex

        result = ex.run()
    elif args.name == "chapter4":
        from protocols import chapter4 as ex

        subjects = tuple(int(validate.integer(v, "--subjects", 1, 6)) for v in args.subjects.split(",")) \
            if args.subjects else ex.SUBJECTS
        targets = tuple(args.targets.split(",")) if args.targets else None
        result = ex.run(subjects, repetitions=4 if args.repetitions is None else args.repetitions, seed=args.seed,
                        targets=targets, data_dir=args.out)
    else:
        from protocols import emg_experiment as ex

        patients = tuple(args.patients.split(",")) if args.patients else ex.PATIENTS
        result = ex.run(patients, repetitions=25 if args.repetitions is None else args.repetitions, seed=args.seed,
                        evaluations=args.evaluations,
                        data_dir=args.out)
    print(json.dumps(result) if args.json else ex.table(result))
    return EXIT_OK


def _cmd_identify_gravity(args) -> int:
    from controller.errors import InputError
    from controller.gravity import fit_document

    if args.device == "can":
        if not args.device_config:
            raise InputError("--device-config", "is missing", "the CAN device configuration (TOML) serve uses")
        if args.exact:
            raise InputError("--exact", "is for the mock device", "use it with --device mock")
        from server.app import identify
        from server.devices.can.config import read_config

        if "right" in read_config(args.device_config):  # checked before any process starts (exit 2)
            raise InputError("--device-config", "describes two arms", "one arm's configuration: identify each arm alone")
        side, fit = identify.identify_can(args.device_config, validate.integer(args.poses, "--poses", 8, 500), args.seed,
                                    args.data, say=lambda m: print(m, flush=True))
        out = {"rank": fit.rank, "n_poses": fit.n_poses, "params": [round(float(x), 6) for x in fit.params]}
        if args.out:
            doc = fit_document({side: fit}, f"identified on the device ({args.poses} held poses, seed {args.seed})")
            Path(args.out).write_text(json.dumps(doc, indent=1), encoding="utf-8")
            out["out"] = args.out
        _print(out, args.json, f"gravity identified from {out['n_poses']} held poses (rank {out['rank']} of 28)"
               + (f"\n  wrote {args.out} (exo-clinic serve --gravity-fit {args.out})" if args.out else ""))
        return EXIT_OK
    from server.sim import gravity_id

    err = None if args.exact else True
    result = gravity_id.identify_mock(args.poses, args.seed, args.side, model_error=err)
    out = gravity_id.summary(result)
    if args.out:
        doc = fit_document({args.side: result["fit"]}, f"identified on the mock device ({args.poses} held poses, "
                           f"seed {args.seed}{', exact model' if args.exact else ', default model error'})")
        Path(args.out).write_text(json.dumps(doc, indent=1), encoding="utf-8")
        out["out"] = args.out
    rms = lambda v: ", ".join(f"{x:.3f}" for x in v)  # noqa: E731
    _print(out, args.json, f"gravity identified from {out['n_poses']} held poses (rank {out['rank']} of 28)\n"
           f"  RMS torque error against the mock's own model, joints 1-7 (N m): {rms(out['rms_fit_nm'])}\n"
           f"  table A.3's, for comparison: {rms(out['rms_table_nm'])}"
           + (f"\n  wrote {args.out} (exo-clinic serve --gravity-fit {args.out})" if args.out else ""))
    return EXIT_OK


def add_parsers(sub) -> None:
    """``experiment`` and ``identify-gravity`` on the ``exo-clinic`` parser's subcommands."""
    ex = sub.add_parser("experiment", help="reproduce one of the dissertation's experiments (headless)")
    ex.add_argument("name", choices=["chapter4", "swivel-mocap", "emg-reach"],
                    help="chapter4: chapter 4's peg-in-hole on the virtual cohort of table 4.1 (tables 4.2-4.5); "
                         "swivel-mocap: chapter 5's swivel estimation on the real recordings (table 5.1); "
                         "emg-reach: chapter 6's experiment on the mock's patients (tables 6.2-6.5)")
    ex.add_argument("--patients", help="emg-reach: virtual patients, comma-separated (default all five)")
    ex.add_argument("--subjects", help="chapter4: subjects of table 4.1, comma-separated (default 1-6)")
    ex.add_argument("--targets", help="chapter4: targets, comma-separated (default all six)")
    ex.add_argument("--repetitions", type=int, help="repetitions (default 4 for chapter4, as in 4.2; 25 for "
                                                    "emg-reach, as in 6.2.3)")
    ex.add_argument("--evaluations", type=int, help="emg-reach: the good fit's evaluations (default the default method's)")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--out", help="chapter4, emg-reach: keep each subject's store and recordings in OUT/SUBJECT")
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(func=_cmd_experiment)

    gi = sub.add_parser("identify-gravity", help="identify the device's gravity model from held poses (docs/mock-device.md)")
    gi.add_argument("--device", choices=["mock", "can"], default="mock",
                    help="mock (default: simulated, compared with the mock's own model) or can (the real device)")
    gi.add_argument("--device-config", help="with --device can: the CAN device configuration (TOML) serve uses")
    gi.add_argument("--poses", type=int, default=30, help="held poses (default 30; 8 .. 500)")
    gi.add_argument("--seed", type=int, default=0, help="which poses")
    gi.add_argument("--side", choices=model.SIDES, default="right")
    gi.add_argument("--exact", action="store_true", help="the mock without its model error (docs/mock-device.md)")
    gi.add_argument("--out", help="write the fit here (JSON), for serve --gravity-fit")
    gi.add_argument("--json", action="store_true")
    gi.set_defaults(func=_cmd_identify_gravity)
