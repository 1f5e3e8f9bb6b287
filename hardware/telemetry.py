"""Telemetry file: one record per cycle of states and commands, CSV or JSON Lines by suffix.

Records are flat dicts of numbers and short strings (arrays are expanded as
``name_0``, ``name_1`` ...); CSV columns are fixed by the first record.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np

SUFFIXES = (".csv", ".jsonl", ".json")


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
        self._csv = suffix == ".csv"
        self._file: TextIO = open(self.path, "w", newline="", buffering=1 << 16)
        self._writer: csv.DictWriter | None = None
        self.records = 0

    def write(self, record: dict[str, Any]) -> None:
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
        if not self._file.closed:
            self._file.close()


def read_telemetry(path: str | Path) -> list[dict[str, Any]]:
    """Read a telemetry file back (CSV values as floats where they parse)."""
    path = Path(path)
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
