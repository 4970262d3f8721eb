"""`agentpkg eval NAME_OR_DIR --env ENV_ID`: the packaged ONNX policy in a Gymnasium env; `--write` records it."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import OfflineOption, RegistryOption, whole_number
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.manifests.errors import ConfigError

# client.evaluate's limit, for the help text; not imported from there because client.evaluate
# loads onnxruntime and gymnasium (tests/test_cli_startup.py checks that the two agree)
MAX_EPISODES = 100_000


@app.command("eval")
def eval_(
    agent: str = typer.Argument(..., help="NAME or NAME@REQ from the registry, or an agent folder / .agent archive"),
    env: str = typer.Option(None, "--env", help="Gymnasium environment id (default: the environment id in the manifest)"),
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
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from agentpkg.client.agent import load
    from agentpkg.client.evaluate import environment_of, evaluate, write_evaluation

    folder = Path(agent)
    if write and not folder.is_dir():
        raise ConfigError(f"--write records the result in an agent folder's agent.toml, and '{agent}' is not a "
                          "folder", hint="Published versions are immutable; evaluate the source folder to record it.")
    loaded = load(folder if folder.is_dir() else agent, registry=registry, offline=offline or None)
    env_id = env or environment_of(loaded)
    if not env_id:
        raise ConfigError(f"{loaded.name} {loaded.version} declares no environment: give one with --env ENV_ID")
    if not json_out:
        for warning in loaded.warnings:  # what verify found legal but suspicious (package text: shown inert)
            err_console.print(f"[yellow]warning:[/yellow] {safe_text(warning)}")
    progress = Progress(TextColumn(f"{loaded.name} in {safe_text(env_id)}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("episodes"), TimeRemainingColumn(), console=err_console, transient=True,
                        disable=json_out)
    with progress:
        task = progress.add_task("eval", total=episodes)
        result = evaluate(loaded, env_id, episodes=episodes, seed=seed, max_steps=max_steps,
                          progress=lambda done, _total: progress.update(task, completed=done))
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
