"""`exo-clinic serve` (split from ``server.app.cli``): the options checked before any process
starts, the loop chosen (``server.app.loop_choice``), the server and its UI run until Ctrl-C or
SIGTERM."""

from __future__ import annotations

import asyncio
import secrets
import signal
from pathlib import Path

from controller.errors import InputError


def read_gravity_fit(path) -> dict | None:
    """side -> parameters from ``serve --gravity-fit FILE`` (None without it), each checked against
    table A.3 before any process starts."""
    if path is None:
        return None
    import json

    from controller import gravity, model

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise InputError("--gravity-fit", f"cannot be read ({e})", "a JSON file from exo-clinic identify-gravity --out")
    fits = gravity.params_from_document(doc, "--gravity-fit")
    return {side: gravity.check_plausible(model.arm(side), p, "--gravity-fit") for side, p in fits.items()}


def cmd_serve(args) -> int:
    """`exo-clinic serve`: check the options, choose the loop, start the server (and the UI the
    caller hands in as ``args.ui_factory``), run until Ctrl-C or SIGTERM."""
    from server.app.clinic import ClinicServer, ServerConfig

    if not args.mock:
        device, options = "can", {"config": args.device_config} if args.device_config else {}
        if args.device_config:  # checked here, before any process starts (exit 2, the key named)
            from server.devices.can.config import read_config

            doc = read_config(args.device_config)
            if "right" in doc:  # both arms: a CanDevice per arm (docs/can.md)
                device, options = "can-pair", doc
    else:
        device, options = ("mock-bilateral" if getattr(args, "bilateral", False) else "mock"), {"patient": args.patient_sim}
    if getattr(args, "bilateral", False):
        if not args.mock:
            raise InputError("--bilateral", "is for the mock device", "use it with --mock")

    if args.sim_speed is not None and not args.mock:
        raise InputError("--sim-speed", "is for the mock device", "use it with --mock")
    if args.sim_speed is not None and not 0.0 <= args.sim_speed <= 100.0:
        raise InputError("--sim-speed", f"is {args.sim_speed}", "0 (as fast as possible) .. 100")
    if args.sim_speed is not None and args.realtime:
        raise InputError("--realtime", "was given with --sim-speed", "one of them")
    from dataclasses import replace

    from server.app import loop_choice as LC

    choice = LC.first_choice(args.mock, args.realtime, args.sim_speed, LC.usable_cpus())
    cfg = ServerConfig(device=device, device_options=options, realtime=choice is None or choice.realtime,
                       rate_hz=args.rate, data_dir=Path(args.data), gravity_params=read_gravity_fit(getattr(args, "gravity_fit", None)))

    # the browser UI is not server's to import: `exo-clinic` (clinic_ui.cli) hands in a factory
    make_ui = args.ui_factory(args) if getattr(args, "ui_factory", None) and not args.no_ui else None
    if make_ui is None and not args.no_ui:
        print("this command has no browser UI: run `exo-clinic serve` (clinic_ui.cli) for it", flush=True)

    async def main():
        nonlocal choice
        server = ClinicServer(cfg)
        print(f"starting the clinic on the {device} device (a first start on this machine compiles the control "
              "kernels: up to a minute; later starts take seconds) ...", flush=True)
        await server.start()
        if choice is None:  # a short warm-up of the real-time loop decides, the device braked meanwhile
            print(f"measuring whether this machine holds the {cfg.rate_hz:g} Hz loop ({LC.WARMUP_S:g} s) ...", flush=True)
            ticks, overruns = await server.measure_rate(LC.WARMUP_S)
            why = LC.judge_warmup(ticks, overruns, LC.WARMUP_S, cfg.rate_hz)
            if why is None:
                choice = LC.LoopChoice(True, None, f"{ticks:,} ticks and {overruns} late in a {LC.WARMUP_S:g} s warm-up")
            else:
                await server.stop()
                if not args.mock:
                    raise LC.CannotHoldRate(f"the device is not started: {why}")
                choice = LC.LoopChoice(False, 1.0, f"{why}. Force the real-time loop with --realtime")
                server = ClinicServer(replace(cfg, realtime=False))
                await server.start()
        if not choice.realtime:
            server.drive(choice.sim_speed)
        server.loop_choice = choice
        print(f"loop: {choice.describe()}", flush=True)
        ui = None
        try:
            if not server.store.therapists():
                if args.mock:
                    password = secrets.token_urlsafe(12)
                    await asyncio.to_thread(server.store.add_therapist, "demo", password, "admin")  # (a slow KDF)
                    print(f"no therapist accounts yet: created 'demo' (admin) with password {password} for this "
                          "mock clinic (add your own with: exo-clinic therapist add NAME)", flush=True)
                else:
                    print("warning: no therapist accounts; only the e-stop works until one is added with "
                          "'exo-clinic therapist add NAME --role admin'", flush=True)
            if make_ui is not None:
                ui = make_ui(server)
                await ui.start()
                if hasattr(ui, "patient_url"):
                    print(f"the patient's screen (read-only, for a display facing the patient): {ui.patient_url()}",
                          flush=True)
                print(f"clinic UI on http://{args.host}:{args.port}  (Ctrl-C to stop)", flush=True)
            else:
                print(f"clinic server running on the {device} device without a UI; data in {args.data} "
                      "(Ctrl-C to stop)", flush=True)
            stop = asyncio.Event()
            try:  # systemd and `timeout` send SIGTERM: stop as cleanly as on Ctrl-C
                asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
            while not stop.is_set():
                try:
                    await asyncio.wait_for(stop.wait(), 1.0)
                except TimeoutError:
                    pass
                snap = server.snapshot()
                if args.verbose and snap:
                    print(f"t {snap.get('t_s', 0):9.2f} s  mode {snap['status'].get('mode')}  "
                          f"faults {[f['code'] for f in snap['status'].get('faults', [])]}", flush=True)
        finally:
            if ui is not None:
                ui.stop()
            await server.stop()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        print("stopped")
    return 0
