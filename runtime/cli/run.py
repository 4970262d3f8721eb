"""`runtime run stack.toml`: check, then run episodes with a progress display and a summary."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from typer.core import TyperCommand

from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import RegistryOption, RequireSignedOption, whole_number
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.client.cli.output_paths import check_outputs
from agentpkg.manifests.errors import ConfigError, RuntimeFailure
from agentpkg.runtime.cli.app import app
from agentpkg.runtime.transport import base as transports

if TYPE_CHECKING:
    from agentpkg.runtime import session

# The runtime's own modules (the session, the scheduler, the world with PyBullet and onnxruntime)
# are imported inside the functions: `runtime --help` imports every command module. How the nodes
# run is a registered transport (runtime/transport/base.py), looked up by name: no transport is
# named here.


def run_loaded(loaded: session.LoadedStack, trials, seed: int, realtime: bool = False,
               gif: Path | None = None, show_progress: bool = True, transport: str = "inprocess",
               listen: str | None = None, external: tuple[str, ...] = (), perturbations: dict | None = None,
               on_episode=None, record: Path | None = None) -> dict:
    """The report of the episodes; `perturbations` (resolved, `runtime.perturb`) are recorded in it
    with the seed, perturbed or not, so that `--from-report` can run it again. `record`: write every
    wire's messages there (MCAP, docs/recording.md), whole or, if the run fails, not at all."""
    from agentpkg.runtime import perturb
    from agentpkg.runtime.transport.clock import clock_for

    chosen = transports.get(transport)
    perturbations = perturbations or perturb.resolve({})
    transports.check_supported(chosen, gif=gif is not None, listen=listen is not None, external=bool(external),
                               perturbations=perturb.describe(perturbations) != "none", record=record is not None)
    hooks, derived = perturb.prepare(loaded.built, perturbations)
    recorder = None
    if record is not None:
        from agentpkg.runtime.recording.recorder import Recorder

        recorder = Recorder(record, loaded, transport)
    options = transports.RunOptions(clock=clock_for(realtime), gui=loaded.built.world.context.gui, listen=listen,
                                    external=tuple(external), perturbation=hooks, show_progress=show_progress,
                                    console=err_console, say=lambda text: err_console.print(safe_text(text)),
                                    recorder=recorder)
    try:
        with chosen.open(loaded, options) as running:
            report = _run_episodes(loaded, running, trials, seed, gif, show_progress, hooks, on_episode, recorder)
            facts = running.report()
            if facts is not None:
                report["transport"] = facts
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    if recorder is not None:
        report["recording"] = recorder.close()
    report["seed"] = seed
    report["perturbations"] = {**perturbations, "seed": seed, **({"derived": derived} if derived else {})}
    return report


def _run_episodes(loaded: session.LoadedStack, running: transports.Transport, trials, seed: int, gif: Path | None,
                  show_progress: bool, hooks=None, on_episode=None, recorder=None) -> dict:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from agentpkg.runtime.gif import GifRecorder
    from agentpkg.runtime.report import build_report
    from agentpkg.runtime.trials import episodes

    gif_frames = GifRecorder(loaded.built.world) if gif else None
    results, records = [], []
    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("{task.fields[last]}"), TimeElapsedColumn(), console=console,
                      disable=not show_progress, transient=False) as progress:
            task = progress.add_task(safe_text(loaded.stack.name), total=len(trials), last="")
            for episode in episodes(trials, seed):
                if recorder is not None:
                    recorder.start_episode(episode.index, episode.trial.to_dict())
                result = running.run_episode(episode, gif_frames.on_tick if gif_frames else None)
                if recorder is not None:
                    recorder.end_episode(result)
                results.append(result)
                if hooks is not None:
                    records.append(hooks.episode_record())
                if on_episode is not None:
                    on_episode(result)
                progress.update(task, advance=1,
                                last="success" if result.success else safe_text((result.failure or "")[:60]))
    finally:
        loaded.built.close()
    report = build_report(loaded.stack.name, loaded.lock, results)
    for entry, record in zip(report["episodes"], records):
        entry["perturbation"] = record
    if gif_frames and gif:
        report["gif"] = {"path": str(gif), "frames": gif_frames.save(gif)}
    return report


