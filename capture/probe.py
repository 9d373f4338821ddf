"""The `gsdata rig probe` command: the connected USB3 Vision cameras against a rig.json."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from capture.usb import probe
from gsdata import console
from gsdata.registry import Stage
from gsdata.rig import read_rig
from gsdata.step import NoParams


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rig_command", choices=["probe"], help="probe: list connected USB3 Vision cameras (pyusb) "
                        "and compare them with rig.json")
    parser.add_argument("--rig", type=Path, help="a rig.json (a recording's, or a subject's) to compare with")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def _command(args: argparse.Namespace, config: NoParams) -> int:
    expected = read_rig(args.rig).serials if args.rig else []
    result = probe(expected)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        for cam in result.connected:
            print(f"{cam.serial}  {cam.manufacturer} {cam.product}  (usb {cam.vendor_id:04x}:{cam.product_id:04x}, "
                  f"bus {cam.bus} address {cam.address})")
    console.summary(f"gsdata rig probe: {len(result.connected)} USB3 Vision camera(s) connected"
                    + (f", {len(result.missing)} of rig.json missing ({', '.join(result.missing)})"
                       if result.missing else "")
                    + (f", {len(result.unexpected)} not in rig.json ({', '.join(result.unexpected)})"
                       if result.unexpected else ""))
    return 1 if result.missing else 0


STAGE = Stage(description="The capture rig itself: `gsdata rig probe` lists the connected USB3 Vision cameras "
              "and compares them with rig.json.", config=NoParams, add_arguments=_arguments, command=_command,
              common_options=False)
