"""One way to read and check every configuration: typed dataclasses and one checker.

Every file the package reads settings from (a training config, an evaluation suite)
and every settings object built from plain data (the simulator's ``EnvConfig``, the
hardware layer's ``HardwareConfig``) is a dataclass whose field types and
:func:`setting` metadata say what is allowed.  :func:`build` makes one from nested
plain data (unknown keys refused with the allowed ones), :func:`check` checks every
field by its type and metadata and then the class's ``relations()`` (the rules that
tie fields together), and :func:`load` reads a TOML file, following its ``extends``
chain, and names the file in any error.  Each error is a :class:`ConfigError` that
names the field (``timing.heartbeat_timeout``, ``entry[2].difficulty``) and what is
allowed there.

A file may start from another with ``extends = "NAME"`` (a name looked up by the
caller's rule, or a path relative to the file): its own keys then replace the
parent's, except tables, which merge key by key.  Chains are allowed; a cycle is an
error that lists it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Self

__all__ = ["Checked", "ConfigError", "build", "check", "extends_finder", "load", "merge", "named_file", "origin", "read_layers", "setting"]


class ConfigError(ValueError):
    """A configuration value is invalid: names the file (when read from one), the field and what is allowed.

    ``ConfigError(field, message)``; ``ConfigError(message)`` alone for an error that names no field.
    """

    def __init__(self, field: str, message: str | None = None, file: str | Path | None = None) -> None:
        if message is None:
            field, message = "", field
        self.field = field
        self.message = message
        self.file = file
        super().__init__(field, message)

    def __str__(self) -> str:
        text = f"{self.field}: {self.message}" if self.field else self.message
        return f"{self.file}: {text}" if self.file else text

    def within(self, prefix: str) -> "ConfigError":
        """The same error with its field named from one level up (``prefix``.field)."""
        if prefix:
            self.field = prefix + ("" if not self.field else self.field if self.field.startswith("[") else "." + self.field)
        return self


def setting(
    default: Any = dataclasses.MISSING,
    *,
    factory: Callable[[], Any] | None = None,
    low: float | None = None,
    high: float | None = None,
    above: float | None = None,
    choices: Iterable[Any] | None = None,
    keys: Iterable[str] | None = None,
    length: int | None = None,
    min_length: int | None = None,
    ordered: bool = False,
) -> Any:
    """A dataclass field with the rules :func:`check` applies to it.

    ``low``/``high``: inclusive bounds of a number; ``above``: an exclusive lower bound;
    ``choices``: the allowed values.  On a tuple or a dict the number and choice rules
    apply to each element (each value); ``keys``: a dict's allowed keys; ``length`` /
    ``min_length``: a tuple's number of elements; ``ordered``: a [low, high] pair's
    first element must not exceed its second.
    """
    rules = {"low": low, "high": high, "above": above, "choices": tuple(choices) if choices is not None else None,
             "keys": tuple(keys) if keys is not None else None, "length": length, "min_length": min_length, "ordered": ordered}
    metadata = {"rules": {k: v for k, v in rules.items() if v is not None and v is not False}}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


class Checked:
    """Mixin for a settings dataclass: ``validate()`` checks it (and returns it); ``relations()``
    holds the rules between its fields; ``error`` is the ConfigError subclass its errors take."""

    error: type[ConfigError] = ConfigError

    def relations(self) -> None:
        """Rules that tie fields together; raise ConfigError(field, message) naming a field of this class."""

    def validate(self) -> Self:
        try:
            check(self)
        except ConfigError as exc:
            raise _as(type(self), exc) from None
        return self


# -- checking -------------------------------------------------------------------
@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def check(obj: Any) -> None:
    """Check every field of dataclass ``obj`` by its type and :func:`setting` rules, nested
    dataclasses included, then ``obj.relations()``; raises ConfigError naming the field."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        try:
            _check_value(value, hints.get(f.name, Any), f.metadata.get("rules", {}))
        except ConfigError as exc:
            raise exc.within(f.name) from None
    relations = getattr(obj, "relations", None)
    if relations is not None:
        relations()


