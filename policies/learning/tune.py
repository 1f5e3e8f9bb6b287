"""Hyperparameter sweeps with Optuna: ``flipper tune SWEEP --trials N --out RUN``.

A sweep file is a training config (policies/configs/, TrainConfig) with a ``[search]`` table::

    extends = "td3"
    [search]
    metric = "success_rate"   # maximised: success_rate, mean_progress or mean_return of the held-out evaluations
    timesteps = 100000        # environment steps per trial
    seed = 0                  # every trial trains with this seed, so trials differ by their parameters
    sampler = "tpe"           # or "random"
    pruner = "median"         # stop a trial whose evaluation is below the median of earlier trials' at that step; "none"
    startup_trials = 5        # trials sampled at random and never pruned before TPE and the pruner start
    warmup_steps = 0          # environment steps of a trial before it may be pruned
    [search.params]           # a config field by its dotted path -> its distribution
    "hyperparams.learning_rate" = { type = "float", low = 1e-4, high = 3e-3, log = true }
    "hyperparams.batch_size" = { type = "int", low = 64, high = 512, step = 64 }
    "hyperparams.policy_kwargs.net_arch" = { type = "categorical", choices = [[64, 64], [256, 256]] }

Every field of the table is checked as every config is (onboard.schema), and so is each bound and
choice as a value of the field it names: an error names the file, the field and what is allowed.

The study is an Optuna study in RUN/study.db (SQLite), which optuna-dashboard opens
(``optuna-dashboard sqlite:///RUN/study.db``). Running the same command again continues it: its
trials are kept, a trial the kill interrupted is run again. Each trial trains a run in
RUN/trials/NNNN/ (policies.learning.training); each of its periodic held-out evaluations
(callbacks.HeldOutEvalCallback) is reported to the trial, and the run stops where the pruner says
so. A trial's value is its last evaluation's metric (the final model's). RUN/best.toml is a
training config that extends the sweep's base with only the best trial's values.

With ``--ray ADDRESS`` each trial is one Ray task (policies.learning.ray_cluster); the tasks share
the study through its storage, which every node must reach (checked before the first trial).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...onboard.schema import Checked, ConfigError, build, check, extends_finder, merge, origin, read_layers, read_toml, setting
from .training import CONFIG_DIR, TrainConfig

METRICS = ("success_rate", "mean_progress", "mean_return")  # fields of an evaluations.json record, higher is better
PARAM_TYPES = ("float", "int", "categorical")
STUDY_NAME = "flipper-tune"
BEST_CONFIG = "best.toml"


@dataclass
class Param(Checked):
    """One searched field: a float or int between ``low`` and ``high`` (log-uniform with ``log``, on a
    grid of ``step``), or one of ``choices``."""

    type: str = setting(choices=PARAM_TYPES)
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = setting(None, above=0.0)
    choices: tuple[Any, ...] = ()

    def relations(self) -> None:
        if self.type == "categorical":
            for name in ("low", "high", "step"):
                if getattr(self, name) is not None:
                    raise ConfigError(name, "is for float and int parameters; a categorical one takes choices")
            if self.log:
                raise ConfigError("log", "is for float and int parameters; a categorical one takes choices")
            if not self.choices:
                raise ConfigError("choices", "must hold at least one value")
            if len({_encode(c) for c in self.choices}) != len(self.choices):
                raise ConfigError("choices", f"must not repeat a value, got {list(self.choices)}")
            for k, c in enumerate(self.choices):
                if c is None or isinstance(c, dict) and not c:
                    raise ConfigError(f"choices[{k}]", f"must be a value, got {c!r}")
            return
        if self.choices:
            raise ConfigError("choices", f"is for categorical parameters; a {self.type} one takes low and high")
        for name in ("low", "high"):
            if getattr(self, name) is None:
                raise ConfigError(name, f"is required for a {self.type} parameter")
        if self.type == "int":
            for name in ("low", "high", "step"):
                value = getattr(self, name)
                if value is not None and not isinstance(value, int):
                    raise ConfigError(name, f"must be an integer for an int parameter, got {value!r}")
        if self.high < self.low:
            raise ConfigError("high", f"must be >= low ({self.low}), got {self.high}")
        if self.log and self.low <= 0:
            raise ConfigError("low", f"must be > 0 for a log-uniform parameter, got {self.low}")
        if self.log and self.step is not None and not (self.type == "int" and self.step == 1):
            raise ConfigError("step", "does not go with log = true: a parameter is sampled on a grid or log-uniformly")

    def corners(self) -> list[tuple[str, Any]]:
        """The values that bound what can be sampled, by the field that sets each: low, high or choices[k]."""
        if self.type == "categorical":
            return [(f"choices[{k}]", c) for k, c in enumerate(self.choices)]
        cast = int if self.type == "int" else float
        return [("low", cast(self.low)), ("high", cast(self.high))]

    def suggest(self, trial: Any, name: str) -> Any:
        """The trial's value of this parameter (optuna's suggest_*), as the config takes it."""
        if self.type == "float":
            return trial.suggest_float(name, float(self.low), float(self.high), log=self.log, step=self.step)
        if self.type == "int":
            return trial.suggest_int(name, int(self.low), int(self.high), log=self.log, step=int(self.step or 1))
        return self.decode(trial.suggest_categorical(name, [_encode(c) for c in self.choices]))

    def decode(self, stored: Any) -> Any:
        """A value as Optuna stores it -> as the config takes it (a list choice is stored as its JSON text)."""
        if self.type == "categorical":
            for c in self.choices:
                if _encode(c) == stored:
                    return c
            raise ValueError(f"{stored!r} is none of the choices {list(self.choices)}")
        return stored


def _encode(choice: Any) -> Any:
    """Optuna's categorical values are None, bool, int, float or str: a list or table travels as JSON text."""
    return choice if isinstance(choice, (bool, int, float, str)) else json.dumps(choice)


