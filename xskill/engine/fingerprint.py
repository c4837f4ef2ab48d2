"""What a stage's output depends on, so a stage reruns exactly when one of these changes.

A fingerprint is the hash of its components: the stage's declaration (its command), the
fingerprints of its upstream stages, the content of its input files, the values of its
parameters, and the source of the code it runs (the stage module and every xskill module it
imports, followed transitively). The components are kept in the lock file so `status` can say
which one changed.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from xskill.config import Profile
from xskill.engine.stages import StageSpec
from xskill.io.files import sha256_file


@dataclass
class Components:
    command: str
    upstream: dict[str, str]
    inputs: dict[str, str]  # path -> sha256
    params: dict[str, Any]  # dotted leaf key -> value
    code: str

    def fingerprint(self) -> str:
        blob = json.dumps(asdict(self), sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def flatten(value: Any, prefix: str) -> dict[str, Any]:
    if hasattr(value, "model_dump"):
        value = value.model_dump(mode="json")
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}"))
        return out
    return {prefix: list(value) if isinstance(value, tuple) else value}


def param_values(profile: Profile, keys: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in keys:
        out.update(flatten(profile.get(key), key))
    return out


class HashCache:
    """sha256 of files, remembered by (size, mtime) so unchanged inputs are not re-read."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.entries: dict[str, list] = json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            self.entries = {}

    def sha256(self, file: Path) -> str:
        st = file.stat()
        key = str(file.resolve())
        hit = self.entries.get(key)
        if hit and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            return hit[2]
        digest = sha256_file(file)
        self.entries[key] = [st.st_size, st.st_mtime_ns, digest]
        return digest

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.entries))
        tmp.replace(self.path)


def input_hashes(profile: Profile, keys: tuple[str, ...], cache: HashCache) -> dict[str, str]:
    hashes: dict[str, str] = {}
    for key in keys:
        value = profile.get(key)
        for path in map(Path, value if isinstance(value, list | tuple) else [value]):
            if path.is_dir():
                files = sorted(f for f in path.rglob("*") if f.is_file())
            elif path.is_file():
                files = [path]
            else:
                hashes[str(path)] = "missing"
                continue
            for f in files:
                hashes[str(f)] = cache.sha256(f)
    return hashes


def _module_file(root: Path, name: str) -> Path | None:
    """Source file of a module under `root`, or None for a name that is not a module."""
    base = root.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports(path: Path, module: str) -> set[str]:
    """Modules of the same top-level package imported by one source file (absolute and relative)."""
    st = path.stat()
    return _parsed_imports(path, module, st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=1024)
def _parsed_imports(path: Path, module: str, size: int, mtime_ns: int) -> frozenset[str]:
    """Parsing is most of the cost of a code hash: done once per version of a file (size, mtime)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    top = module.split(".")[0]
    return frozenset(m for m in found if m == top or m.startswith(top + "."))


# The profile schema: a stage's parameter values are already a component of its fingerprint, so a
# new key for one stage (or a new validation rule) must not rerun every stage that reads a profile.
SCHEMA_MODULES = frozenset({"xskill.config"})


def module_hashes(module: str) -> dict[str, str]:
    """Per module of the package that `module` runs (itself and every module it reaches through
    imports; third-party code is pinned by the install, not hashed; the profile schema is covered
    by the parameter values): the hash of its source."""
    top = importlib.import_module(module.split(".")[0])
    root = Path(top.__file__).resolve().parents[1]
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or name in SCHEMA_MODULES:
            continue
        path = _module_file(root, name)
        if path is None:  # a name imported from a module, not a module itself
            continue
        seen[name] = path
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # parent packages run too
        todo += sorted(_imports(path, name))
    return {name: hashlib.sha256(seen[name].read_bytes()).hexdigest()[:16] for name in sorted(seen)}


def code_hash(module: str) -> str:
    """One hash of all the code `module` runs (`module_hashes`)."""
    return hashlib.sha256(json.dumps(module_hashes(module), sort_keys=True).encode()).hexdigest()[:16]


def stage_command(spec: StageSpec) -> str:
    return json.dumps(asdict(spec), sort_keys=True, default=str)
