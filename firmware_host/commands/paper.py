"""`wirearm paper`: reproduce the paper's figures and compare its Exp. 1 wire length changes.

The table's numbers are in the paper's Eq. 2 labelling (its dL1 is our lower wire) and computed
without joint stops, because the paper's simulation did not enforce them. `--json` keys are a
public contract, documented in docs/model.md and in the command's help.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from controller.config import load_arm_config
from firmware_host.commands.common import add_config_option

DEFAULT_OUT_DIR = Path("out/paper")

JSON_HELP = """\
--json prints one JSON object: wire_spacing_m (d used), stops_enforced (false: the paper's
simulation ignored the stops), labelling ("paper_eq2": dL1 is the lower wire),
tolerance_mm (0.5), figures (list of PNG paths), and rows, a list with one object per row:
case (1-4), paper_t1_n, model_t1_n (T1 we computed at; case 2 appears twice, at 6 N and at
4.5 N), t2_n, paper_dl_mm [dL1, dL2], model_dl_mm [dL1, dL2], residual_mm (ours - paper),
max_abs_residual_mm, within_tolerance (bool), reproducible (false for case 2), note;
shapes_fit: the offline calibration of the shipped Exp. 1 shapes CSV (wirearm calibrate
--from-shapes, no stops, k kept): parameters {name: {value, unit, std}}, residual_rms_before,
residual_rms_after (in units of the measurement noise)."""


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "paper",
        help="reproduce the paper's Figs. 5-10 and its Exp. 1 wire length table",
        description="Write the paper's figures (Figs. 5-10) as PNGs and print the paper's "
                    "Exp. 1 wire length changes next to ours, with residuals.",
        epilog=JSON_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT_DIR, metavar="DIR",
                        help="directory for the PNGs (default: out/paper)")
    add_config_option(parser, "arm", ["--config"])
    parser.add_argument("--json", action="store_true",
                        help="print the table as one JSON object (keys below)")
    parser.set_defaults(func=run_paper)


def run_paper(args: argparse.Namespace) -> int:
    # Imported here: matplotlib costs ~0.5 s and no other command needs it.
    from firmware_host.apps.paper_figures import (
        RESIDUAL_TOLERANCE_MM,
        exp1_length_table,
        format_length_table,
        write_figures,
    )
    from firmware_host.commands.calibrate_shapes import PAPER_FIT, paper_shapes_fit

    arm = load_arm_config(args.arm_config)
    rows = exp1_length_table(arm)
    figures = write_figures(arm, args.out)
    shapes = paper_shapes_fit(arm)
    if args.json:
        document = {
            "wire_spacing_m": arm.wire_spacing_m,
            "stops_enforced": False,
            "labelling": "paper_eq2",
            "tolerance_mm": RESIDUAL_TOLERANCE_MM,
            "figures": [str(path) for path in figures],
            "rows": [row.as_dict() for row in rows],
            "shapes_fit": {"parameters": shapes.values,
                           "residual_rms_before": shapes.residual_rms_before,
                           "residual_rms_after": shapes.residual_rms_after},
        }
        print(json.dumps(document))
        return 0
    print(format_length_table(rows))
    print()
    # The verdict is computed, not asserted: a changed config must show up here.
    consistent = [row for row in rows if row.reproducible]
    within = [str(row.case) for row in consistent
              if row.max_abs_residual_mm < RESIDUAL_TOLERANCE_MM]
    outside = [str(row.case) for row in consistent
               if row.max_abs_residual_mm >= RESIDUAL_TOLERANCE_MM]
    print(f"Cases {', '.join(within) or 'none'} reproduce the paper within "
          f"{RESIDUAL_TOLERANCE_MM} mm (d = {arm.wire_spacing_m * 1e3:.2f} mm, "
          f"{arm.wire_model} model, no stops)"
          + (f"; cases {', '.join(outside)} do not." if outside else "."))
    print("Case 2 (T1 = 6 N) is not reproducible by any consistent model: its reported "
          "numbers are what T1 ~ 4.5 N gives.")
    print("Cases 3 and 4 need joints beyond the 14.25 deg stops: with stops the arm bends "
          "less (Figs. 5, 6).")
    fitted = ", ".join(f"{name} = {float(entry['value']):.5g} +- {float(entry['std']):.2g} "
                       f"{entry['unit']}" for name, entry in shapes.values.items())
    print(f"Calibrated from these shapes (wirearm calibrate --from-shapes, fitting "
          f"{' and '.join(PAPER_FIT)}, no stops): {fitted}; residual "
          f"{shapes.residual_rms_before:.2f} -> {shapes.residual_rms_after:.2f} x the noise.")
    print()
    for path in figures:
        print(f"wrote {path}")
    return 0
