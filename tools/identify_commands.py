"""`flipper identify`: the robot's parameters from the log of its identification routine
(integration.identification).

Wire into the main CLI with ``register(subparsers)``; the subcommand sets ``func``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

IDENTIFY_EPILOG = """\
record the log on the robot (flat ground, a free area of about 2 x 2 m, under two minutes):
  flipper deploy --routine identify --interface socketcan --channel can0 --telemetry ident.jsonl --log ident.blf
or on the virtual robot with a plant file behind its drives:
  flipper deploy --routine identify --plant sim --plant-file shifted --telemetry ident.jsonl

then:
  flipper identify ident.jsonl --out plant.toml --json ident.json
  flipper eval --policy shipped --suite nominal_mixed_200 --plant plant.toml
  flipper train --algo td3 --out runs/centred --plant plant.toml
(docs/identification.md)"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `identify` subcommand to a subparsers object."""
    p = subparsers.add_parser(
        "identify", help="fit the robot's parameters (mass, centre of mass, friction, flipper strength, latency, IMU biases) to an identification routine's log",
        description="Replays the logged commands in the simulator and fits the parameters the randomisation spans; "
                    "prints each with its standard deviation and the fit's residuals, and writes a plant file.",
        epilog=IDENTIFY_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, metavar="LOG", help="the routine's telemetry (.jsonl or .csv from flipper deploy --routine identify --telemetry)")
    p.add_argument("--out", type=Path, metavar="PLANT", help="write the identified plant file (an env config TOML fragment) here")
    p.add_argument("--base", type=Path, metavar="PLANT", help="with --out: take the terms the routine does not fit from this plant file")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the estimates, residuals and timing as JSON")
    p.set_defaults(func=identify_main)


def identify_main(args: argparse.Namespace) -> int:
    from ..integration.identification import IdentificationError, identify, plant_toml

    try:
        ident = identify(args.log)
    except IdentificationError as exc:
        print(f"flipper identify: {exc}", file=sys.stderr)
        return 2
    print(f"{'parameter':18s} {'value':>9s} {'std':>8s}  method")
    for name, e in ident.estimates.items():
        print(f"{name:18s} {e.value:9.4f} {e.std:8.4f}  {e.method}")
    print(f"{'gyro bias':18s} {' '.join(f'{v:+.4f}' for v in ident.gyro_bias)} rad/s")
    print(f"{'accel bias':18s} {' '.join(f'{v:+.3f}' for v in ident.accel_bias)} m/s^2")
    print("residual (RMS of replay - log):")
    for ch in ident.residual_fitted:
        print(f"  {ch:32s} nominal {ident.residual_nominal[ch]:.4f}  fitted {ident.residual_fitted[ch]:.4f}  noise {ident.noise_floor[ch]:.4f}")
    for note in ident.notes:
        print(f"note: {note}")
    print(f"{ident.replays} replays in {ident.seconds:.1f} s")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(plant_toml(ident, args.base))
        print(f"plant file: {args.out}")
    if args.json:
        args.json.write_text(json.dumps(ident.as_dict(), indent=2) + "\n")
    return 0
