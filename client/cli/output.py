"""Shared CLI output: the rich console, JSON printing, and the readable agent summary."""
from __future__ import annotations

import json
from typing import Any

from rich.console import Console
from rich.table import Table

from manifests.manifest import AgentManifest

console = Console(highlight=False)


def print_json(data: Any) -> None:
    # plain print: JSON for machines must not be re-wrapped or coloured
    print(json.dumps(data, indent=2, sort_keys=True, default=str))


def ports_table(manifest: AgentManifest) -> Table:
    table = Table(title="ports", show_lines=False)
    for column in ("role", "name", "type", "shape", "dtype", "unit", "frame", "range"):
        table.add_column(column)
    for port in manifest.ports:
        bounds = port.bounds()
        if bounds is None:
            shown = ""
        elif len(set(bounds[0])) == 1 and len(set(bounds[1])) == 1:
            shown = f"[{bounds[0][0]:g}, {bounds[1][0]:g}]"
        else:
            shown = "per element"
        extra = f" n={port.n}" if port.n else ""
        table.add_row(port.role, port.name, port.type + extra, str(port.shape), port.dtype, port.unit,
                      port.frame or "", shown)
    return table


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
    console.print(ports_table(manifest))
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