def _type_name(hint: Any) -> str:
    return {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}.get(hint, getattr(hint, "__name__", str(hint)))


def _check_value(value: Any, hint: Any, rules: dict) -> None:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        pass
    elif origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if value is None:
            if type(None) not in args:
                raise ConfigError("", "must be set")
            return
        if len(options) == 1:
            _check_value(value, options[0], rules)
            return
        if not any(_fits(value, a) for a in options):
            raise ConfigError("", f"must be {' or '.join(_type_name(a) for a in options)}, got {value!r}")
    elif hint is bool:
        if not isinstance(value, bool):
            raise ConfigError("", f"must be true or false, got {value!r}")
    elif hint is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError("", f"must be an integer, got {value!r}")
    elif hint is float:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise ConfigError("", f"must be a finite number, got {value!r}")
    elif hint is str:
        if not isinstance(value, str):
            raise ConfigError("", f"must be a string, got {value!r}")
    elif origin is tuple:
        if not isinstance(value, tuple):
            raise ConfigError("", f"must be a list, got {value!r}")
        variadic = len(args) == 2 and args[1] is Ellipsis
        if not variadic and args and len(value) != len(args):
            raise ConfigError("", f"must be a list of {len(args)} ({_pair_words(args)}), got {_plain(value)}")
        n = rules.get("length")
        if n is not None and len(value) != n:
            raise ConfigError("", f"must hold {n} entries, got {len(value)}: {_plain(value)}")
        n = rules.get("min_length")
        if n is not None and len(value) < n:
            raise ConfigError("", f"must hold at least {n} entr{'y' if n == 1 else 'ies'}, got {len(value)}")
        for k, item in enumerate(value):
            try:
                _check_value(item, args[0] if variadic else args[k] if args else Any, _element_rules(rules))
            except ConfigError as exc:
                raise exc.within(f"[{k}]") from None
        if rules.get("ordered") and len(value) == 2 and value[0] > value[1]:
            raise ConfigError("", f"must have low <= high, got {_plain(value)}")
        return
    elif origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError("", f"must be a table, got {value!r}")
        allowed = rules.get("keys")
        for key, item in value.items():
            if allowed is not None and key not in allowed:
                raise ConfigError(str(key), f"unknown key; allowed: {', '.join(allowed)}")
            try:
                _check_value(item, args[1] if args else Any, {k: v for k, v in rules.items() if k != "keys"})
            except ConfigError as exc:
                raise exc.within(str(key)) from None
        return
    elif dataclasses.is_dataclass(hint):
        if not isinstance(value, hint):
            raise ConfigError("", f"must be a table of {hint.__name__} fields, got {value!r}")
        check(value)
        return
    elif isinstance(hint, type) and not isinstance(value, hint):
        raise ConfigError("", f"must be {_type_name(hint)}, got {value!r}")
    _check_rules(value, rules)


def _fits(value: Any, hint: Any) -> bool:
    try:
        _check_value(value, hint, {})
    except ConfigError:
        return False
    return True


def _pair_words(args: tuple) -> str:
    return "[low, high]" if len(args) == 2 else ", ".join(_type_name(a) for a in args)


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _element_rules(rules: dict) -> dict:
    return {k: v for k, v in rules.items() if k in ("low", "high", "above", "choices")}


def _check_rules(value: Any, rules: dict) -> None:
    choices = rules.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError("", f"must be one of {', '.join('none' if c is None else str(c) for c in choices)}; got {value!r}")
    low, high, above = rules.get("low"), rules.get("high"), rules.get("above")
    if low is not None and high is not None and not low <= value <= high:
        raise ConfigError("", f"must be in [{low}, {high}], got {value!r}")
    if low is not None and high is None and value < low:
        raise ConfigError("", f"must be >= {low}, got {value!r}")
    if high is not None and low is None and value > high:
        raise ConfigError("", f"must be <= {high}, got {value!r}")
    if above is not None and value <= above:
        raise ConfigError("", f"must be > {above}, got {value!r}")


