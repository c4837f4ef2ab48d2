"""The `xskill` command: one command per stage (from stages.yaml), plus run, status and runs."""

from __future__ import annotations

import inspect
import json
import signal
import sys
from pathlib import Path
from typing import Annotated

import rich
import typer
from rich.console import Console
from rich.table import Table

from xskill.config import DEFAULT_PROFILE, ProfileError, load_profile, valid_keys
from xskill.engine.pipeline import Pipeline, StageFailed
from xskill.engine.runs import (
    PROFILE_FILE,
    RunError,
    default_runs_root,
    list_runs,
    mark_latest,
    read_lock,
    resolve_run,
    run_lock,
    save_profile,
)
from xskill.engine.stages import StagesError, StageSpec, load_stages
from xskill.eval.results import ablation_table
from xskill.io.lerobot import LeRobotError
from xskill.io.teleop_log import TeleopLogError

console = Console(stderr=True, soft_wrap=True)  # long paths stay whole and greppable
app = typer.Typer(
    help="XSkill: discover skills shared by robot and human videos, then make a robot follow a human prompt video.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

ProfileOpt = Annotated[
    str | None,
    typer.Option("--profile", "-p", help=f"profile name in pipeline/ or a YAML path [default: the run's own profile, else '{DEFAULT_PROFILE}']"),
]
RunOpt = Annotated[str | None, typer.Option("--run", "-r", help="run name under runs/, or 'latest' [default: the profile's name]")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", "-s", help="override a profile key: --set skill.prototypes=32 (repeatable)")]
ForceOpt = Annotated[bool, typer.Option("--force", help="rerun even when up to date")]
VerboseOpt = Annotated[bool, typer.Option("--verbose", "-v", help="more detail")]
RunsDirOpt = Annotated[Path | None, typer.Option("--runs-dir", help="where runs live [default: $XSKILL_RUNS or ./runs]")]
WaitOpt = Annotated[bool, typer.Option("--wait", help="wait for another process using this run instead of refusing")]


def open_pipeline(profile: str | None, run: str | None, sets: list[str] | None, verbose: bool, runs_dir: Path | None) -> Pipeline:
    """The profile comes from --profile, else from the run folder (its last run), else the default."""
    root = runs_dir or default_runs_root()
    sets = list(sets or [])
    if profile is None and run is not None:
        run_dir = resolve_run(root, run, DEFAULT_PROFILE)
        saved = run_dir / PROFILE_FILE
        loaded = load_profile(saved if saved.exists() else DEFAULT_PROFILE, sets)
    else:
        loaded = load_profile(profile or DEFAULT_PROFILE, sets)
        run_dir = resolve_run(root, run, loaded.name)
    return Pipeline(run_dir, loaded, console=console, verbose=verbose)


def execute(pipeline: Pipeline, wait: bool, only: str | None = None, **kwargs) -> bool:
    """Runs the pipeline under the run lock. Started by torchrun, only data-parallel stage `only`:
    rank 0 runs it, any other rank joins its training and returns False (it reports nothing)."""
    from xskill.train.distributed import launched_ranks  # torch: imported when something runs

    launched = launched_ranks()
    if launched is not None:
        if only is None:
            raise StageFailed("under torchrun, name the one training stage to run: xskill run --only STAGE")
        pipeline.require_data_parallel(only)
        if not launched.main:
            rich.reconfigure(quiet=True)  # the stage's progress bars stay silent on this rank
            pipeline.console.quiet = True
            pipeline.follow(only, force=kwargs.get("force", False))
            return False
    with run_lock(pipeline.run_dir, wait=wait):
        save_profile(pipeline.run_dir, pipeline.profile)
        mark_latest(pipeline.run_dir.parent, pipeline.run_dir)
        pipeline.run(only=only, **kwargs)
    return True


def guarded(fn):
    """Known failures print one clear message and exit 1; bugs keep their traceback."""

    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (ProfileError, RunError, StageFailed, StagesError, TeleopLogError, LeRobotError, FileNotFoundError,
                FileExistsError) as exc:
            console.print(f"[bold red]error:[/] {exc}")
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            console.print("[yellow]interrupted: committed outputs are intact; rerun to continue[/]")
            raise typer.Exit(130) from None

    wrapper.__signature__ = inspect.signature(fn, eval_str=True)
    wrapper.__doc__ = fn.__doc__
    wrapper.__name__ = fn.__name__
    return wrapper


@app.command("run")
@guarded
def run_command(
    until: Annotated[str | None, typer.Option(help="stop after this stage")] = None,
    only: Annotated[str | None, typer.Option(help="run just this stage")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="say what would run and why, run nothing")] = False,
    profile: ProfileOpt = None,
    run: RunOpt = None,
    set: SetOpt = None,
    force: ForceOpt = False,
    verbose: VerboseOpt = False,
    runs_dir: RunsDirOpt = None,
    wait: WaitOpt = False,
):
    """Run the pipeline in order, skipping every stage that is up to date.

    Under torchrun (torchrun ... --no-python -- xskill run --only STAGE), on nodes sharing the run folder:
    rank 0 runs data-parallel stage STAGE and commits it, the other ranks only join its training."""
    pipeline = open_pipeline(profile, run, set, verbose, runs_dir)
    if dry_run:
        pipeline.run(until=until, only=only, force=force, dry_run=True)
        return
    if execute(pipeline, wait, until=until, only=only, force=force):
        console.print(f"[bold]results:[/] {pipeline.run_dir}")


@app.command("status")
@guarded
def status_command(
    profile: ProfileOpt = None,
    run: Annotated[str | None, typer.Option("--run", "-r", help="run name or 'latest'")] = "latest",
    set: SetOpt = None,
    verbose: VerboseOpt = False,
    runs_dir: RunsDirOpt = None,
):
    """Per stage: up to date, stale and exactly why, or never run."""
    pipeline = open_pipeline(profile, run, set, verbose, runs_dir)
    table = Table(title=f"{pipeline.run_dir} (profile {pipeline.profile.name})")
    for col in ("stage", "status", "why"):
        table.add_column(col)
    colours = {"up to date": "green", "stale": "yellow", "never run": "red", "disabled": "dim"}
    for state in pipeline.status():
        table.add_row(state.name, f"[{colours[state.status]}]{state.status}[/]", "\n".join(state.reasons))
    Console().print(table)


@app.command("runs")
@guarded
def runs_command(runs_dir: RunsDirOpt = None):
    """List the runs, newest last."""
    root = runs_dir or default_runs_root()
    table = Table(title=str(root))
    for col in ("run", "stages done", "last stage", "finished"):
        table.add_column(col)
    for run_dir in list_runs(root):
        stages = read_lock(run_dir)["stages"]
        last = max(stages.items(), key=lambda kv: kv[1]["started"], default=(None, {}))
        table.add_row(run_dir.name, str(len(stages)), last[0] or "-", last[1].get("started", "-"))
    Console().print(table)


@app.command("report")
@guarded
def report_command(
    run: Annotated[str, typer.Option("--run", "-r", help="run name under runs/, or 'latest'")] = "latest",
    out: Annotated[Path | None, typer.Option("--out", help="folder for summary.md and summary.json [default: the run folder]")] = None,
    runs_dir: RunsDirOpt = None,
):
    """A run's result in one Markdown and one JSON file: Table 1 beside the paper's, the task / none
    decomposition and any ablation (from sibling runs <run>-<param>-<value>), the skill space against
    the untrained encoder, SAT's held-out error, per-stage wall time, the commit and the profile."""
    from xskill.eval.report import build_report, write_report

    root = runs_dir or default_runs_root()
    run_dir = resolve_run(root, run, run)
    if not (run_dir / "xskill.lock.json").is_file():
        raise RunError(f"{run_dir}: not a run folder (no xskill.lock.json)")
    siblings = []  # xskill ablate's runs: <run>-<profile key>-<value>
    for path in list_runs(root):
        param, _, value = path.name.removeprefix(f"{run_dir.name}-").rpartition("-")
        if path.name.startswith(f"{run_dir.name}-") and param in valid_keys():
            siblings.append((param, value, path))
    json_path, md_path = write_report(build_report(run_dir, siblings), out or run_dir)
    Console().print(md_path.read_text())
    console.print(f"[bold]report:[/] {md_path} and {json_path}")


@app.command("export")
@guarded
def export_command(
    lerobot: Annotated[Path, typer.Option("--lerobot", help="folder to write the LeRobot datasets into (OUT/robot, OUT/human)")],
    run: Annotated[str, typer.Option("--run", "-r", help="run name under runs/, or 'latest'")] = "latest",
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    runs_dir: RunsDirOpt = None,
):
    """A run's ingested episodes as LeRobot datasets (v3.0 layout), one per embodiment, with the
    feature names of ingest.lerobot_features: `xskill ingest --lerobot OUT/robot` reads one back."""
    from xskill.data.export import export_lerobot

    pipeline = open_pipeline(profile, run, sets, False, runs_dir)
    if not (pipeline.run_dir / "ingest" / "episodes.parquet").is_file():
        raise RunError(f"{pipeline.run_dir}: ingest has no outputs yet (run `xskill ingest` first)")
    written = export_lerobot(pipeline.run_dir, lerobot, pipeline.profile.ingest.lerobot_features)
    for embodiment, path in written.items():
        console.print(f"[bold]{embodiment}:[/] {path}")


@app.command("viz")
@guarded
def viz_command(
    run: Annotated[str, typer.Option("--run", "-r", help="run name under runs/, or 'latest'")] = "latest",
    show: Annotated[str | None, typer.Option(help="views, comma-separated: embeddings,episodes,rollouts,training [default: all]")] = None,
    episodes: Annotated[str | None, typer.Option(help="episode ids, comma-separated [default: a few train and prompt episodes]")] = None,
    save: Annotated[Path | None, typer.Option(help="where to write the recording [default: runs/<run>/viz.rrd]")] = None,
    spawn: Annotated[bool, typer.Option(help="open the recording in the native Rerun viewer")] = False,
    serve: Annotated[bool, typer.Option(help="serve it to a browser (web viewer + gRPC, on 127.0.0.1 only) until Ctrl-C")] = False,
    port: Annotated[int, typer.Option(help="web viewer port for --serve; gRPC uses the next one")] = 9090,
    runs_dir: RunsDirOpt = None,
):
    """Look at a run in Rerun: skill space, episodes side by side, rollouts and training curves."""
    from xskill.viz import recording, viewer  # rerun loads only for this command

    def items(text: str | None) -> list[str] | None:
        return None if text is None else [part.strip() for part in text.split(",") if part.strip()]

    run_dir = resolve_run(runs_dir or default_runs_root(), run, run)
    report = recording.write_recording(run_dir, save or run_dir / "viz.rrd", items(show), items(episodes))
    for warning in report.warnings:
        console.print(f"[yellow]warning:[/] {warning}")
    console.print(f"[bold]recording:[/] {report.path} ({report.path.stat().st_size / 1e6:.2f} MB); open it with: rerun {report.path}")
    if spawn:
        viewer.spawn_viewer(report.path)
    if serve:
        server = viewer.serve(report.path, port, port + 1)
        console.print(f"[bold]serving:[/] {viewer.web_url(port, port + 1)} (Ctrl-C stops)")
        viewer.serve_until_stopped(server)


@app.command("ablate")
@guarded
def ablate_command(
    param: Annotated[str, typer.Argument(help="profile key to vary, e.g. skill.prototypes")],
    values: Annotated[list[str], typer.Argument(help="its values, e.g. 32 128 256 512")],
    profile: ProfileOpt = None,
    run: Annotated[str | None, typer.Option("--run", "-r", help="base name of the sibling runs [default: the profile's name]")] = None,
    set: SetOpt = None,
    verbose: VerboseOpt = False,
    runs_dir: RunsDirOpt = None,
    wait: WaitOpt = False,
):
    """Run the pipeline once per value as sibling runs <run>-<param>-<value>; stages a value does
    not affect are computed once and shared (hard links). Writes the ablation table."""
    root = runs_dir or default_runs_root()
    base = load_profile(profile or DEFAULT_PROFILE, list(set or []))
    base_name = run or base.name
    done: list[Path] = [root / base_name] if (root / base_name).is_dir() else []
    variants = []
    for value in values:
        name = f"{base_name}-{param}-{value}".replace("/", "_")
        pipeline = open_pipeline(profile, name, [*(set or []), f"{param}={value}"], verbose, runs_dir)
        with run_lock(pipeline.run_dir, wait=wait):
            for sibling in done:
                shared = pipeline.adopt(sibling)
                if shared:
                    console.print(f"{name}: sharing {', '.join(shared)} with {sibling.name}")
        execute(pipeline, wait)
        done.append(pipeline.run_dir)
        results = pipeline.run_dir / "evaluate" / "results.json"
        variants.append((value, json.loads(results.read_text()) if results.exists() else None))
    table = ablation_table(param, variants, base.eval.speeds)
    path = root / f"{base_name}-ablate-{param}.md"
    path.write_text(table)
    Console().print(table)
    console.print(f"[bold]table:[/] {path}")


def _stage_command(spec: StageSpec):
    """A command that runs one stage; its own options set profile keys (same validation as --set)."""

    def command(**kwargs):
        overrides = list(kwargs.pop("set") or [])
        for option in spec.options:
            value = kwargs.pop(option.name.replace("-", "_"))
            if value in (None, False, []):
                continue
            overrides.append(f"{option.param}={json.dumps([str(Path(v).resolve()) for v in value] if option.kind == 'paths' else value)}")
            if option.kind == "paths" and spec.name == "ingest":
                overrides.append("collect.enabled=false")  # your own files: no simulated demonstrations
        wait = kwargs.pop("wait")
        pipeline = open_pipeline(kwargs["profile"], kwargs["run"], overrides, kwargs["verbose"], kwargs["runs_dir"])
        if execute(pipeline, wait, only=spec.name, force=kwargs["force"]):
            console.print(f"[bold]results:[/] {pipeline.run_dir / spec.name}")

    params = []
    for option in spec.options:
        kind = {"paths": list[Path] | None, "text": str | None, "flag": bool}[option.kind]
        default = False if option.kind == "flag" else None
        params.append(
            inspect.Parameter(
                option.name.replace("-", "_"),
                inspect.Parameter.KEYWORD_ONLY,
                default=default,
                annotation=Annotated[kind, typer.Option(f"--{option.name}", help=option.help)],
            )
        )
    common = inspect.signature(run_command, eval_str=True).parameters
    for name in ("profile", "run", "set", "force", "verbose", "runs_dir", "wait"):
        params.append(common[name].replace(kind=inspect.Parameter.KEYWORD_ONLY))
    command.__signature__ = inspect.Signature(params)
    command.__name__ = spec.name.replace("-", "_")
    command.__doc__ = f"{spec.help}\n\nRuns only this stage (upstream outputs must exist)."
    if spec.name == "ingest":
        command.__doc__ += (" Given --teleop, --videos or --lerobot, ingest reads those inputs only: the simulated"
                            " collect is switched off (collect.enabled=false), so it works under any profile.")
    return guarded(command)


for _spec in load_stages().values():
    app.command(_spec.name)(_stage_command(_spec))


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main() -> None:
    # A SIGTERM (kill, a scheduler, torchrun stopping its ranks) unwinds like Ctrl-C: the running
    # stage's temporary outputs are removed and its worker processes stopped, not left running.
    signal.signal(signal.SIGTERM, _interrupt)
    app()


if __name__ == "__main__":
    sys.exit(main())
