"""Shared CLI output: the rich console, JSON printing, and the readable agent summary."""
from __future__ import annotations

import json
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from manifests.manifest import AgentManifest

console = Console(highlight=False)


def print_json(data: Any) -> None:
    # plain print: JSON for machines must not be re-wrapped or coloured
    print(json.dumps(data, indent=2, sort_keys=True, default=str))


ROLE_SHORT = {"observation": "obs", "goal": "goal", "action": "action"}


def _range_text(port) -> str:
    bounds = port.bounds()
    if bounds is None:
        return ""
    low, high = bounds
    if len(set(low)) == 1 and len(set(high)) == 1:
        return f"[{low[0]:.4g}, {high[0]:.4g}]"
    return "[" + ", ".join(f"{lo:.3g}..{hi:.3g}" for lo, hi in zip(low, high)) + "]"


def port_lines(manifest: AgentManifest) -> list[str]:
    """One line per port: `obs    goal   position3d [3] float32 m @ base_link  range ...` (fits 80 columns)."""
    width = max(len(p.name) for p in manifest.ports)
    lines = []
    for port in manifest.ports:
        extra = f" n={port.n}" if port.n else ""
        bounds = _range_text(port)
        lines.append(f"  {ROLE_SHORT[port.role]:<6} {port.name:<{width}}  {port.summary()}{extra}"
                     + (f"  range {bounds}" if bounds else ""))
    return lines


def print_manifest_summary(manifest: AgentManifest, digest: str | None = None, extra: dict | None = None) -> None:
    console.print(f"[bold]{manifest.name}[/bold] {manifest.version}  ({manifest.level} level)  {manifest.license}")
    console.print(manifest.description)
    if digest:
        console.print(f"sha256: {digest}")
    for key, value in (extra or {}).items():
        console.print(f"{key}: {value}")
    console.print(f"rate: {manifest.rate.hz:g} Hz ± {manifest.rate.tolerance:.0%} ({manifest.rate.mode})")
    if manifest.embodiment:
        e = manifest.embodiment
        console.print(f"embodiment: {e.robot}, {e.dof} DOF: {', '.join(e.joints)}")
    console.print(f"policy: {manifest.policy.file} ({manifest.policy.format}), output '{manifest.policy.output}' "
                  f"-> {manifest.policy.action} via {manifest.policy.transform}")
    console.print("ports:")
    for line in port_lines(manifest):
        console.print(escape(line), soft_wrap=True)
    if manifest.training:
        t = manifest.training
        console.print(f"training: {t.algorithm} ({t.library} {t.library_version}), config {t.config}, "
                      f"{t.steps:,} steps in {t.wall_time_s:.0f} s on {t.hardware}, seed {t.seed}")
    if manifest.evaluation:
        table = Table(title="evaluation")
        for column in ("metric", "value", "episodes", "where"):
            table.add_column(column)
        for e in manifest.evaluation:
            table.add_row(e.metric, f"{e.value:.4g}", str(e.episodes), e.where)
        console.print(table)
