"""Evaluation suites: the TOML files of policies/suites/ (or any path), read and checked.

A suite names terrains, difficulty ranges, environment overrides and seeds::

    name = "mine"          # default: the file's name
    description = "..."
    seed = 50000           # first seed; entry k, episode i uses seed + 1000 k + i
    episodes = 10          # per entry, unless the entry says otherwise
    difficulty = [0.0, 1.0]  # per entry, unless the entry says otherwise
    [[entry]]
    terrain = "stairs_up"
    difficulty = [0.3, 0.6]
    name = "stairs_heavy"  # results are by entry name (default: the terrain)
    plant = "shifted"      # a plant file or a shipped plant (sim/plants): its config under the entry's
    [entry.config.randomization.terms]   # any EnvConfig overrides (sim.config)
    mass = [1.2, 1.2]

A suite may start from another with ``extends = "NAME"`` (onboard.schema): its keys
replace the parent's (a list of entries replaces the parent's entries); ``name`` and
``description`` are each file's own.  Every field is checked by the one checker every
config kind uses; an error names the file, the field and what is allowed.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...onboard.schema import Checked, ConfigError, build, check, extends_finder, merge, named_file, origin, read_layers, setting
from ...sim.config import TERRAIN_FAMILIES, EnvConfig, load_plant

SUITE_DIR = Path(__file__).resolve().parent.parent / "suites"
DIFFICULTY = {"low": 0.0, "high": 1.0, "ordered": True}


@dataclass
class SuiteEntry(Checked):
    """One row of a suite: a terrain, its difficulty range and the simulator's overrides."""

    terrain: str = setting(choices=TERRAIN_FAMILIES)
    difficulty: tuple[float, float] | None = setting(None, **DIFFICULTY)  # None: the suite's
    name: str | None = None  # None: the terrain's name
    episodes: int | None = setting(None, low=1)  # None: the suite's
    plant: str | None = None  # a plant file or a shipped plant's name; its config under ``config``
    config: dict[str, Any] = field(default_factory=dict)  # EnvConfig overrides for this entry's episodes

    def relations(self) -> None:
        if self.plant is not None:
            try:
                load_plant(self.plant)
            except (FileNotFoundError, ConfigError) as exc:
                raise ConfigError("plant", str(exc)) from None
        try:
            EnvConfig.from_dict(self.env_config())
        except ConfigError as exc:
            raise exc.within("config") from None

    def env_config(self) -> dict[str, Any]:
        """The EnvConfig overrides of this entry's episodes: its plant's, then its own."""
        return merge(load_plant(self.plant), self.config) if self.plant is not None else self.config


@dataclass
class Suite(Checked):
    name: str = ""  # "": the file's name
    description: str = ""
    seed: int = setting(0, low=0)
    episodes: int = setting(10, low=1)
    difficulty: tuple[float, float] = setting((0.0, 1.0), **DIFFICULTY)
    entry: tuple[SuiteEntry, ...] = setting((), min_length=1)

    def relations(self) -> None:
        for name, count in Counter(e.name or e.terrain for e in self.entry).items():
            if count > 1:
                raise ConfigError("entry", f"{count} entries are named {name!r}: give each a distinct name = \"...\"")

    def to_dict(self) -> dict:
        """The suite as evaluation uses it: every entry with its name, difficulty and config filled in."""
        entries = []
        for e in self.entry:
            row = {"terrain": e.terrain, "difficulty": list(e.difficulty or self.difficulty), "config": e.env_config(), "name": e.name or e.terrain}
            if e.episodes is not None:
                row["episodes"] = e.episodes
            entries.append(row)
        out = {"name": self.name, "seed": self.seed, "episodes": self.episodes, "entry": entries}
        if self.description:
            out["description"] = self.description
        return out


def suite_path(name_or_path: str | Path) -> Path:
    """A suite file: ``name_or_path`` itself, else policies/suites/NAME.toml."""
    return named_file(name_or_path, SUITE_DIR, "suite")


def read_suite(name_or_path: str | Path) -> Suite:
    """The checked suite of a file or of a name in policies/suites/."""
    path = suite_path(name_or_path)
    data, origins = read_layers(path, extends_finder(SUITE_DIR, "suite"))
    for own in ("name", "description"):  # each file's own, never its parent's
        if origins.get(own) is not None and origins[own].resolve() != path.resolve():
            data.pop(own)
    data.setdefault("name", path.stem)
    try:
        suite = build(Suite, data)
        check(suite)
    except ConfigError as exc:
        exc.file = origin(origins, exc.field, path)
        raise
    return suite


def load_suite(name_or_path: str | Path) -> dict:
    """A suite as plain data (Suite.to_dict) from a file or a name in policies/suites/."""
    return read_suite(name_or_path).to_dict()


def on_plant(suite: dict, plant: str | Path) -> dict:
    """``suite`` (load_suite's plain data) with every entry's episodes on ``plant`` (a plant file
    or a shipped plant's name): the plant's config laid over each entry's."""
    over = load_plant(plant)
    entries = [dict(e, config=merge(e["config"], over)) for e in suite["entry"]]
    return dict(suite, name=f"{suite['name']}@{Path(plant).stem}", entry=entries, plant=str(plant))
