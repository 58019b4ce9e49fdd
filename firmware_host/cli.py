"""The `wirearm` command: one sub-command per module in `firmware_host.commands`.

Each command module has `register(subparsers)`, which adds its parser and sets `func`, a
callable `(args) -> int`. Errors a user can cause (bad numbers, a bad config, an unreachable
target, a bus that cannot be opened) print one line and exit non-zero; a traceback is a bug.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from firmware_host.errors import UserError

# Order is the order of `wirearm --help`.
COMMAND_MODULES: tuple[str, ...] = (
    "firmware_host.commands.demo",
    "firmware_host.commands.calibrate",
    "firmware_host.commands.run",
    "firmware_host.commands.check",
    "firmware_host.commands.jog",
    "firmware_host.commands.model",
    "firmware_host.commands.monitor",
    "firmware_host.commands.paper",
    "firmware_host.commands.plot",
    "firmware_host.commands.sim",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wirearm",
        description="Controller, CAN tools and simulated plant for a wire-driven flexible arm.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Imported here so that every package's error family is known without import cycles.
    from controller.errors import ControllerError

    try:
        status: int = args.func(args)
    except (UserError, ControllerError, ValueError, OSError) as err:
        print(f"wirearm {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"wirearm {args.command}: interrupted", file=sys.stderr)
        return 130
    return status


if __name__ == "__main__":
    sys.exit(main())