# -- building from plain data ---------------------------------------------------
def build(cls: type, data: Any, base: Any = None) -> Any:
    """A ``cls`` from nested plain data (a TOML table, keyword overrides), starting from ``base``
    (the defaults if None).  Tables merge into nested dataclasses and dict fields key by key;
    lists become tuples where the field is a tuple.  Unknown keys are refused with the allowed
    ones; the result is not yet checked (see :func:`check`)."""
    try:
        return _build(cls, data, base)
    except ConfigError as exc:
        raise _as(cls, exc) from None


def _build(cls: type, data: Any, base: Any) -> Any:
    if not isinstance(data, dict):
        raise ConfigError("", f"must be a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _hints(cls)
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields:
            raise ConfigError(str(key), f"unknown field; allowed: {', '.join(fields)}")
        f = fields[key]
        current = getattr(base, key) if base is not None else _default(f)
        try:
            changes[key] = _convert(value, hints.get(key, Any), current)
        except ConfigError as exc:
            raise exc.within(key) from None
    try:
        if base is not None:
            return dataclasses.replace(base, **changes)
        return cls(**changes)
    except ConfigError:
        raise
    except TypeError as exc:  # a required field is missing
        missing = [n for n, f in fields.items() if n not in changes and _default(f) is dataclasses.MISSING]
        if missing:
            raise ConfigError(missing[0], "is required") from None
        raise ConfigError("", str(exc)) from None
    except ValueError as exc:  # a dataclass that checks itself on construction (the robot description)
        raise ConfigError(*_split_field(str(exc))) from None


def _split_field(message: str) -> tuple[str, str]:
    """A dataclass's own error as (field, message): 'body.mass must be > 0, got -3', raised by
    the dataclass that the caller names ``body``, -> ('mass', 'must be > 0, got -3'); a message
    that does not start with a field name keeps no field."""
    head, _, rest = message.partition(" ")
    if rest.startswith("must") and head.replace("_", "").replace(".", "").isalnum():
        return head.partition(".")[2] or head, rest
    return "", message


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def _convert(value: Any, hint: Any, current: Any) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if value is None or len(options) != 1:
            return value
        hint, current = options[0], current if current is not None else dataclasses.MISSING
        origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint) and isinstance(value, dict):
        return _build(hint, value, current if isinstance(current, hint) else None)
    if origin is tuple and isinstance(value, list):
        variadic = len(args) == 2 and args[1] is Ellipsis
        items = []
        for k, item in enumerate(value):
            sub = args[0] if variadic else args[k] if k < len(args) else Any
            try:
                items.append(_convert(item, sub, dataclasses.MISSING))
            except ConfigError as exc:
                raise exc.within(f"[{k}]") from None
        return tuple(items)
    if (origin is dict or hint is dict) and isinstance(value, dict):
        sub = args[1] if args else Any
        merged = dict(current) if isinstance(current, dict) else {}
        for key, item in value.items():
            merged[key] = _convert(item, sub, merged.get(key, dataclasses.MISSING))
        return merged
    return value


def _as(cls: type, exc: ConfigError) -> ConfigError:
    """``exc`` as the ConfigError subclass ``cls`` raises (its ``error`` attribute)."""
    wanted = getattr(cls, "error", ConfigError)
    if isinstance(exc, wanted):
        return exc
    return wanted(exc.field, exc.message, file=exc.file)


