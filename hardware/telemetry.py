"""Telemetry file: one record per cycle of states and commands; the format follows the suffix.

- ``.mcap``: Foxglove's schemas, one message per topic per cycle (IMU, joint states, set-points,
  estimate, frames, safety events), opens in Foxglove (hardware/mcap_telemetry.py);
- ``.csv`` / ``.jsonl``: flat dicts of numbers and short strings (arrays are expanded as
  ``name_0``, ``name_1`` ...); CSV columns are fixed by the first record.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np

SUFFIXES = (".mcap", ".csv", ".jsonl", ".json")


def flatten(record: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, (np.ndarray, list, tuple)):
            for i, v in enumerate(np.asarray(value, dtype=float).ravel()):
                out[f"{key}_{i}"] = float(v)
        elif isinstance(value, (np.floating, np.integer)):
            out[key] = value.item()
        else:
            out[key] = value
    return out


class TelemetryWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in SUFFIXES:
            raise ValueError(f"telemetry file {self.path}: suffix must be one of {', '.join(SUFFIXES)}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records = 0
        self.mcap: Any = None
        if suffix == ".mcap":
            from .mcap_telemetry import McapTelemetryWriter  # the foxglove SDK only when asked for

            self.mcap = McapTelemetryWriter(self.path)
            return
        self._csv = suffix == ".csv"
        self._file: TextIO = open(self.path, "w", newline="", buffering=1 << 16)
        self._writer: csv.DictWriter | None = None

    def write(self, record: dict[str, Any]) -> None:
        if self.mcap is not None:
            self.mcap.write(record)
            self.records += 1
            return
        flat = flatten(record)
        if self._csv:
            if self._writer is None:
                self._writer = csv.DictWriter(self._file, fieldnames=list(flat), extrasaction="ignore")
                self._writer.writeheader()
            self._writer.writerow(flat)
        else:
            clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in flat.items()}
            self._file.write(json.dumps(clean, separators=(",", ":")) + "\n")
        self.records += 1

    def close(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
        elif not self._file.closed:
            self._file.close()


def read_telemetry(path: str | Path) -> list[dict[str, Any]]:
    """Read a CSV or JSON Lines telemetry file back (CSV values as floats where they parse);
    an MCAP file reads with onboard.mcap_channels.read_mcap."""
    path = Path(path)
    if path.suffix.lower() == ".mcap":
        raise ValueError(f"{path}: an MCAP file; read it with flipperctl.onboard.mcap_channels.read_mcap or open it in Foxglove")
    with open(path, newline="") as f:
        if path.suffix.lower() == ".csv":
            rows = []
            for row in csv.DictReader(f):
                parsed: dict[str, Any] = {}
                for k, v in row.items():
                    try:
                        parsed[k] = float(v)
                    except (TypeError, ValueError):
                        parsed[k] = v
                rows.append(parsed)
            return rows
        return [json.loads(line) for line in f if line.strip()]
