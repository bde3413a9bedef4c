"""``dspolicy export MODEL --format lpvds-yaml|mat|json --out FILE``: a model for the field's real-time stacks.

The formats and what they cannot hold are described in
:mod:`dspolicy.learn.export` (docs/method.md, section 2.10; running an exported
policy on a real Panda: docs/export.md).
"""

from __future__ import annotations

import logging
import os

from ._cliutil import ArgumentError, check_output_file
from .learn import load_model
from .learn.export import FORMATS, export_model

__all__ = ["add_export_parser", "cmd_export"]

logger = logging.getLogger("dspolicy.cli")


def add_export_parser(sub):
    p = sub.add_parser("export", help="write a model for the lpvDS library / ds_motion_generator (YAML), ds-opt "
                                      "(MAT) or as dspolicy JSON")
    p.add_argument("model", help="model JSON written by 'dspolicy fit' or 'dspolicy improve'")
    p.add_argument("--format", required=True, choices=FORMATS, help="lpvds-yaml, mat or json")
    p.add_argument("--out", required=True, help="the file to write; it must not exist")
    p.add_argument("--name", default=None, help="the name written in the file (default: --out without extension)")
    p.add_argument("--drop-speed-law", action="store_true",
                   help="export an improved policy's field without its speed law (the same paths at the field's "
                        "own speed) instead of refusing it")
    p.add_argument("--drop-max-speed", action="store_true",
                   help="export a model with a speed cap (max_speed) without it (the same paths, uncapped; set "
                        "the cap in your controller) instead of refusing it")
    return p


def cmd_export(args):
    if os.path.isdir(args.out):
        raise ArgumentError(f"--out: {args.out} is a folder; give a file name")
    if os.path.lexists(args.out):
        raise ArgumentError(f"--out: {args.out} exists, and dspolicy never overwrites a file; give another path")
    check_output_file("--out", args.out)
    model = load_model(args.model)
    path = export_model(model, args.out, args.format, name=args.name, drop_speed_law=args.drop_speed_law,
                        drop_max_speed=args.drop_max_speed)
    dropped = []
    if args.format != "json":
        if args.drop_speed_law and model.speed_A_ is not None:
            dropped.append("its speed law")
        if args.drop_max_speed and model.max_speed is not None:
            dropped.append(f"its speed cap {model.max_speed:g}")
    note = f" (without {' and '.join(dropped)})" if dropped else ""
    print(f"wrote {path}: {type(model).__name__}, K = {model.n_components_}, d = {model.n_dims_}, "
          f"{args.format}{note}")
    return 0