@dataclass
class Search(Checked):
    """The ``[search]`` table of a sweep file (see the module's docstring)."""

    params: dict[str, Param] = dataclasses.field(default_factory=dict)
    metric: str = setting("success_rate", choices=METRICS)
    timesteps: int = setting(100_000, low=1)
    seed: int = setting(0, low=0)
    sampler: str = setting("tpe", choices=("tpe", "random"))
    pruner: str = setting("median", choices=("median", "none"))
    startup_trials: int = setting(5, low=0)
    warmup_steps: int = setting(0, low=0)

    def relations(self) -> None:
        if not self.params:
            raise ConfigError("params", 'must name at least one field to search, e.g. "hyperparams.learning_rate" = '
                                        '{ type = "float", low = 1e-4, high = 1e-3, log = true }')

    def sampler_for(self, seed: int) -> Any:
        import optuna

        if self.sampler == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        # constant_liar: trials running side by side (Ray) do not all sample the same point.
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=self.startup_trials, constant_liar=True)

    def pruner_for(self) -> Any:
        import optuna

        if self.pruner == "none":
            return optuna.pruners.NopPruner()
        return optuna.pruners.MedianPruner(n_startup_trials=self.startup_trials, n_warmup_steps=self.warmup_steps)


def _nest(dotted: dict[str, Any]) -> dict:
    """{"hyperparams.learning_rate": 1e-3} -> {"hyperparams": {"learning_rate": 1e-3}}."""
    out: dict = {}
    for path, value in dotted.items():
        *parents, last = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return out


def trial_config(base: dict, values: dict[str, Any]) -> TrainConfig:
    """The training config of a trial: the sweep's base (plain data) with ``values`` (dotted paths) laid over it, checked."""
    return build(TrainConfig, merge(base, _nest(values))).validate()