class _RunCommand(TyperCommand):
    """`runtime run`: its `--transport` help lists the registered transports when help is shown
    (looking them up imports importlib.metadata, which `runtime --help` need not pay for)."""

    def format_help(self, ctx, formatter) -> None:
        for param in self.params:
            if param.name == "transport":
                param.help = f"how the nodes run, one of the registered transports: {transports.help_text()}"
        super().format_help(ctx, formatter)


@app.command(cls=_RunCommand)
def run(
    stack: Path = typer.Argument(..., help="the stack file, or a composite: NAME[@REQ] (installed with what it pins)"),
    trials_file: Path | None = typer.Option(None, "--trials", help="TOML with [[trial]] cubes / goal tables"),
    n_episodes: int | None = typer.Option(None, "--episodes", parser=whole_number(), help="draw N random starts instead"),
    shapes: str | None = typer.Option(None, "--shapes", help="--episodes draws goals of these kinds (docs/tasks.md; "
                                                               "default: the kinds the stack's high level declares)"),
    seed: int = typer.Option(0, "--seed", parser=whole_number(), help="seed for random starts and noise"),
    perturbation: str | None = typer.Option(None, "--perturb", help="KEY=VALUE,... e.g. obs_noise=2,latency_ms=25,"
                                            "drop=0.05,cube_mass=1.5,cube_friction=0.7,push=0.04"),
    from_report: Path | None = typer.Option(None, "--from-report", help="run a report's trials again, with its "
                                                                        "seed and perturbations"),
    report_file: Path | None = typer.Option(None, "--report", help="write the JSON report here"),
    gif: Path | None = typer.Option(None, "--gif", help="write an animated GIF of the episodes"),
    record: Path | None = typer.Option(None, "--record", help="write every wire's messages to this MCAP file "
                                                              "(ROS 2 CDR: Foxglove, ros2 bag; docs/recording.md)"),
    gui: bool = typer.Option(False, "--gui", help="show the PyBullet GUI"),
    realtime: bool = typer.Option(False, "--realtime", help="pace the simulation to the wall clock"),
    transport: str = typer.Option("inprocess", "--transport", help="how the nodes run: a registered transport"),
    listen: str | None = typer.Option(None, "--listen", help="zenoh: listen here, e.g. tcp/0.0.0.0:7447 "
                                                                "(default: a free loopback port)"),
    external: list[str] = typer.Option([], "--external", help="zenoh: a node started by hand (`runtime node`)"),
    json_out: bool = typer.Option(False, "--json", help="print the report as JSON"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
) -> None:
    """Run the stack's episodes (checks first; nothing moves if a check fails)."""
    chosen = transports.get(transport)  # an unknown name, or an option it cannot honour: refused at once
    transports.check_supported(chosen, gif=gif is not None, listen=listen is not None, external=bool(external),
                               record=record is not None)
    from agentpkg.runtime.composite import stack_path

    stack = stack_path(stack, registry, require_signed)
    # before anything starts (node processes, agent installs): a run must not end unwritable
    outputs = check_outputs({"--report": report_file, "--gif": gif, "--record": record},
                            inputs=(stack, trials_file, from_report))
    if chosen.prestart is not None:  # e.g. zenoh's node launcher imports and loads while this process does
        chosen.prestart(stack, gui)
    from agentpkg.runtime import perturb, session
    from agentpkg.runtime.report import read_report_run, summary_table, write_report
    from agentpkg.runtime.trials import parse_shapes, trials_from_file

    if trials_file and n_episodes:
        raise ConfigError("give --trials FILE or --episodes N, not both")
    if shapes is not None and (trials_file or from_report):
        raise ConfigError("--shapes narrows the goals --episodes draws; the trials of --trials or --from-report "
                          "are run as they are: leave out --shapes")
    if from_report:
        given = [name for name, value in (("--trials", trials_file), ("--episodes", n_episodes),
                                          ("--perturb", perturbation), ("--seed", seed)) if value]
        if given:
            raise ConfigError(f"--from-report takes the trials, seed and perturbations from the report; "
                              f"leave out {', '.join(given)}")
        trials, seed, perturbations = read_report_run(from_report, stack)
    else:
        trials = trials_from_file(trials_file) if trials_file else None
        perturbations = perturb.parse(perturbation) if perturbation else None
    drawn = parse_shapes(shapes) if shapes is not None else None
    loaded = session.load(stack, gui=gui, registry=registry, require_signed=require_signed)
    try:
        session.check(loaded)
        trials = stack_trials(loaded, trials, str(trials_file or from_report), n_episodes, seed, drawn)
    except BaseException:
        loaded.built.close()
        raise
    for note in loaded.notes:
        err_console.print(safe_text(note))
    outputs.create_folders(lambda text: err_console.print(safe_text(text)))
    report = run_loaded(loaded, trials, seed, realtime=realtime, gif=gif, show_progress=not json_out,
                        transport=transport, listen=listen, external=tuple(external), perturbations=perturbations,
                        record=record)
    if report_file:
        write_report(report, report_file)
    if json_out:
        print_json(report)
    else:
        console.print(summary_table(report))
        if report_file:
            console.print(safe_text(f"report: {report_file}"))
        if gif:
            console.print(safe_text(f"gif: {gif} ({report['gif']['frames']} frames)"))
        if record:
            console.print(safe_text(recording_line(report["recording"])))
    raise_if_failed(report, report_file)


def stack_trials(loaded: session.LoadedStack, trials, source: str, n_episodes: int | None, seed: int,
                 shapes: tuple[str, ...] | None):
    """The episodes' trials, checked against the goal kinds the stack's high level declares
    (`runtime.goal_kinds`): `trials` (from `source`, a trials file or report) as given, else
    `n_episodes` drawn from `shapes` (default: the declared kinds)."""
    from agentpkg.runtime import goal_kinds
    from agentpkg.runtime.trials import random_trials

    declared = goal_kinds.declarations(loaded.agents)
    if trials is None:
        drawn = shapes if shapes is not None else goal_kinds.solvable(declared)
        if not drawn:
            raise ConfigError("the stack's high levels declare no goal kind in common: "
                              + "; ".join(d.says() for d in declared),
                              hint="Use high levels that solve the same goal kinds (docs/tasks.md).")
        goal_kinds.check_shapes(drawn, declared)
        return random_trials(n_episodes or 3, seed, drawn)
    goal_kinds.check_trials(trials, loaded.agents, source)
    return trials


def recording_line(recording: dict) -> str:
    """`recording: run.mcap (5,171 messages on 12 topics, 3 episodes, 212 kB)`."""
    size = recording["bytes"]
    shown = f"{size / 1e6:.1f} MB" if size >= 1e6 else f"{size / 1e3:.0f} kB"
    episodes = recording["episodes"]
    return (f"recording: {recording['path']} ({recording['messages']:,} messages on {recording['topics']} topics, "
            f"{episodes} episode{'s' if episodes != 1 else ''}, {shown})")


def raise_if_failed(report: dict, report_file: Path | None) -> None:
    """A run with a failed episode exits 1 (after the report is written): CI must not read it as success."""
    total = report["summary"]["episodes"]
    failed = total - report["summary"]["successes"]
    if failed:
        where = f" (report: {report_file})" if report_file else ""
        raise RuntimeFailure(f"{failed} of {total} episode{'s' if total != 1 else ''} failed{where}")
