"""``torchsil <command>`` (also ``python -m torchsil <command>``): one entry point for the whole pipeline.

    torchsil train  [--train A.bvh B.bvh --val V.bvh --test T.bvh --out runs/mine ...]   # model.pt, report, plots
    torchsil export --model runs/default/model.pt --out exports/default                  # ONNX graphs + meta.json
    torchsil track  --model runs/default/model.pt --video walk.mp4 --out walk.bvh        # BVH + .npz + .csv
    torchsil track  --onnx exports/default --masks masks/ --out walk.bvh                 # no torch needed

Each command lives in its own module (``torchsil.cli.<command>``) with ``register(subparsers)`` and
``run(args) -> int``; :data:`COMMANDS` lists them (``track`` reads its input with ``track_input`` and writes with
``track_output``; ``_common`` holds the checks every command shares). The modules import nothing heavy at import
time (torch is imported inside ``run`` where needed), so ``torchsil track --onnx`` runs on the deployment install,
which has no torch.

Errors a user can cause print one line ``torchsil <command>: error: ...`` and exit with status 2; Ctrl-C prints
one line and exits with 130 (128 + SIGINT, the shell's convention); a bug still shows its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType
from typing import Sequence

from torchsil.cli._common import EXIT_USAGE, CLIError

__all__ = ["main", "build_parser", "COMMANDS", "CLIError", "EXIT_USAGE", "EXIT_INTERRUPTED"]

EXIT_INTERRUPTED = 130  # Ctrl-C: 128 + SIGINT

COMMANDS = ("train", "export", "track", "segment")  # one module torchsil/cli/<name>.py each


class UsageError(Exception):
    """A malformed command line (unknown flag, bad value): reported on one line like every user error."""

    def __init__(self, prog: str, message: str):
        super().__init__(message)
        self.prog = prog


class OneLineParser(argparse.ArgumentParser):
    """``argparse`` whose usage errors become :class:`UsageError` (one line from :func:`main`, exit status 2)
    instead of the usage block and ``SystemExit``; ``--help`` is unchanged."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(self.prog, message)


def _command_module(name: str) -> ModuleType:
    return importlib.import_module(f"{__name__}.{name}")


def build_parser() -> argparse.ArgumentParser:
    """The ``torchsil`` parser with one subparser per entry of :data:`COMMANDS`."""
    parser = OneLineParser(prog="torchsil", description="3D human pose tracking from silhouettes "
                                     "(Agarwal & Triggs, ICML 2004).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(COMMANDS) + "}")
    for name in COMMANDS:
        try:
            _command_module(name).register(sub)
        except ImportError as err:  # e.g. `train` on the deployment install (no torch): say so when it is used
            stub = sub.add_parser(name, help=f"(unavailable here: {err})", add_help=False)
            stub.set_defaults(_unavailable=f"'{name}' needs a package that is not installed here ({err}); "
                                           f"install torchsil[train]")
    return parser


def fail(command: str, msg: str) -> int:
    """Print ``torchsil <command>: error: <msg>`` (one line) and return the usage exit status."""
    msg = " ".join(str(msg).split())  # one line, whatever the message held
    print(f"torchsil {command}: error: {msg}", file=sys.stderr, flush=True)
    return EXIT_USAGE


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``torchsil`` / ``python -m torchsil``; returns the exit status (0 ok, 2 bad input or usage)."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
    except UsageError as err:
        msg = " ".join(str(err).split())
        print(f"{err.prog}: error: {msg} (see '{err.prog} --help')", file=sys.stderr, flush=True)
        return EXIT_USAGE
    if getattr(args, "_unavailable", None):
        return fail(args.command, args._unavailable)
    if extra:
        return fail(args.command, f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(_command_module(args.command).run(args))
    except CLIError as err:
        return fail(args.command, str(err))
    except KeyboardInterrupt:  # Ctrl-C: every output is written as one set, so nothing half-written is left
        print(f"torchsil {args.command}: interrupted; the earlier outputs are unchanged", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
