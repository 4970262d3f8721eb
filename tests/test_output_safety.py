"""Text from a package or a server reaches the terminal as text: no escape codes, no rich markup.

A hostile description (an OSC that sets the window title, a screen clear, rich markup and a link,
a bidi override, an 8-bit CSI) is put into the registry's database row (or an install marker)
directly, past any validation at publish, because the display must be safe regardless.
"""
from __future__ import annotations

import io
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w
from rich.console import Console
from sqlalchemy import select

from agentpkg.client.cli.output import safe_text
from agentpkg.client.settings import get_settings
from agentpkg.client.store import MARKER
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.db import TokenRow, VersionRow
from agentpkg.registry_server.service import RegistryService
from tests.factory import write_high_agent

BIN = Path(sys.executable).parent
ESCAPES = "\u001b]0;PWNED\u0007\u001b[2J"
MARKUP = "[bold red]RED[/bold red] [link=https://evil.example]click[/link]"
HOSTILE = f"{ESCAPES} {MARKUP} \u202egnp.exe \u009b31m del\u007f cr\rend"
# characters that must never reach a terminal from package text (newline/tab allowed in descriptions)
FORBIDDEN = ["\u001b", "\u0007", "\u009b", "\u202e", "\u007f", "\r"]


def cli(name: str, *args: str) -> subprocess.CompletedProcess:
    # wide enough that a table cell is not wrapped in the middle of what the test looks for
    env = {**os.environ, "COLUMNS": "1000"}
    return subprocess.run([str(BIN / name), *args], capture_output=True, text=True, timeout=120, env=env)


def assert_inert(text: str) -> None:
    for char in FORBIDDEN:
        assert char not in text, f"{char!r} reached the terminal: {text!r}"


def set_description(service, name: str, description: str) -> None:
    """Rewrites the published row's description and stored manifest, bypassing publish checks
    (through the registry's own engine, so SQLite and PostgreSQL alike)."""
    with service.sessions() as session:
        row = session.scalar(select(VersionRow).where(VersionRow.name == name))
        manifest = tomllib.loads(row.manifest_toml)
        manifest["description"] = description
        row.description, row.manifest_toml = description, tomli_w.dumps(manifest)
        session.commit()


@pytest.fixture
def hostile_registry(registry_env):
    folder = write_high_agent(registry_env.tmp / "high_evil", None)
    with registry_env.open() as registry:
        registry.publish(folder)
    set_description(registry_env.service, "high_test", HOSTILE)
    return registry_env


def test_safe_text_leaves_nothing_a_terminal_acts_on():
    shown = safe_text(HOSTILE)
    assert_inert(shown)
    assert "\\x1b]0;PWNED\\x07\\x1b[2J" in shown and "\\u202e" in shown and "\\x9b" in shown
    out = io.StringIO()
    Console(file=out, force_terminal=True, width=1000, highlight=False).print(shown)
    printed = out.getvalue()
    assert "\u001b]" not in printed and "\u0007" not in printed and "\u001b[2J" not in printed
    assert MARKUP in printed  # the markup is shown as the characters it is made of
    assert "\u001b]8;" not in printed  # no terminal hyperlink


def test_safe_text_keeps_lines_only_where_asked():
    assert safe_text("one\ntwo\tthree", multiline=True) == "one\ntwo\tthree"
    assert safe_text("one\ntwo\tthree") == "one\\x0atwo\\x09three"
    assert safe_text("[b]x[/b]", markup=False) == "[b]x[/b]" and safe_text(None) == ""


def test_search_shows_a_hostile_description_as_text(hostile_registry):
    proc = cli("agentpkg", "search", "high")
    assert proc.returncode == 0, proc.stderr
    assert_inert(proc.stdout + proc.stderr)
    assert "high_test" in proc.stdout
    assert MARKUP in proc.stdout and "\\x1b]0;PWNED\\x07" in proc.stdout


def test_info_shows_hostile_markup_as_text(hostile_registry):
    set_description(hostile_registry.service, "high_test", MARKUP)
    proc = cli("agentpkg", "info", "high_test")
    assert proc.returncode == 0, proc.stderr
    assert MARKUP in proc.stdout


def test_info_never_lets_escape_codes_through(hostile_registry):
    """Shown escaped, or refused as an invalid manifest if validation refuses control characters."""
    proc = cli("agentpkg", "info", "high_test")
    assert_inert(proc.stdout + proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    if proc.returncode == 0:
        assert "\\x1b]0;PWNED\\x07\\x1b[2J" in proc.stdout and MARKUP in proc.stdout
    else:
        assert proc.returncode == 1 and "error:" in proc.stderr


def test_token_list_shows_a_hostile_token_description_as_text(tmp_path, monkeypatch):
    """A token description comes back from the registry: rich markup in it stays characters in the table."""
    registry = tmp_path / "registry"
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(registry))
    service = RegistryService(RegistryConfig.for_folder(registry))
    service.create_token(["publish:x_*"], MARKUP)
    with service.sessions() as session:  # past the server's own checks: the display must be safe regardless
        row = session.scalar(select(TokenRow))
        row.description = HOSTILE
        session.commit()
    service.close()
    proc = cli("agentpkg", "token", "list")
    assert proc.returncode == 0, proc.stderr
    assert_inert(proc.stdout + proc.stderr)
    assert MARKUP in proc.stdout and "\\x1b]0;PWNED\\x07" in proc.stdout


def test_list_shows_hostile_store_text_as_text(tmp_path, monkeypatch):
    """A store path with escape codes and markup, and a forged install marker: all shown inert."""
    from agentpkg.client.registry import open_registry

    monkeypatch.setenv("AGENTPKG_HOME", str(tmp_path / "home\u001b]0;PWNED\u0007[bold]x"))
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
        registry.install("high_test")
    forged = get_settings().store_dir / "evil" / "1.0.0"
    forged.mkdir(parents=True)
    (forged / MARKER).write_text(  # the store may ignore a marker like this; if it lists it, inert
        '{"name": "evil\\u001b]0;PWNED\\u0007", "version": "1.0.0\\u001b[2J", "sha256": "ab"}')
    proc = cli("agentpkg", "list")
    assert proc.returncode == 0, proc.stderr
    assert_inert(proc.stdout + proc.stderr)
    assert "high_test" in proc.stdout and "home\\x1b]0;PWNED\\x07[bold]x" in proc.stdout


def test_runtime_error_echoing_hostile_text_is_escaped(tmp_path):
    from agentpkg.client.registry import open_registry

    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
    stack = {
        "name": "grid_test",
        "world": {"kind": "grid", "physics_hz": 1.0},
        "nodes": {"high": {"agent": "high_test@^1", "trigger": "world.step_done"}},
        "wires": [{"from": "world.occupancy", "to": "high.occ\u001b]0;PWNED\u0007[red]x[/red]"},
                  {"from": "high.action", "to": "world.action"}],
    }
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(stack))
    proc = cli("runtime", "check", str(path))
    assert proc.returncode == 1
    assert_inert(proc.stdout + proc.stderr)
    assert "\\x1b]0;PWNED\\x07[red]x[/red]" in proc.stderr
    assert "\\x0a" not in proc.stderr and "\n  - " in proc.stderr  # an error's own lines stay lines
