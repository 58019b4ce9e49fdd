"""`wirearm plot LOG [--out PNG]`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from firmware_host.apps.plot import plot_telemetry
from firmware_host.errors import UserError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("plot", help="draw a telemetry log (CSV or MCAP) to a PNG")
    parser.add_argument("log", type=Path, help="telemetry CSV or MCAP written by run or demo")
    parser.add_argument("--out", type=Path, help="PNG path (default: LOG with .png)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.log.is_file():
        raise UserError(f"no telemetry log at {args.log}")
    out = plot_telemetry(args.log, args.out or args.log.with_suffix(".png"))
    print(out)
    return 0
