"""Shared CLI output: the rich console, JSON printing, the readable agent summary, and `safe_text`.

Text that came from a package or a server (names, descriptions, units, error messages that echo
them) goes through `safe_text` before it reaches the terminal: a description could otherwise set
the window title, clear the screen, hide text behind bidi overrides or inject rich markup and links.
"""
from __future__ import annotations

import json
import re
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

if TYPE_CHECKING:  # only for annotations: importing the manifest models costs every command start-up
    from agentpkg.manifests.manifest import AgentManifest

console = Console(highlight=False, emoji=False)

# C0 controls (ESC, BEL, CR, backspace...) but tab and newline, DEL, C1 (8-bit CSI/OSC), and the
# bidi embeddings/overrides/isolates and line separators that reorder or break what a reader sees.
_UNSAFE = "\x00-\x08\x0b-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028\u2029\u202a-\u202e\u2066-\u2069"
_UNSAFE_MULTILINE = re.compile(f"[{_UNSAFE}]")
_UNSAFE_ONE_LINE = re.compile(f"[\t\n{_UNSAFE}]")


def _visible(match: re.Match) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def safe_text(value: object, *, multiline: bool = False, markup: bool = True) -> str:
    """`value` as inert text: every control character shown as a visible escape (`\\x1b`), rich markup escaped.

    An escape sequence loses its ESC, so it prints as harmless characters instead of acting on the
    terminal. `multiline` keeps newlines and tabs (a description); otherwise they are escaped too, so
    one value stays on one line (a table cell, a name). `markup=False` for plain (non-rich) output.
    """
    text = "" if value is None else str(value)
    text = (_UNSAFE_MULTILINE if multiline else _UNSAFE_ONE_LINE).sub(_visible, text)
    return escape(text) if markup else text


def print_json(data: Any) -> None:
    # plain print: JSON for machines must not be re-wrapped or coloured
    print(json.dumps(data, indent=2, sort_keys=True, default=str))


ROLE_SHORT = {"observation": "obs", "goal": "goal", "action": "action", "state": "state"}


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
    # every field here came from a package (or a registry's answer about one): printed via safe_text
    def line(text: str) -> None:
        console.print(safe_text(text), soft_wrap=True)

    console.print(f"[bold]{safe_text(manifest.name)}[/bold] "
                  + safe_text(f"{manifest.version}  ({manifest.level} level)  {manifest.license}"))
    console.print(safe_text(manifest.description, multiline=True))
    if digest:
        line(f"sha256: {digest}")
    for key, value in (extra or {}).items():
        line(f"{key}: {value}")
    line(f"rate: {manifest.rate.hz:g} Hz ± {manifest.rate.tolerance:.0%} ({manifest.rate.mode})")
    if manifest.goal_kinds:
        line(f"goal kinds: {', '.join(manifest.goal_kinds)} (what `runtime run --episodes` draws for its stacks)")
    if manifest.embodiment:
        e = manifest.embodiment
        line(f"embodiment: {e.robot}, {e.dof} DOF: {', '.join(e.joints)}")
    if manifest.environment:
        env = manifest.environment
        made = (f", made by importing {env.module}" if env.module else
                f", made by calling {env.entry_point}" if env.entry_point else "")
        line(f"environment: {env.id}" + (f" (version {env.version})" if env.version else "") + made)
    line(f"policy: {manifest.policy.file} ({manifest.policy.format}), output '{manifest.policy.output}' "
         f"-> {manifest.policy.action} via {manifest.policy.transform}")
    line("ports:")
    for port_line in port_lines(manifest):
        line(port_line)
    if manifest.training:
        t = manifest.training
        line(f"training: {t.algorithm} ({t.library} {t.library_version}), config {t.config}, "
             + ("unknown steps" if t.steps is None else f"{t.steps:,} steps") + " in "
             + (f"{t.wall_time_s:.0f} s" if t.wall_time_s is not None else "unknown time")
             + (f" ({t.cpu_time_s:.0f} s CPU)" if t.cpu_time_s is not None else "")
             + f" on {t.hardware}, seed {t.seed}")
        line("learned from: " + (t.method or "not recorded")
             + (f": {t.method_detail}" if t.method_detail else ""))
    if manifest.evaluation:
        table = Table(title="evaluation")
        for column in ("metric", "value", "episodes", "where"):
            table.add_column(column)
        for entry in manifest.evaluation:
            table.add_row(safe_text(entry.metric), f"{entry.value:.4g}", str(entry.episodes), safe_text(entry.where))
        console.print(table)


def print_certificate(view) -> None:
    """A `client.certificates.CertificateView`: what the registry measured, and the claims set against it."""
    from agentpkg.client.certificates import claim_text

    def line(text: str) -> None:
        console.print(safe_text(text), soft_wrap=True)

    fields = view.fields or {}
    if view.status == "missing":
        line(f"certificate: none ({'; '.join(view.problems)})")
    elif view.status == "invalid":
        line("certificate: REFUSED: " + "; ".join(view.problems))
    else:
        line(f"certificate: {fields['status']}, issued {fields['issued_at']} by agentpkg {fields['agentpkg_version']}, "
             f"signed by registry key {view.key_id} (verified)")
        if fields.get("reason"):
            line(f"  {fields['reason']}")
        for run in fields["evaluations"]:
            where = f" on {run['robot']}" if run["robot"] else ""
            if run["status"] != "measured":
                line(f"  {run['evaluator']}{where}: failed: {run['reason']}")
                continue
            seed = f", seed {run['seed']}" if run["seed"] is not None else ""
            figures = ", ".join(f"{k} {v:.2f}" if k.startswith(("within", "success")) else f"{k} {v:.3g}"
                                for k, v in run["metrics"].items())
            line(f"  {run['evaluator']} r{run['revision']}{where}: {run['episodes']} episodes{seed}: {figures}")
    for row in view.claims:
        line(f"  {row['evaluator']}: {claim_text(row)}")
