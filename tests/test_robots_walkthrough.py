"""docs/robots.md's "Add your arm, step by step" runs as printed: every `$ ` command of the walk-through,
in order, in a shell whose home is a temporary folder (so `~/.agentpkg` is fresh), from a working folder
holding the repository files the commands name (tests/robots/gen3, examples/, agents/high_stacking).

The only changes to the printed commands are `SMOKE`'s: the training runs a few seconds instead of the
default recipe the page prints (`--steps` and fewer physics goals), and the evaluations use fewer goals.
With such an agent the trained-agent stack's episodes fail, so that one command may exit 1 saying so
(it must not be refused). Each command's first printed line (its last for the training, whose
progress lines depend on the steps; a run's summary title) must match what it prints now, numbers,
digests and the home and repository folders aside."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "robots.md"
SECTION = "## Add your arm, step by step"
TRAIN = "python -m agentpkg.agents.low_reach.train --robot gen3"
SMOKE = {  # printed command (start) -> what the test appends or replaces
    TRAIN: (TRAIN, f"{TRAIN} --steps 2048 --envs 64 --physics-episodes 2"),
    "runtime reach": ("--episodes 200", "--episodes 2"),
    "runtime run gen3_stack.toml": ("--episodes 3", "--episodes 1"),
    "runtime run gen3_ik_stack.toml": ("--episodes 3", "--episodes 1"),
}
MAY_FAIL = "runtime run gen3_stack.toml"  # a smoke-trained agent reaches nothing: its episode fails, not refused


def walkthrough() -> str:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(SECTION)
    end = text.index("\n## ", start + len(SECTION))
    return text[start:end]


def blocks(section: str, language: str = "") -> list[list[str]]:
    """The fenced blocks of `language` ("" for command transcripts), as lists of lines."""
    found, current, fence = [], None, None
    for line in section.splitlines():
        if fence is None and line.startswith("```"):
            fence, current = line[3:].strip(), []
        elif fence is not None and line.strip() == "```":
            if fence == language:
                found.append(current)
            fence, current = None, None
        elif current is not None:
            current.append(line)
    return found


def commands(section: str) -> list[tuple[str, list[str]]]:
    """(command, printed output lines) for every `$ ` line; a trailing backslash continues a command."""
    steps: list[tuple[str, list[str]]] = []
    for block in blocks(section):
        pending = ""
        for line in block:
            if pending:
                pending += " " + line.strip()
            elif line.startswith("$ "):
                pending = line[2:]
            elif steps:
                steps[-1][1].append(line)
                continue
            if pending.endswith("\\"):
                pending = pending[:-1].rstrip()
                continue
            if pending:
                steps.append((pending, []))
                pending = ""
    return steps


def smoke(command: str) -> str:
    for start, (old, new) in SMOKE.items():
        if command.startswith(start):
            return command.replace(old, new, 1)
    return command


def masked(line: str, home: Path) -> str:
    """A printed line without what varies from run to run: the home folder, digests, numbers, spacing."""
    line = line.replace(str(home), "~").replace(f"{ROOT}/", "")
    line = re.sub(r"[0-9a-f]{16,}(\.\.\.)?", "<sha>", line)
    line = re.sub(r"(\d[\d,]*(\.\d+)?(e-?\d+)?|None|n/a)( s\b)?", "#", line)  # a time may be n/a
    return " ".join(line.split())


@pytest.fixture
def workdir(tmp_path):
    work = tmp_path / "work"
    for part in ("tests/robots/gen3", "agents/high_stacking"):
        shutil.copytree(ROOT / part, work / part, ignore=shutil.ignore_patterns("__pycache__"))
    (work / "examples").mkdir()
    for name in ("ur5e_stack.toml", "ur5e_ik_stack.toml"):
        shutil.copy(ROOT / "examples" / name, work / "examples" / name)
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("AGENTPKG_")}
    env.update(HOME=str(home), PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}",
               PYTHONPATH=str(ROOT), COLUMNS="200")
    return work, home, env


def test_the_walkthrough_robot_file_is_the_one_in_the_repository():
    tomls = [b for b in blocks(walkthrough(), "toml") if b and b[0] == "# ~/.agentpkg/robots/gen3/robot.toml"]
    assert len(tomls) == 1
    assert "\n".join(tomls[0][1:]) + "\n" == (ROOT / "tests" / "robots" / "gen3" / "robot.toml").read_text()


def test_the_walkthrough_prints_the_default_training_command_and_renames_the_stack():
    printed = [c for c, _ in commands(walkthrough())]
    assert TRAIN in printed  # the real default: no --steps on the page
    seds = [c for c in printed if c.startswith("sed ")]
    assert seds and all('name = \\"gen3' in c or "name = \"gen3" in c for c in seds)


def test_the_add_your_arm_walkthrough_runs_as_printed(workdir):
    work, home, env = workdir
    steps = commands(walkthrough())
    assert len(steps) >= 10
    for printed, expected in steps:
        command = smoke(printed)
        done = subprocess.run(["bash", "-c", command], cwd=work, env=env, capture_output=True, text=True,
                              timeout=900)
        said = (done.stdout + done.stderr).strip().splitlines()
        if printed.startswith(MAY_FAIL) and done.returncode == 1:
            assert "episode failed" in done.stderr or "episodes failed" in done.stderr, done.stderr
            continue
        assert done.returncode == 0, f"$ {command}\n{done.stdout}\n{done.stderr}"
        shown = [line for line in expected if line.strip()]
        if not shown:
            continue
        if printed.startswith(TRAIN):  # progress lines depend on the steps; the last line does not
            assert masked(said[-1], home) == masked(shown[-1], home), (command, said)
        elif printed.startswith("ls "):  # columns on a terminal, one name a line here
            assert sorted(" ".join(said).split()) == sorted(" ".join(shown).split())
        elif printed.startswith("runtime run "):  # the summary's title, after the progress display
            title = [masked(line, home) for line in said if "succeeded" in line]
            assert title == [masked(line, home) for line in shown if "succeeded" in line], (command, said)
        else:
            first = [line for line in said if line.strip() and not line.startswith(("warning", "note"))]
            assert masked(first[0], home) == masked(shown[0], home), (command, said)
    assert (work / "gen3_stack.toml").read_text().count('name = "gen3_stack"') == 1