@dataclass
class Sweep:
    """A sweep file read and checked: the training config it tunes (as plain data) and its search."""

    base: dict
    search: Search
    path: Path | None = None

    @classmethod
    def load(cls, path: str | Path) -> "Sweep":
        """The sweep of a file (or a name in policies/configs/), its ``extends`` chain resolved; every
        field of the config and of ``[search]`` checked; errors name the file that set the field."""
        from .training import config_path

        path = config_path(path)
        data, origins = read_layers(path, extends_finder(CONFIG_DIR, "config file"))
        search = data.pop("search", None)
        if not isinstance(search, dict):
            raise ConfigError("search", "is missing: a sweep is a training config with a [search] table naming the fields to "
                                        "search (see `flipper tune --help`)", file=path)
        try:
            return cls.from_data(data, search, path)
        except ConfigError as exc:
            exc.file = origin(origins, exc.field, path)
            raise

    @classmethod
    def from_data(cls, base: dict, search: dict, path: Path | None = None) -> "Sweep":
        """A sweep from plain data (what a Ray task receives); checked as :meth:`load` checks it."""
        build(TrainConfig, base).validate()
        try:
            space = build(Search, {k: v for k, v in search.items() if k != "params"})
            raw = search.get("params", {})
            if not isinstance(raw, dict):
                raise ConfigError("params", f"must be a table of field -> distribution, got {raw!r}")
            for name, spec in raw.items():  # one by one, so that an error names the parameter
                try:
                    space.params[name] = build(Param, spec)
                except ConfigError as exc:
                    raise exc.within(name).within("params") from None
            check(space)
        except ConfigError as exc:
            raise ConfigError(exc.field, exc.message).within("search") from None
        fields = [f.name for f in dataclasses.fields(TrainConfig)]
        for name, param in space.params.items():
            where = f"search.params.{name}"
            if name.split(".")[0] not in fields:
                raise ConfigError(where, f"names no training config field; allowed: {', '.join(fields)} (tables by dotted path, e.g. hyperparams.gamma)")
            for corner, value in param.corners():
                try:
                    trial_config(base, {name: value})
                except ConfigError as exc:
                    raise ConfigError(f"{where}.{corner}", f"{value!r} is refused by the training config: {exc}") from None
        return cls(base, space, path)

    def to_data(self) -> dict:
        """The sweep as plain data: the base config and the search table."""
        return {"base": self.base, "search": dataclasses.asdict(self.search)}


# -- one trial (in this process or in a Ray task) -----------------------------------------------
def storage_for(url: str) -> Any:
    """Optuna's storage at ``url``; SQLite waits up to a minute for a lock (trials side by side write to it)."""
    import optuna

    kwargs = {"engine_kwargs": {"connect_args": {"timeout": 60}}} if url.startswith("sqlite") else {}
    return optuna.storages.RDBStorage(url, **kwargs)


def run_trial(spec: dict) -> dict:
    """Run one trial of the study ``spec`` names (plain data, so a Ray task can take it: the sweep,
    the storage URL, the run folder, the sampler's seed); returns its number, state and value."""
    import optuna

    from .callbacks import evaluation_listener
    from .training import train

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sweep = Sweep.from_data(spec["sweep"]["base"], spec["sweep"]["search"])
    search = sweep.search
    study = optuna.load_study(study_name=STUDY_NAME, storage=storage_for(spec["storage"]), sampler=search.sampler_for(spec["sampler_seed"]),
                              pruner=search.pruner_for())
    outcome: dict[str, Any] = {}

    def objective(trial: optuna.Trial) -> float:
        outcome["number"] = trial.number
        values = {name: p.suggest(trial, name) for name, p in search.params.items()}
        config = trial_config(sweep.base, values)
        run_dir = Path(spec["out"]) / "trials" / f"{trial.number:04d}"
        if run_dir.exists():  # left by a study this storage no longer holds: its evaluations are not this trial's
            shutil.rmtree(run_dir)
        trial.set_user_attr("run_dir", str(run_dir))
        stopped: dict[str, int] = {}

        def report(rec: dict) -> bool:
            trial.report(float(rec[search.metric]), int(rec["timesteps"]))
            if trial.should_prune():
                stopped["at"] = int(rec["timesteps"])
                return False
            return True

        with evaluation_listener(report):
            summary = train(config, run_dir, seed=search.seed, timesteps=search.timesteps, progress_bar=False,
                            command=spec.get("command"))
        if stopped and summary["timesteps"] < search.timesteps:
            raise optuna.TrialPruned(f"pruned at step {stopped['at']}")
        records = json.loads((run_dir / "evaluations.json").read_text())
        return float(records[-1][search.metric])

    study.optimize(objective, n_trials=1)
    trial = next(t for t in study.get_trials(deepcopy=False) if t.number == outcome["number"])
    return {"number": trial.number, "state": trial.state.name, "value": trial.value}


# -- the study -----------------------------------------------------------------------------------
def default_storage(out: Path) -> str:
    """The embedded default: RUN/study.db (absolute, so that a Ray worker in another folder finds it)."""
    return f"sqlite:///{(Path(out) / 'study.db').resolve()}"


