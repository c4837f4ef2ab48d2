"""The stage engine on a toy package of two stages: a -> b."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from rich.console import Console

from xskill.config import load_profile
from xskill.engine.pipeline import Pipeline
from xskill.engine.runs import RunError, read_lock, run_lock
from xskill.engine.stages import load_stages

STAGE_A = '''
import json, os, time
from toy import lib

def run(ctx):
    (ctx.out / "a.txt").write_text(json.dumps({"size": ctx.profile.sim.render_size, "v": lib.VERSION}))
    if os.environ.get("TOY_SLOW"):
        (ctx.out / "partial.txt").write_text("half")
        (ctx.run_dir / "started").write_text("x")
        time.sleep(60)
    return {"items": 1}
'''
STAGE_B = '''
def run(ctx):
    text = (ctx.upstream("a") / "a.txt").read_text()
    (ctx.out / "b.txt").write_text(text + "|" + str(ctx.profile.augment.size))
    return {}
'''
STAGES = '''
stages:
  a:
    module: toy.stage_a
    params: [sim.render_size]
    outs: [a.txt]
  b:
    module: toy.stage_b
    deps: [a]
    params: [augment.size]
    outs: [b.txt]
'''


@pytest.fixture
def toy(tmp_path, monkeypatch):
    pkg = tmp_path / "src" / "toy"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "lib.py").write_text("VERSION = 1\n")
    (pkg / "stage_a.py").write_text(STAGE_A)
    (pkg / "stage_b.py").write_text(STAGE_B)
    (tmp_path / "stages.yaml").write_text(STAGES)
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    for name in [m for m in sys.modules if m == "toy" or m.startswith("toy.")]:
        monkeypatch.delitem(sys.modules, name)  # each test has its own toy package
    return tmp_path


BASE = ["augment.size=124", "sim.render_size=128"]  # fixed values, whatever the tiny profile says


def pipeline(toy, *overrides):
    profile = load_profile("tiny", [*BASE, *overrides])
    return Pipeline(toy / "runs" / "r", profile, console=Console(quiet=True), stages=load_stages(toy / "stages.yaml"))


def statuses(p):
    return {s.name: (s.status, s.reasons) for s in p.status()}


def test_second_run_skips_and_params_rerun_downstream(toy):
    pipeline(toy).run()
    lock = read_lock(toy / "runs" / "r")
    assert set(lock["stages"]) == {"a", "b"} and lock["stages"]["a"]["counts"] == {"items": 1}
    assert statuses(pipeline(toy)) == {"a": ("up to date", []), "b": ("up to date", [])}

    # an unrelated param changes nothing
    assert statuses(pipeline(toy, "seed=3")) == {"a": ("up to date", []), "b": ("up to date", [])}
    # b's own param: only b is stale
    s = statuses(pipeline(toy, "augment.size=99"))
    assert s["a"][0] == "up to date" and s["b"] == ("stale", ["param augment.size: 124 -> 99"])
    # a's param: a and, through it, b
    s = statuses(pipeline(toy, "sim.render_size=64"))
    assert s["a"] == ("stale", ["param sim.render_size: 128 -> 64"])
    assert s["b"] == ("stale", ["upstream 'a' changed"])
    p = pipeline(toy, "sim.render_size=64")
    p.run()
    assert json.loads((toy / "runs/r/a/a.txt").read_text())["size"] == 64
    assert (toy / "runs/r/b/b.txt").read_text().endswith("|124")


def test_a_sibling_run_shares_the_stages_a_param_does_not_reach(toy):
    """What `xskill ablate` does per value: adopt every stage whose fingerprint a finished run
    already has (hard links), compute the rest."""
    pipeline(toy).run()
    profile = load_profile("tiny", [*BASE, "augment.size=99"])
    sibling = Pipeline(toy / "runs" / "r-99", profile, console=Console(quiet=True), stages=load_stages(toy / "stages.yaml"))
    assert sibling.adopt(toy / "runs" / "r") == ["a"]  # b's param differs: b is not shared
    assert os.stat(toy / "runs/r-99/a/a.txt").st_ino == os.stat(toy / "runs/r/a/a.txt").st_ino
    assert statuses(sibling) == {"a": ("up to date", []), "b": ("never run", [])}
    sibling.run()
    assert (toy / "runs/r-99/b/b.txt").read_text().endswith("|99")
    assert (toy / "runs/r/b/b.txt").read_text().endswith("|124")  # the base run is untouched
    assert read_lock(toy / "runs/r-99")["stages"]["a"]["adopted_from"] == str(toy / "runs" / "r")


def test_code_change_reruns(toy):
    pipeline(toy).run()
    (toy / "src/toy/lib.py").write_text("VERSION = 2\n")  # a module stage_a imports
    s = statuses(pipeline(toy))
    assert s["a"] == ("stale", ["code changed"]) and s["b"] == ("stale", ["upstream 'a' changed"])


def test_stages_run_with_different_uncommitted_edits_are_named_by_the_report(toy):
    """Two stages that read one module, run with different edits of it (no commit between them):
    the report names the module and the stages. Without the edit, no warning."""
    from xskill.eval.report import build_report

    (toy / "src/toy/stage_b.py").write_text("from toy import lib  # noqa: F401\n" + STAGE_B)
    run_dir = toy / "runs" / "r"
    pipeline(toy).run()
    assert build_report(run_dir, [])["warnings"] == []
    (toy / "src/toy/lib.py").write_text("VERSION = 2\n")
    pipeline(toy).run(only="b", force=True)
    assert build_report(run_dir, [])["warnings"] == ["stages ran different code: toy.lib (r/a vs r/b)"]


def test_missing_output_is_stale_and_never_run(toy):
    assert statuses(pipeline(toy))["a"] == ("never run", [])
    pipeline(toy).run()
    (toy / "runs/r/b/b.txt").unlink()
    assert statuses(pipeline(toy))["b"] == ("stale", ["output b/b.txt is missing"])


def test_sigkill_mid_stage_leaves_last_good_output(toy):
    pipeline(toy).run()
    before = (toy / "runs/r/a/a.txt").read_text()
    lock_before = (toy / "runs/r/xskill.lock.json").read_text()
    script = textwrap.dedent(f"""
        import sys; sys.path.insert(0, {str(toy / 'src')!r})
        from rich.console import Console
        from xskill.config import load_profile
        from xskill.engine.pipeline import Pipeline
        from xskill.engine.stages import load_stages
        from pathlib import Path
        p = Pipeline(Path({str(toy / 'runs/r')!r}), load_profile("tiny", {BASE!r} + ["sim.render_size=32"]),
                     console=Console(quiet=True), stages=load_stages(Path({str(toy / 'stages.yaml')!r})))
        p.run()
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "TOY_SLOW": "1"})
    deadline = time.time() + 60
    while not (toy / "runs/r/started").exists():
        assert time.time() < deadline and proc.poll() is None
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (toy / "runs/r/a/a.txt").read_text() == before  # last good output still there
    assert not (toy / "runs/r/a/partial.txt").exists()  # nothing half-written visible
    assert (toy / "runs/r/xskill.lock.json").read_text() == lock_before
    p = pipeline(toy, "sim.render_size=32")
    p.run()
    assert json.loads((toy / "runs/r/a/a.txt").read_text())["size"] == 32
    assert not (toy / "runs/r/.tmp").exists() or not any((toy / "runs/r/.tmp").iterdir())


