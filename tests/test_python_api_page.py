"""docs/python-api.md's interactive session runs as printed: its `>>>` blocks are doctests, run from the repository root."""
from __future__ import annotations

import doctest
import os

import agentpkg
from tests.test_docs_console import ROOT, console_blocks

PAGE = "docs/python-api.md"


def test_the_python_api_session_runs_as_printed(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the session loads agents/low_reach_ur5e by its path
    monkeypatch.setenv("AGENTPKG_HOME", os.fspath(tmp_path / "home"))
    sessions = [b for b in console_blocks(PAGE) if b.lines and b.lines[0].startswith(">>> ")]
    assert sessions, f"{PAGE} has no >>> session"
    parser, runner = doctest.DocTestParser(), doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    for block in sessions:
        test = parser.get_doctest("\n".join(block.lines) + "\n", {"agentpkg": agentpkg}, f"{PAGE}:{block.line}",
                                  PAGE, block.line)
        runner.run(test)
    assert runner.tries >= 4 and runner.failures == 0, f"{runner.failures} of {runner.tries} lines of {PAGE}'s session printed otherwise"
