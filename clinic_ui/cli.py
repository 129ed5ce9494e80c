"""The `exo-clinic` command: server.app.cli's commands, with `serve` starting the browser UI.
(server/ never imports clinic_ui; this module hands it the UI.)"""

from __future__ import annotations

import sys

from clinic_ui.app import ClinicUI, UiError, port_is_free
from server.app import cli


def ui_factory(args):
    if not port_is_free(args.host, args.port):
        raise UiError(f"port {args.port} on {args.host} is in use: stop what uses it or choose another with "
                      "--port (the clinic never moves to another port on its own)")
    ClinicUI.preload()  # before the server and its loop start
    return lambda server: ClinicUI(server, host=args.host, port=args.port,
                                   allowed_origins=tuple(getattr(args, "allow_origin", ()) or ()))


def main(argv=None) -> int:
    return cli.main(argv, ui_factory=ui_factory)


if __name__ == "__main__":
    sys.exit(main())