def test_second_process_on_the_same_run_is_refused(tmp_path):
    with run_lock(tmp_path / "run"):
        with pytest.raises(RunError, match="another xskill process"):
            with run_lock(tmp_path / "run"):
                pass


def _processes_with(marker: str) -> list[int]:
    """Live processes whose environment carries `marker` (children inherit it, orphans keep it)."""
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if marker.encode() in (proc / "environ").read_bytes() and (proc / "stat").read_text().split()[2] != "Z":
                found.append(int(proc.name))
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return found


def test_sigterm_mid_stage_stops_the_workers_and_leaves_nothing(tmp_path):
    """`kill` (SIGTERM) during collect's process pool: the command exits as on Ctrl-C, its worker
    processes are stopped rather than orphaned, and no temporary output is left."""
    marker = f"XSKILL_SIGTERM_TEST={os.getpid()}-{time.time_ns()}"
    key, value = marker.split("=")
    log = tmp_path / "stderr.txt"
    xskill = Path(sys.executable).with_name("xskill")
    with open(log, "w") as stderr:
        proc = subprocess.Popen([str(xskill), "run", "--profile", "tiny", "--runs-dir", str(tmp_path / "runs"),
                                 "--until", "collect", "--set", "engine.workers=2"],
                                stderr=stderr, stdout=subprocess.DEVNULL, env={**os.environ, key: value})
    deadline = time.time() + 120
    while len(_processes_with(marker)) < 3:  # the command and at least two pool processes
        assert time.time() < deadline and proc.poll() is None, log.read_text()
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 130, log.read_text()
    assert "interrupted: committed outputs are intact" in log.read_text()
    deadline = time.time() + 20
    while _processes_with(marker):
        assert time.time() < deadline, f"still running after SIGTERM: {_processes_with(marker)}"
        time.sleep(0.2)
    run = tmp_path / "runs" / "tiny"
    assert not (run / "collect").exists() and not any((run / ".tmp").iterdir())


def test_a_docs_edit_leaves_the_code_version_clean_and_a_package_edit_does_not(tmp_path, monkeypatch):
    """The lock's `dirty` flag says whether the code that decides a result had uncommitted edits:
    a moved report or a notebook edit in docs/ is not one, an edit under xskill/ or pipeline/ is."""
    from xskill.engine import provenance

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    for name, text in {"xskill/model.py": "WIDTH = 1\n", "pipeline/p.yaml": "seed: 0\n", "docs/notes.md": "a\n"}.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "start")
    monkeypatch.setattr(provenance, "REPO_ROOT", tmp_path)
    assert provenance.code_version()["dirty"] is False

    (tmp_path / "docs/notes.md").write_text("b\n")
    assert provenance.code_version()["dirty"] is False
    (tmp_path / "pipeline/p.yaml").write_text("seed: 1\n")
    assert provenance.code_version()["dirty"] is True
    git("checkout", "-q", "--", "pipeline")
    (tmp_path / "xskill/model.py").write_text("WIDTH = 2\n")
    assert provenance.code_version()["dirty"] is True
