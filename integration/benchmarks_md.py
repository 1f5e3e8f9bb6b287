"""BENCHMARKS.md is written by the benchmark scripts, one `## ` section each."""

from __future__ import annotations

import os
import platform
import re
import shlex
import sys
from pathlib import Path

DEFAULT = Path("BENCHMARKS.md")


def update_section(path: Path, section: str, text: str) -> None:
    """Replace (or append) the section titled ``section`` (a '## ...' line); ``text`` starts with that line."""
    old = path.read_text() if path.exists() else "# Benchmarks\n\n"
    pattern = re.compile(rf"^{re.escape(section)}\n.*?(?=^## |\Z)", re.S | re.M)
    new = pattern.sub(lambda _: text.rstrip("\n") + "\n\n", old) if pattern.search(old) else old.rstrip("\n") + "\n\n" + text.rstrip("\n") + "\n"
    path.write_text(new)


def arguments(argv: list[str] | None) -> str:
    """The script's arguments, quoted for a shell, for the section's "Command:" line."""
    return shlex.join(sys.argv[1:] if argv is None else argv)


def machine_line() -> str:
    try:
        load = f"{os.getloadavg()[0]:.2f}"
    except OSError:
        load = "n/a"
    return f"{os.cpu_count()} cores, no GPU, Python {platform.python_version()} ({platform.platform()}), load average {load} at start"
