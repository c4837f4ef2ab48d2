"""The stage DAG as declared in stages.yaml."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from xskill.config import REPO_ROOT, valid_keys

STAGES_FILE = REPO_ROOT / "stages.yaml"


@dataclass(frozen=True)
class StageOption:
    name: str  # command-line name, e.g. "skip-bad"
    param: str  # profile key it sets
    kind: str  # paths | text | flag
    help: str = ""


@dataclass(frozen=True)
class StageSpec:
    name: str
    module: str
    help: str = ""
    deps: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    params: tuple[str, ...] = ()
    outs: tuple[str, ...] = ()
    when: str | None = None
    options: tuple[StageOption, ...] = field(default=())
    data_parallel: bool = False  # trains on engine.processes ranks, or on the ranks torchrun starts

    def runner(self):
        return importlib.import_module(self.module).run


class StagesError(ValueError):
    pass


def load_stages(path: Path = STAGES_FILE) -> dict[str, StageSpec]:
    """Stages in declaration order, checked: known keys, deps declared earlier, params exist."""
    raw = yaml.safe_load(Path(path).read_text()) or {}
    keys = set(valid_keys())
    stages: dict[str, StageSpec] = {}
    allowed = {"module", "help", "deps", "inputs", "params", "outs", "when", "options", "data_parallel"}
    for name, body in (raw.get("stages") or {}).items():
        unknown = set(body) - allowed
        if unknown:
            raise StagesError(f"{path}: stage '{name}' has unknown field(s) {sorted(unknown)}")
        for dep in body.get("deps", []):
            if dep not in stages:
                raise StagesError(f"{path}: stage '{name}' depends on '{dep}', which is not declared before it")
        for key in [*body.get("inputs", []), *body.get("params", []), *([body["when"]] if body.get("when") else [])]:
            if key not in keys:
                raise StagesError(f"{path}: stage '{name}' names unknown profile key '{key}'")
        options = tuple(StageOption(name=o, **spec) for o, spec in (body.get("options") or {}).items())
        stages[name] = StageSpec(
            name=name,
            module=body["module"],
            help=body.get("help", ""),
            deps=tuple(body.get("deps", [])),
            inputs=tuple(body.get("inputs", [])),
            params=tuple(body.get("params", [])),
            outs=tuple(body.get("outs", [])),
            when=body.get("when"),
            options=options,
            data_parallel=bool(body.get("data_parallel", False)),
        )
    return stages


def downstream_closure(stages: dict[str, StageSpec], name: str) -> list[str]:
    """`name` and every stage that depends on it, in order."""
    selected = {name}
    for stage in stages.values():
        if selected & set(stage.deps):
            selected.add(stage.name)
    return [s for s in stages if s in selected]


def upstream_closure(stages: dict[str, StageSpec], name: str) -> list[str]:
    """`name` and everything it depends on, in order."""
    selected = {name}
    for stage in reversed(list(stages.values())):
        if stage.name in selected:
            selected |= set(stage.deps)
    return [s for s in stages if s in selected]
