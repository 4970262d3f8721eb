"""The run report (a fixed JSON format that scripts rely on) and the summary table.

    {"stack": ..., "lock": {name: {"version", "sha256"}},
     "episodes": [{"index", "trial": {"cubes", "goal_cells", "shape", "goal" (towers only)}, "success",
                   "high_steps", "sim_time_s", "wall_time_s", "failure"}],
     "summary": {"episodes", "successes", "success_rate", "sim_time_s", "wall_time_s",
                 "real_time_factor"}}
"""
from __future__ import annotations

import json
from pathlib import Path

from rich.table import Table

from client.cli.output import safe_text
from manifests.manifest import write_atomic
from runtime.scheduler import EpisodeResult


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


def write_report(report: dict, path: Path) -> None:
    write_atomic(Path(path), (json.dumps(report, indent=2) + "\n").encode())


def summary_table(report: dict) -> Table:
    # failure reasons can carry node (agent) text: every cell is shown as text, never as markup
    table = Table(title=safe_text(f"{report['stack']}: {report['summary']['successes']}/"
                                  f"{report['summary']['episodes']} stacked, real-time factor "
                                  f"{report['summary']['real_time_factor']}"))
    for column in ("#", "cubes", "goal cells", "shape", "result", "high steps", "sim s", "wall s"):
        table.add_column(column)
    for e in report["episodes"]:
        result = "[green]success[/green]" if e["success"] else f"[red]{safe_text(e['failure'])}[/red]"
        table.add_row(str(e["index"]), str(e["trial"]["cubes"]), str(e["trial"]["goal_cells"]),
                      str(e["trial"]["shape"]), result,
                      str(e["high_steps"]), f"{e['sim_time_s']:.1f}", f"{e['wall_time_s']:.2f}")
    return table
