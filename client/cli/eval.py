"""`agentpkg eval NAME_OR_DIR [--env ENV]`: the packaged ONNX policy in a Gymnasium env; `--write` records it.

The environment is `--env` (an id, or `module:EnvId`), `--env-entry-point module:Class`, or the
manifest's `[environment]` (client/environments.py makes each). Progress goes to stderr: a bar on a
terminal, otherwise one line per episode (every Nth past 100 episodes), so a log shows it too.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import OfflineOption, RegistryOption, whole_number
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.manifests.errors import ConfigError

# client.evaluate's limit, for the help text; not imported from there because client.evaluate
# loads onnxruntime and gymnasium (tests/test_cli_startup.py checks that the two agree)
MAX_EPISODES = 100_000
PROGRESS_LINES = 100  # at most about this many progress lines when stderr is not a terminal


@app.command("eval")
def eval_(
    agent: str = typer.Argument(..., help="NAME or NAME@REQ from the registry, or an agent folder / .agent archive"),
    env: str = typer.Option(None, "--env", help="Gymnasium environment id, or MODULE:EnvId to import MODULE first "
                                                "(default: the manifest's [environment])"),
    env_entry_point: str = typer.Option(None, "--env-entry-point", help="MODULE:Class, an environment registered "
                                                                        "nowhere (made by calling the class)"),
    episodes: int = typer.Option(10, "--episodes", "-n", parser=whole_number(), help=f"episodes to run (1..{MAX_EPISODES:,})"),
    seed: int = typer.Option(0, "--seed", parser=whole_number(), help="episode i is reset with seed + i"),
    max_steps: int = typer.Option(None, "--max-steps", parser=whole_number(), help="steps per episode (default: the env's time limit)"),
    write: bool = typer.Option(False, "--write", help="record the result in the folder's agent.toml"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    registry: RegistryOption = None,
    offline: OfflineOption = False,
) -> None:
    """Evaluate an agent's packaged policy (never a training-library model) in a Gymnasium environment."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies would make every one of them slow to start
    from agentpkg.client.agent import load
    from agentpkg.client.environments import describe, environment_option
    from agentpkg.client.evaluate import environment_of, evaluate, write_evaluation

    folder = Path(agent)
    if write and not folder.is_dir():
        raise ConfigError(f"--write records the result in an agent folder's agent.toml, and '{agent}' is not a "
                          "folder", hint="Published versions are immutable; evaluate the source folder to record it.")
    given = environment_option(env, env_entry_point)
    loaded = load(folder if folder.is_dir() else agent, registry=registry, offline=offline or None)
    environment = given or environment_of(loaded)
    if environment is None:
        raise ConfigError(f"{loaded.name} {loaded.version} declares no environment: give one with --env ENV_ID",
                          hint="Or --env MODULE:EnvId, or --env-entry-point MODULE:Class for an env of your own.")
    if not json_out:
        for warning in loaded.warnings:  # what verify found legal but suspicious (package text: shown inert)
            err_console.print(f"[yellow]warning:[/yellow] {safe_text(warning)}")
        imported = environment.module or (environment.entry_point or "").partition(":")[0]
        if given is None and imported:  # package text names the module: say what runs
            err_console.print(f"importing {safe_text(imported, markup=False)} (installed here), which "
                              f"{loaded.name}'s [environment] names, to make {safe_text(environment.id, markup=False)}",
                              markup=False)
    label = f"{loaded.name} in {safe_text(describe(environment))}"
    with _progress(label, episodes, quiet=json_out) as progress:
        result = evaluate(loaded, environment, episodes=episodes, seed=seed, max_steps=max_steps, progress=progress)
    written = write_evaluation(folder, result) if write else None
    if json_out:
        data = result.to_dict()
        data["written"] = str(written) if written else None
        print_json(data)
        return
    success = "" if result.success_rate is None else f", success rate {result.success_rate:.1%}"
    console.print(f"{result.agent} {result.version} in {safe_text(result.where)}, {result.episodes} episodes "
                  f"(seeds {seed}..{seed + episodes - 1}):", soft_wrap=True)
    console.print(f"mean return {result.mean_return:.4g} ± {result.std_return:.3g}, mean length "
                  f"{result.mean_length:.1f}{success}", soft_wrap=True)
    console.print(f"package sha256 {result.sha256}")
    if written:
        console.print(f"recorded as {safe_text('[[evaluation]]')} mean_return in {safe_text(written)}", soft_wrap=True)


class _progress:
    """The episodes done, on stderr: rich's bar on a terminal; elsewhere (a log, a pipe, CI) a plain line per
    episode, or every Nth past PROGRESS_LINES episodes, and always the last; nothing with --json."""

    def __init__(self, label: str, episodes: int, *, quiet: bool):
        self.label, self.episodes, self.quiet = label, episodes, quiet
        self.every = max(1, -(-episodes // PROGRESS_LINES))
        self.bar: Any = None  # a rich Progress on a terminal
        self.start = time.perf_counter()

    def __enter__(self):
        if self.quiet:
            return None
        if err_console.is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn(self.label), BarColumn(), MofNCompleteColumn(), TextColumn("episodes"),
                                TimeRemainingColumn(), console=err_console, transient=True)
            self.bar.__enter__()
            self.task = self.bar.add_task("eval", total=self.episodes)
        return self.update

    def update(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done)
        elif done % self.every == 0 or done == total:
            err_console.print(f"{self.label}: episode {done}/{total} ({time.perf_counter() - self.start:.1f} s)")

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)
