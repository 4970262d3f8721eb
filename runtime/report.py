"""The run report (a fixed JSON format that scripts rely on) and the summary table.

    {"stack": ..., "lock": {name: {"version", "sha256"}},
     "episodes": [{"index", "trial": {"cubes", "goal_cells", "shape", "goal" (towers only)}, "success",
                   "high_steps", "sim_time_s", "wall_time_s", "failure"}],
     "summary": {"episodes", "successes", "success_rate", "sim_time_s", "wall_time_s",
                 "real_time_factor"},
     "seed": ..., "perturbations": {KEY: value for every runtime.perturb key, "seed", "derived"?}}

`runtime run` adds the last two (and, in a perturbed run, each episode's `perturbation` facts:
messages and drops on the wires, the push), so `read_report_run` can run a report again.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from rich.table import Table

from agentpkg.client.cli.output import safe_text
from agentpkg.manifests.errors import ConfigError, StackError
from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.manifests.stack import load_stack
from agentpkg.manifests.toml_safe import load_json, read_bounded
from agentpkg.runtime.scheduler import EpisodeResult

if TYPE_CHECKING:
    from agentpkg.runtime.tasks.stacking.trial import Trial


def build_report(stack_name: str, lock: dict, results: list[EpisodeResult], extra: dict | None = None) -> dict:
    sim = sum(r.sim_time_s for r in results)
    wall = sum(r.wall_time_s for r in results)
    successes = sum(r.success for r in results)
    report = {
        "stack": stack_name,
        "lock": lock,
        "episodes": [r.to_dict() for r in results],
        "summary": {
            "episodes": len(results),
            "successes": successes,
            "success_rate": successes / len(results) if results else 0.0,
            "sim_time_s": round(sim, 4),
            "wall_time_s": round(wall, 4),
            "real_time_factor": round(sim / wall, 3) if wall > 0 else None,
        },
    }
    report.update(extra or {})
    return report


MAX_REPORT_BYTES = 64 * 1024 * 1024  # ~1-2 kB an episode: far more than the most episodes a report may hold


def read_report_run(path: Path, stack_path: Path) -> tuple[list[Trial], int, dict]:
    """(trials, seed, perturbations) of a report written by `runtime run`, to run it again.

    Read like any input from elsewhere: a regular file of at most `MAX_REPORT_BYTES`
    (`manifests.toml_safe.read_bounded`: /dev/zero or a FIFO is refused unread), JSON within
    `load_json`'s bounds (nesting, finite numbers, 64-bit integers), its trials validated by the
    trials file's model (`runtime.trials.trials_from_report`) and its perturbations by `perturb.resolve`.
    """
    from agentpkg.runtime import perturb
    from agentpkg.runtime.trials import trials_from_report

    fix = f"Give a report that `runtime run --report FILE` wrote for {stack_path}."
    try:
        raw = read_bounded(path, "run report", ConfigError, max_bytes=MAX_REPORT_BYTES)
        report = load_json(raw, str(path), "run report", ConfigError, max_bytes=MAX_REPORT_BYTES)
    except ConfigError as error:
        raise ConfigError(error.message, hint=fix) from None
    if not isinstance(report, dict) or not all(k in report for k in ("stack", "episodes", "perturbations")):
        raise ConfigError(f"{path}: not a run report with its perturbations (no 'stack', 'episodes' or "
                          "'perturbations'; reports before --perturb existed cannot be re-run)", hint=fix)
    stack = load_stack(stack_path)[0]
    if report["stack"] != stack.name:
        raise ConfigError(f"{path} is a report of the stack '{safe_text(str(report['stack']))}', and {stack_path} "
                          f"is '{stack.name}'", hint=fix)
    recorded = report["perturbations"]
    try:
        if not isinstance(recorded, dict):
            raise TypeError("perturbations is not a table")
        seed = recorded["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"seed {seed!r} is not an integer")
        values = perturb.resolve({key: value for key, value in recorded.items() if key in perturb.KEYS})
    except ConfigError as error:
        raise ConfigError(f"{path}: perturbations: {error.message}", hint=fix) from None
    except (KeyError, TypeError) as error:
        raise ConfigError(f"{path}: damaged run report ({error})", hint=fix) from None
    if isinstance(report["episodes"], list) and not report["episodes"]:
        raise ConfigError(f"{path}: the report has no episodes to run again", hint=fix)
    try:
        trials = trials_from_report(report, str(path))
    except StackError as error:
        raise ConfigError(error.message, problems=error.problems, hint=fix) from None
    return trials, seed, values


def write_report(report: dict, path: Path) -> None:
    write_atomic(Path(path), (json.dumps(report, indent=2) + "\n").encode())


def summary_table(report: dict) -> Table:
    # failure reasons can carry node (agent) text: every cell is shown as text, never as markup
    table = Table(title=safe_text(f"{report['stack']}: {report['summary']['successes']}/"
                                  f"{report['summary']['episodes']} succeeded, real-time factor "
                                  f"{report['summary']['real_time_factor']}"))
    for column in ("#", "cubes", "goal cells", "shape", "result", "high steps", "sim s", "wall s"):
        table.add_column(column)
    for e in report["episodes"]:
        result = "[green]success[/green]" if e["success"] else f"[red]{safe_text(e['failure'])}[/red]"
        table.add_row(str(e["index"]), str(e["trial"]["cubes"]), str(e["trial"]["goal_cells"]),
                      str(e["trial"].get("shapes", e["trial"]["shape"])), result,  # a goal sequence: each phase's
                      str(e["high_steps"]), f"{e['sim_time_s']:.1f}", f"{e['wall_time_s']:.2f}")
    return table