def open_study(sweep: Sweep, storage: str) -> Any:
    """The study at ``storage``, created if new; refused where it holds another sweep's trials."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name=STUDY_NAME, storage=storage_for(storage), direction="maximize", load_if_exists=True)
    data = json.loads(json.dumps(sweep.to_data()))  # as stored: tuples become lists
    stored = study.user_attrs.get("sweep")
    if stored is None:
        study.set_user_attr("sweep", data)
    elif stored != data:
        changed = sorted(k for k in ("base", "search") if stored.get(k) != data[k])
        raise ValueError(f"the study at {storage} holds trials of another sweep ({' and '.join(changed)} differ): "
                         "give another --out (or --storage), or the sweep file it was started with")
    return study


def requeue_interrupted(study: Any) -> list[int]:
    """Trials left running by a killed run: marked failed, and their parameters queued to run again.
    Only one `flipper tune` drives a study at a time, so a running trial at the start is a dead one."""
    from optuna.trial import TrialState

    numbers = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
        study.enqueue_trial(dict(t.params), user_attrs={"rerun_of": t.number})
        numbers.append(t.number)
    return numbers


def check_storage_reachable(ray: Any, storage: str) -> None:
    """Refuse a storage that a node of the cluster cannot open as this process does: an SQLite file is
    on one machine's disk, and a trial on another node would start a study of its own there."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
    probe = ray.remote(num_cpus=0, max_retries=0)(_study_id)
    seen = ray.get([probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote(storage) for n in nodes])
    mine = _study_id(storage)
    if mine is None:
        raise ValueError(f"no study at {storage}")
    blind = [n[:8] for n, s in zip(nodes, seen) if s != mine]
    if blind:
        raise ValueError(f"{len(blind)} of {len(nodes)} Ray nodes ({', '.join(blind)}) do not see the study at {storage}: give --storage a "
                         "database every node reaches (e.g. postgresql://USER@HEAD/optuna), or run on this machine (--ray local)")


def _study_id(storage: str) -> int | None:
    """The study's id in ``storage`` as this process sees it; None where there is none (an SQLite file is not created)."""
    import optuna

    if storage.startswith("sqlite:///") and not Path(storage[len("sqlite:///"):]).exists():
        return None
    try:
        return optuna.load_study(study_name=STUDY_NAME, storage=storage_for(storage))._study_id
    except Exception:  # noqa: BLE001 (no such study, a database this node cannot reach: either way, not the same study)
        return None


def trial_cpus(sweep: Sweep) -> int:
    """CPUs a trial takes: its environment processes (the largest n_envs it may sample), else one."""
    base = build(TrainConfig, sweep.base)
    n_envs = [base.n_envs] + [int(c) for _, c in sweep.search.params["n_envs"].corners()] if "n_envs" in sweep.search.params else [base.n_envs]
    return max(n_envs) if base.vec_env == "subproc" else 1


