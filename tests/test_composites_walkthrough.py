"""docs/composites.md's walk-through runs as printed: every `$ ` command of its "Walk-through"
section, in order, in a shell whose home is a temporary folder (a fresh `~/.agentpkg`), from the
repository. Each command's printed lines must match what it prints now (numbers, digests and the
home folder aside); a run is compared by its summary's title, after the progress display. The one
command shown refused must be refused, with the message shown."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.test_robots_walkthrough import commands, masked

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "composites.md"
SECTION = "## Walk-through"


def walkthrough() -> str:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(SECTION)
    return text[start:text.index("\n## ", start + len(SECTION))]


def test_the_composites_walkthrough_runs_as_printed(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("AGENTPKG_")}
    env.update(HOME=str(home), PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}", COLUMNS="200")
    steps = commands(walkthrough())
    assert len(steps) >= 9 and any(c.startswith("runtime run examples/assistant_stack.toml") for c, _ in steps)
    for command, expected in steps:
        done = subprocess.run(["bash", "-c", command], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        said = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
        shown = [line for line in expected if line.strip()]
        assert "Traceback" not in done.stderr, (command, done.stderr)
        if shown and shown[0].startswith("error: "):
            assert done.returncode == 1, (command, said)
        else:
            assert done.returncode == 0, f"$ {command}\n{done.stdout}\n{done.stderr}"
        if command.startswith("runtime run "):
            title = [masked(line, home) for line in said if "succeeded" in line]
            assert title == [masked(line, home) for line in shown if "succeeded" in line], (command, said)
        else:
            assert [masked(line, home) for line in said[:len(shown)]] == [masked(line, home) for line in shown], \
                (command, said)
