"""Usage errors are usage errors: both console scripts answer `-h`, `--help`, `--version` and typos
the way click does (usage line, did-you-mean, exit 2), never as an "internal error"."""
from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from agentpkg.client.cli import app as agentpkg_cli
from agentpkg.client.cli.errors import new_app, run_app
from agentpkg.runtime.cli import app as runtime_cli

agentpkg_cli._register()
runtime_cli._register()
runner = CliRunner()
BIN = Path(sys.executable).parent
VERSION = version("agentpkg")
APPS = {"agentpkg": agentpkg_cli.app, "runtime": runtime_cli.app}


def script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / name), *args], capture_output=True, text=True, timeout=120)


def subcommands(app: typer.Typer) -> list[str]:
    return [c.name or c.callback.__name__ for c in app.registered_commands]


@pytest.mark.parametrize("name", ["agentpkg", "runtime"])
def test_console_script_prints_its_version(name):
    proc = script(name, "--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"{name} {VERSION}"


@pytest.mark.parametrize("name", ["agentpkg", "runtime"])
@pytest.mark.parametrize("flag", ["-h", "--help"])
def test_console_script_help_flags_work(name, flag):
    proc = script(name, flag)
    assert proc.returncode == 0, proc.stderr
    assert "Usage:" in proc.stdout and "internal error" not in proc.stdout + proc.stderr


def test_misspelled_command_is_a_usage_error_with_did_you_mean():
    proc = script("agentpkg", "serch", "reach")
    assert proc.returncode == 2
    assert "Usage: agentpkg [OPTIONS] COMMAND" in proc.stderr
    assert "No such command 'serch'. Did you mean 'search'" in proc.stderr
    assert "internal error" not in proc.stderr and "Traceback" not in proc.stderr


def test_misspelled_option_is_a_usage_error_naming_the_right_one():
    proc = script("runtime", "run", "--episods", "3", "stack.toml")
    assert proc.returncode == 2
    assert "Usage: runtime run [OPTIONS]" in proc.stderr
    assert "No such option: --episods" in proc.stderr and "--episodes" in proc.stderr
    assert "internal error" not in proc.stderr


def test_missing_argument_is_a_usage_error():
    proc = script("runtime", "check")
    assert proc.returncode == 2
    assert "Missing argument" in proc.stderr and "internal error" not in proc.stderr


@pytest.mark.parametrize("name", ["agentpkg", "runtime"])
def test_every_subcommand_answers_h_and_help(name):
    app = APPS[name]
    commands = subcommands(app)
    assert len(commands) >= 5
    for command in commands:
        for flag in ("-h", "--help"):
            result = runner.invoke(app, [command, flag])
            assert result.exit_code == 0, f"{name} {command} {flag}: {result.output}"
            assert "Usage:" in result.output, f"{name} {command} {flag}"


@pytest.mark.parametrize("name", ["agentpkg", "runtime"])
def test_cli_runner_version_and_typo(name):
    result = runner.invoke(APPS[name], ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"{name} {VERSION}"
    typo = runner.invoke(APPS[name], ["--verison"])
    assert typo.exit_code == 2 and "No such option: --verison" in typo.output


def test_run_app_turns_each_click_outcome_into_its_exit_status(monkeypatch, capsys):
    """In-process, through `run_app` itself: typer.Exit(n) from a command keeps its status."""
    app = new_app("demo", "a demo app")

    @app.command()
    def fail() -> None:
        raise typer.Exit(3)

    @app.command()
    def ok() -> None:
        print("fine")

    def status(*argv: str) -> int:
        monkeypatch.setattr(sys, "argv", ["demo", *argv])
        try:
            run_app(app)
        except SystemExit as exit_:
            return exit_.code or 0
        return 0

    assert status("ok") == 0 and "fine" in capsys.readouterr().out
    assert status("fail") == 3
    assert status("okk") == 2 and "Did you mean 'ok'" in capsys.readouterr().err
    assert status("--version") == 0 and capsys.readouterr().out.strip() == f"demo {VERSION}"


def test_runtime_run_exits_1_when_an_episode_fails_and_still_writes_the_report(tmp_path):
    """high_test's untrained policy never stacks the tower: every episode fails, the report is written."""
    import json

    import tomli_w

    from agentpkg.client.registry import open_registry
    from tests.factory import write_high_agent

    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
    stack = tmp_path / "stack.toml"
    stack.write_text(tomli_w.dumps({
        "name": "grid_test", "world": {"kind": "grid", "physics_hz": 1.0},
        "nodes": {"high": {"agent": "high_test@^1", "trigger": "world.step_done"}},
        "wires": [{"from": "world.occupancy", "to": "high.occupancy"}, {"from": "high.action", "to": "world.action"}],
    }))
    report = tmp_path / "report.json"
    proc = script("runtime", "run", str(stack), "--episodes", "3", "--report", str(report))
    data = json.loads(report.read_text())
    assert data["summary"]["episodes"] == 3 and data["summary"]["successes"] == 0
    assert proc.returncode == 1
    assert f"error: 3 of 3 episodes failed (report: {report})" in proc.stderr.replace("\n", " ")
    assert "Traceback" not in proc.stderr


def test_runtime_run_exits_0_when_every_episode_succeeds(tmp_path):
    planner = Path(__file__).resolve().parent.parent / "examples" / "grid_planner_stack.toml"
    proc = script("runtime", "run", str(planner), "--episodes", "2", "--json")
    assert proc.returncode == 0, proc.stderr
    assert "failed" not in proc.stderr