def tune(sweep: Sweep, out: str | Path, trials: int, storage: str | None = None, ray_address: str | None = None,
         command: list[str] | None = None, log=print) -> Any:
    """Run ``trials`` more trials of the study in ``out`` (created or continued); returns the study."""
    if trials < 1:
        raise ValueError(f"--trials must be >= 1, got {trials}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    storage = storage or default_storage(out)
    study = open_study(sweep, storage)
    rerun = requeue_interrupted(study)
    if rerun:
        log(f"interrupted trials: {', '.join(map(str, rerun))} (marked failed; their values run again)")
    done = len(study.trials)
    queued = sum(t.state.name == "WAITING" for t in study.get_trials(deepcopy=False))
    log(f"study {storage}: {done - queued} trials so far, {trials} more")
    specs = [{"sweep": sweep.to_data(), "storage": storage, "out": str(out.resolve()), "sampler_seed": sweep.search.seed + done + k,
              "command": command} for k in range(trials)]

    def show(result: dict) -> None:
        value = "-" if result["value"] is None else f"{result['value']:.4g}"
        log(f"trial {result['number']}: {result['state'].lower()}, value {value}")

    if ray_address is None:
        for spec in specs:
            show(run_trial(spec))
    else:
        from .ray_cluster import cluster_cpus, connect, run_tasks

        with connect(ray_address) as ray:
            check_storage_reachable(ray, storage)
            run_tasks(ray, run_trial, specs, num_cpus=min(trial_cpus(sweep), cluster_cpus(ray)), on_result=show)
    return study


# -- results -------------------------------------------------------------------------------------
def _last_step(trial: Any) -> int | None:
    return max(trial.intermediate_values) if trial.intermediate_values else None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def trials_table(study: Any, sweep: Sweep) -> str:
    """A markdown table of the study's trials: number, state, value, last evaluated step, seconds, parameters."""
    names = list(sweep.search.params)
    lines = [f"| trial | state | {sweep.search.metric} | last step | seconds | " + " | ".join(names) + " |",
             "|---|---|---|---|---|" + "---|" * len(names)]
    for t in study.get_trials(deepcopy=False):
        # A failed trial's end is when it was marked failed (after a kill: at the next start), not when it stopped.
        seconds = f"{t.duration.total_seconds():.0f}" if t.duration is not None and t.state.name != "FAIL" else "-"
        values = [_fmt(sweep.search.params[n].decode(t.params[n])) if n in t.params else "-" for n in names]
        lines.append(f"| {t.number} | {t.state.name.lower()} | {'-' if t.value is None else _fmt(t.value)} | {_last_step(t) or '-'} | {seconds} | "
                     + " | ".join(values) + " |")
    return "\n".join(lines)


def best_values(study: Any, sweep: Sweep) -> dict[str, Any]:
    """The best completed trial's parameters (dotted paths), as the config takes them."""
    from optuna.trial import TrialState

    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        raise ValueError("no trial has completed yet: nothing to choose from (run more trials, or loosen the pruner)")
    best = study.best_trial
    return {name: sweep.search.params[name].decode(best.params[name]) for name in sweep.search.params}


def _chain(path: Path) -> list[tuple[Path, dict]]:
    """The file and its ``extends`` chain, nearest first, each with its own data."""
    find = extends_finder(CONFIG_DIR, "config file")
    chain = [(path, read_toml(path))]
    while chain[-1][1].get("extends") is not None:  # read_layers has refused cycles already
        parent = find(chain[-1][1]["extends"], chain[-1][0].parent)
        chain.append((parent, read_toml(parent)))
    return chain


def best_config_text(sweep: Sweep, values: dict[str, Any], note: str = "") -> str:
    """A training config that extends the sweep's base with only ``values``.

    The base is the nearest file of the sweep's ``extends`` chain with no ``[search]`` in it or
    above it (a file with a search table is no training config); what the files below it set beside
    their ``[search]`` is kept, so that the written config trains what the trial trained."""
    if sweep.path is None:
        raise ValueError("the sweep was not read from a file: there is no base to extend")
    chain = _chain(sweep.path)
    k = next(i for i in range(len(chain) + 1) if all("search" not in data for _, data in chain[i:]))
    kept: dict = {}
    for _, data in reversed(chain[:k]):
        kept = merge(kept, {key: v for key, v in data.items() if key not in ("extends", "search")})
    body = merge(kept, _nest(values))
    head = [f"# {note}"] if note else []
    if k < len(chain):
        base = chain[k][0].resolve()
        shipped = CONFIG_DIR / f"{base.stem}.toml"
        body = {"extends": base.stem if shipped.exists() and shipped.resolve() == base else str(base), **body}
    text = "\n".join(head + [to_toml(body)]) + "\n"
    if tomllib.loads(text) != json.loads(json.dumps(body)):
        raise AssertionError("the written config does not read back as its values")  # a bug in to_toml, not a user error
    return text


def write_best_config(study: Any, sweep: Sweep, out: str | Path) -> Path:
    """RUN/best.toml from the best trial, checked as `flipper train --config RUN/best.toml` reads it."""
    best = study.best_trial
    values = best_values(study, sweep)
    note = f"Trial {best.number} of the sweep {sweep.path}: {sweep.search.metric} {best.value:.4g}"
    path = Path(out) / BEST_CONFIG
    path.write_text(best_config_text(sweep, values, note))
    TrainConfig.load(path)
    return path


# -- TOML out ------------------------------------------------------------------------------------
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else "nan" if math.isnan(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's escapes are TOML's basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }" if v else "{}"
    raise ValueError(f"{v!r} has no TOML form")


def to_toml(data: dict, prefix: str = "") -> str:
    """Plain data as TOML: scalars and lists first, then each non-empty table under its [header]."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not (isinstance(v, dict) and v)]
    for k, v in data.items():
        if isinstance(v, dict) and v:
            header = f"{prefix}.{_key(k)}" if prefix else _key(k)
            lines += ["", f"[{header}]", to_toml(v, header)]
    return "\n".join(line for line in lines if line is not None).strip("\n")