# -- files ----------------------------------------------------------------------
def merge(base: dict, over: dict) -> dict:
    """``over`` laid on ``base``: tables merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in over.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"is not valid TOML: {exc}", file=path) from None


def named_file(name_or_path: str | Path, folder: Path, kind: str) -> Path:
    """A TOML file: ``name_or_path`` itself where it exists, else ``folder``/NAME.toml (the files
    that ship with the package); the error names the ``kind`` of file and the ones in ``folder``."""
    path = Path(name_or_path)
    if path.exists():
        return path
    candidate = folder / f"{name_or_path}.toml"
    if not candidate.exists():
        shipped = ", ".join(sorted(f.stem for f in folder.glob("*.toml")))
        raise FileNotFoundError(f"no {kind} {name_or_path}: give a TOML file or one of {shipped} (in {folder})")
    return candidate


def extends_finder(folder: Path, kind: str) -> Callable[[str, Path], Path]:
    """What ``extends = NAME`` names, for :func:`read_layers`: a file beside the extending one
    (NAME or NAME.toml), else the :func:`named_file` of ``folder``."""

    def find(name: str, beside: Path) -> Path:
        for candidate in (beside / name, beside / f"{name}.toml"):
            if candidate.is_file():
                return candidate
        return named_file(name, folder, kind)

    return find


def _set_origins(origins: dict[str, Path], data: dict, file: Path, prefix: str = "") -> None:
    """Record ``file`` as the origin of every key of ``data`` (dotted paths, tables descended)."""
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if not isinstance(value, dict):  # replaces whatever was below it
            for stale in [k for k in origins if k.startswith(dotted + ".")]:
                del origins[stale]
        origins[dotted] = file
        if isinstance(value, dict):
            _set_origins(origins, value, file, dotted + ".")


def origin(origins: dict[str, Path], field: str, default: Path) -> Path:
    """The file that set ``field`` (``inner.a``, ``entry[2].difficulty``): the origin of the
    longest recorded prefix of its dotted path, else ``default``."""
    path = re.split(r"\[", field, maxsplit=1)[0]  # a list is set whole, by one file
    parts = path.split(".") if path else []
    for n in range(len(parts), 0, -1):
        found = origins.get(".".join(parts[:n]))
        if found is not None:
            return found
    return default


def read_layers(path: str | Path, find: Callable[[str, Path], Path]) -> tuple[dict, dict[str, Path]]:
    """The plain data of ``path`` with its ``extends`` chain laid under it, and for each key, by
    its dotted path (``inner.a``; tables also by their own path), the file that set it last
    (see :func:`origin`).  ``find(name, folder)`` turns an ``extends`` value into a file
    (``folder``: the extending file's folder)."""
    chain: list[tuple[Path, dict]] = []
    path = Path(path)
    while True:
        if path.resolve() in [p.resolve() for p, _ in chain]:
            names = " -> ".join(p.name for p in [*(p for p, _ in chain), path])
            raise ConfigError("extends", f"makes a cycle: {names}", file=chain[-1][0])
        data = read_toml(path)
        parent = data.pop("extends", None)
        chain.append((path, data))
        if parent is None:
            break
        if not isinstance(parent, str) or not parent:
            raise ConfigError("extends", f"must be the name or path of another file, got {parent!r}", file=path)
        try:
            path = find(parent, path.parent)
        except FileNotFoundError as exc:
            raise ConfigError("extends", str(exc), file=path) from None
    merged: dict = {}
    origins: dict[str, Path] = {}
    for p, data in reversed(chain):
        merged = merge(merged, data)
        _set_origins(origins, data, p)
    return merged, origins


def load(cls: type, path: str | Path, find: Callable[[str, Path], Path] | None = None, base: Any = None) -> Any:
    """A checked ``cls`` from TOML file ``path`` and its ``extends`` chain (``find`` resolves a
    name; by default a path relative to the file).  Errors name the file that set the field."""
    path = Path(path)
    data, origins = read_layers(path, find or _relative)
    try:
        obj = build(cls, data, base)
        check(obj)
    except ConfigError as exc:
        exc = _as(cls, exc)
        exc.file = origin(origins, exc.field, path)
        raise exc from None
    return obj


def _relative(name: str, folder: Path) -> Path:
    p = folder / name
    if not p.exists():
        raise FileNotFoundError(f"no file {p}")
    return p
