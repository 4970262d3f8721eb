"""What the `runtime robot` commands share: the --robots option and how they print."""
from __future__ import annotations

import typer

from agentpkg.client.cli.output import console, safe_text

RobotsOption = typer.Option(None, "--robots", help="a folder of <name>/robot.toml, searched after the shipped "
                                                   "robots (default: AGENTPKG_ROBOTS, then $AGENTPKG_HOME/robots)")


def _say(text: str) -> None:
    console.print(safe_text(text, markup=False), soft_wrap=True, highlight=False, markup=False)  # "[arm]" stays


def _numbers(values) -> str:
    return "[" + ", ".join(f"{round(float(v), 6) + 0.0:.4g}" for v in values) + "]"  # + 0.0: no "-0"
