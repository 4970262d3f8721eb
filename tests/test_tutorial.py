"""docs/tutorial-publish-your-agent.md runs as printed, from training to the installed agent, in order.

The page is walked block by block: each Python block whose first line names its file (`# train.py`)
is written to that file, each console block is run through bash in the same folder with a home of
its own (tests/test_docs_console.py's `Shell`), and what the page shows must be printed, in order,
with the numbers a training produces masked (and paths of the home read as `~`, digests masked).
The folder holds `my_envs.py`, a copy of tests/byo_envs.py, as the page says. Section 1 (pip
install) is marked illustrative: the tests run in an environment with the extra installed.
A shown traceback is the one place an error is expected with one: that step is run here and its
last lines compared.
"""
from __future__ import annotations

import shutil
import subprocess

import pytest
from markdown_it import MarkdownIt

from tests.test_docs_console import ROOT, Shell, Step, missing, steps

PAGE = "docs/tutorial-publish-your-agent.md"
SECTIONS_RUN = ("## 2.", "## 3.", "## 4.", "## 5.", "## 6.", "## 7.", "## 8.", "## 9.", "## What else")

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")


def _walk():
    """(kind, first line, content) for each code block under the sections run, in page order."""
    tokens = MarkdownIt("commonmark").parse((ROOT / PAGE).read_text(encoding="utf-8"))
    section = ""
    for i, token in enumerate(tokens):
        if token.type == "heading_open" and token.tag == "h2":
            section = f"## {tokens[i + 1].content}"
        if token.type == "fence" and section.startswith(SECTIONS_RUN):
            yield token.info.strip(), token.content


def _run_with_traceback(shell: Shell, step: Step) -> None:
    """A step whose shown output is a Python traceback: it fails (exit 1), and prints the lines shown."""
    done = subprocess.run(["bash", "-c", step.command], cwd=shell.cwd, env=shell.env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300)
    assert done.returncode == 1, done.stdout
    absent = missing(done.stdout.splitlines(), [s for s in step.shown if s.strip() != "..."], shell.home)
    assert not absent, f"$ {step.command} did not print\n" + "\n".join(absent) + "\n-- it printed:\n" + done.stdout


def test_the_tutorial_runs_as_printed(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(ROOT / "tests" / "byo_envs.py", work / "my_envs.py")
    shell = Shell(work, tmp_path / "home")
    ran = 0
    for language, content in _walk():
        lines = content.splitlines()
        if language == "python":
            name = lines[0].removeprefix("# ").split(":")[0].strip()
            assert name.endswith(".py"), f"{PAGE}: a Python block starts with '# NAME.py', not {lines[0]!r}"
            (work / name).write_text(content, encoding="utf-8")
        elif language == "console":
            for step in steps(lines):
                if any(line.startswith("Traceback") for line in step.shown):
                    _run_with_traceback(shell, step)
                else:
                    shell.run(step, numbers=True)
                ran += 1
    assert ran >= 20  # every console step of sections 2-9 and the exporter's other inputs
