"""The runtime's inputs are refused like any other input, and its outputs checked before anything runs.

- `runtime run --from-report`: read with a size limit (a device, a FIFO, a huge file refused at
  once), its trials validated by the trials file's own model (`manifests.stack.TrialSpec`);
- output paths (`runtime run --report/--gif`, `runtime perturb --write-doc`, `runtime reach
  --report`): a folder, a path under a file, an unwritable folder, a FIFO, two outputs at one path
  or an output over an input are refused before the first episode; a missing folder is created,
  and said;
- a stack file over its limits (nodes, wires, certificate bars), a lock or a trials file over
  theirs: one problem, found before any node is checked, in bounded work;
- numbers typed on a command line follow one strict ASCII grammar (`manifests.numbers`): no
  `1_0`, no full-width or Arabic-Indic digits, no `nan`.

The report cases that could hang or eat the machine on a regression (/dev/zero, a FIFO) run the
real CLI in a subprocess with an address-space limit and a timeout.
"""
from __future__ import annotations

import json
import os
import resource
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.manifests.errors import AgentpkgError, ConfigError, StackError
from agentpkg.manifests.stack import MAX_NODES, MAX_TRIALS, MAX_WIRES, load_stack
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.tasks.stacking.schema import load_trials
from tests.hostile import assert_unchanged, bounded, refused, snapshot

_register()
runner = CliRunner()
BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent
GRID = str(ROOT / "examples" / "grid_planner_stack.toml")
CHILD_ADDRESS_SPACE = 4 * 2**30  # a subprocess that reads without limit dies here, not the machine


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (CHILD_ADDRESS_SPACE, CHILD_ADDRESS_SPACE))

    return subprocess.run([str(BIN / "runtime"), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "COLUMNS": "400"}, stdin=subprocess.DEVNULL, preexec_fn=limit)


def assert_clean(result: subprocess.CompletedProcess, *expected: str) -> None:
    text = result.stdout + result.stderr
    assert result.returncode == 1, text
    for leak in ("Traceback", "internal error", "MemoryError", "This is a bug"):
        assert leak not in text, text
    for part in expected:
        assert part in result.stderr, text


def run(*args: str):
    """`runtime run` in process: (exit code, the error or None, stdout)."""
    result = runner.invoke(app, ["run", *args])
    error = result.exception if isinstance(result.exception, AgentpkgError) else None
    if result.exception is not None and error is None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, error, result.stdout


def good_report(tmp_path: Path) -> dict:
    path = tmp_path / "good.json"
    code, error, _ = run(GRID, "--episodes", "2", "--seed", "4", "--report", str(path), "--json")
    assert code == 0 and error is None
    return json.loads(path.read_text())


def write_report(tmp_path: Path, data, name: str = "report.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


# ---- --from-report: a bounded read --------------------------------------------------------------

def test_from_report_dev_zero_is_refused_at_once():
    assert_clean(cli("run", GRID, "--from-report", "/dev/zero"), "/dev/zero", "not a regular file")


def test_from_report_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    assert_clean(cli("run", GRID, "--from-report", str(fifo), timeout=60), str(fifo), "not a regular file")


def test_from_report_a_huge_file_is_refused_before_it_is_read(tmp_path):
    from agentpkg.runtime.report import MAX_REPORT_BYTES, read_report_run

    huge = tmp_path / "huge.json"
    with huge.open("wb") as handle:  # sparse: 10 GB that take no disk
        handle.truncate(10 * 2**30)
    error = refused(lambda: read_report_run(huge, Path(GRID)), ConfigError, "over the size limit",
                    megabytes=2 * MAX_REPORT_BYTES / 2**20)
    assert f"of {MAX_REPORT_BYTES} bytes" in str(error) and "10,737,418,240" in str(error)


def test_from_report_a_directory_is_refused(tmp_path):
    from agentpkg.runtime.report import read_report_run

    refused(lambda: read_report_run(tmp_path, Path(GRID)), ConfigError, "not a regular file")


def test_from_report_nested_json_is_refused_by_the_json_bounds(tmp_path):
    from agentpkg.runtime.report import read_report_run

    path = write_report(tmp_path, "[" * 5000 + "]" * 5000)
    refused(lambda: read_report_run(path, Path(GRID)), ConfigError, "nests more than 32 deep")


def test_from_report_nan_is_refused_by_the_json_bounds(tmp_path):
    from agentpkg.runtime.report import read_report_run

    data = good_report(tmp_path)
    text = json.dumps(data).replace('"drop": 0.0', '"drop": NaN')
    refused(lambda: read_report_run(write_report(tmp_path, text), Path(GRID)), ConfigError, "not a finite number")


# ---- --from-report: trials validated like a trials file ------------------------------------------

@pytest.mark.parametrize("change, message", [
    (lambda t: t.update(cubes=[[9, 9], [1, 0], [2, 1]]), r"episodes\[0\]\.trial: cell \[9, 9\] is outside the 3x3 table"),
    (lambda t: t.update(cubes=[[0, 0], [0, 0], [2, 1]]), r"episodes\[0\]\.trial: cubes .* must be on three distinct cells"),
    (lambda t: t.update(goal_cells=[[1, 1, 0], [1, 1, 2], [0, 0, 0]]), r"goal cell \[1, 1, 2\] floats"),
    (lambda t: t.update(cubes="[[0, 0]]"), r"episodes\[0\]\.trial\.cubes: Input should be a valid list"),
    (lambda t: t.update(cubes=[[0, "a"], [1, 0], [2, 1]]), r"episodes\[0\]\.trial\.cubes\[0\]\[1\]: Input should be a valid integer"),
    (lambda t: t.update(cubes=[[0, 2**70], [1, 0], [2, 1]]), r"does not fit in 64 bits"),
    (lambda t: t.update(hidden="x"), r"episodes\[0\]\.trial: unknown field 'hidden'"),
    (lambda t: t.clear(), r"episodes\[0\]\.trial\.cubes: required field is missing"),
])
def test_a_report_trial_is_validated_like_a_trials_file(tmp_path, change, message):
    from agentpkg.runtime.report import read_report_run

    data = good_report(tmp_path)
    change(data["episodes"][0]["trial"])
    path = write_report(tmp_path, data)
    refused(lambda: read_report_run(path, Path(GRID)), ConfigError, message)


def test_a_report_whose_episodes_are_not_a_list_is_refused(tmp_path):
    from agentpkg.runtime.report import read_report_run

    data = good_report(tmp_path)
    data["episodes"] = {"0": data["episodes"][0]}
    refused(lambda: read_report_run(write_report(tmp_path, data), Path(GRID)), ConfigError,
            r"episodes: Input should be a valid list")


def test_a_report_with_more_episodes_than_a_trials_file_may_hold_is_refused(tmp_path):
    from agentpkg.runtime.report import read_report_run

    data = good_report(tmp_path)
    data["episodes"] = [data["episodes"][0]] * (MAX_TRIALS + 1)
    error = refused(lambda: read_report_run(write_report(tmp_path, data), Path(GRID)), ConfigError,
                    f"episodes: {MAX_TRIALS + 1:,} episodes, over the limit of {MAX_TRIALS:,}")
    assert len(error.problems) <= 1


def test_a_good_report_still_runs_again_with_the_same_results(tmp_path):
    data = good_report(tmp_path)
    again = tmp_path / "again.json"
    code, error, _ = run(GRID, "--from-report", str(tmp_path / "good.json"), "--report", str(again))
    assert code == 0 and error is None
    rerun = json.loads(again.read_text())
    assert [e["trial"] for e in rerun["episodes"]] == [e["trial"] for e in data["episodes"]]
    assert rerun["seed"] == data["seed"] == 4


# ---- output paths, before the first episode --------------------------------------------------------

def refused_before_running(tmp_path: Path, *args: str, match: str) -> AgentpkgError:
    before = snapshot(tmp_path)
    code, error, stdout = run(GRID, "--episodes", "1", "--json", *args)
    assert code == 1 and error is not None, stdout
    assert stdout == "", "episodes ran before the output path was refused"
    assert_unchanged(before, tmp_path)
    assert match in str(error), str(error)
    assert "\n" not in error.message  # one paragraph: the message, then the hint
    return error


def test_a_report_path_that_is_a_folder_is_refused_before_running(tmp_path):
    (tmp_path / "out").mkdir()
    refused_before_running(tmp_path, "--report", str(tmp_path / "out"), match="is a folder")


def test_a_gif_path_under_a_file_is_refused_before_running(tmp_path):
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    refused_before_running(tmp_path, "--gif", str(tmp_path / "notes.txt" / "run.gif"),
                           match=f"{tmp_path / 'notes.txt'} is a file, not a folder")


def test_a_report_in_an_unwritable_folder_is_refused_before_running(tmp_path):
    if os.access("/sys", os.W_OK) and os.geteuid() != 0:
        pytest.skip("/sys is writable here")
    error = refused_before_running(tmp_path, "--report", "/sys/agentpkg-report.json", match="cannot write in /sys")
    assert "--report" in error.message


def test_a_report_path_that_is_a_fifo_is_refused_before_running(tmp_path):
    fifo = tmp_path / "report.fifo"  # not snapshotted: reading a FIFO waits for a writer
    os.mkfifo(fifo)
    code, error, stdout = run(GRID, "--episodes", "1", "--json", "--report", str(fifo))
    assert code == 1 and "not a regular file" in str(error), stdout
    assert stdout == "" and stat.S_ISFIFO(fifo.lstat().st_mode)


def test_the_gif_and_the_report_at_one_path_are_refused_before_running(tmp_path):
    same = str(tmp_path / "out.bin")
    refused_before_running(tmp_path, "--report", same, "--gif", same, match="--report and --gif are the same file")


def test_a_report_over_the_stack_file_is_refused_before_running(tmp_path):
    stack = tmp_path / "stack.toml"
    stack.write_text(Path(GRID).read_text())
    before = snapshot(tmp_path)
    code, error, _ = run(str(stack), "--episodes", "1", "--report", str(stack))
    assert code == 1 and "--report would replace an input of this command" in str(error)
    assert_unchanged(before, tmp_path)


def test_a_missing_report_folder_is_created_and_said(tmp_path):
    report = tmp_path / "new" / "deeper" / "r.json"
    result = runner.invoke(app, ["run", GRID, "--episodes", "1", "--report", str(report)])
    assert result.exit_code == 0, result.output
    assert json.loads(report.read_text())["summary"]["episodes"] == 1
    assert f"created the folder {tmp_path / 'new' / 'deeper'} for --report" in result.stderr


def test_perturb_write_doc_into_a_folder_is_refused_before_any_row_runs(tmp_path):
    (tmp_path / "doc").mkdir()
    before = snapshot(tmp_path)
    result = runner.invoke(app, ["perturb", GRID, "--episodes", "1", "--json", "--write-doc", str(tmp_path / "doc")])
    assert result.exit_code == 1 and "--write-doc" in str(result.exception) and "is a folder" in str(result.exception)
    assert result.stdout == ""
    assert_unchanged(before, tmp_path)


def test_reach_report_under_a_file_is_refused_before_any_goal(tmp_path):
    (tmp_path / "f").write_text("x")
    result = runner.invoke(app, ["reach", "--robot", "panda", "--low", "ik", "--episodes", "1",
                                 "--report", str(tmp_path / "f" / "r.json")])
    assert result.exit_code == 1 and "is a file, not a folder" in str(result.exception), result.output
    assert result.stdout == ""


# ---- stack, lock and trials files over their limits: one problem, bounded work -----------------------

def node_stack(n_nodes: int, n_wires: int = 2, bars: int = 0) -> str:
    """A grid stack of IK nodes written as tersely as TOML allows (20,000 nodes stay under 1 MiB)."""
    lines = ['name = "big"', "[world]", 'kind = "grid"', "physics_hz = 1.0"]
    if bars:
        lines += ["[requirements.certified_min]", *(f"m{i}=0.5" for i in range(bars))]
    for i in range(n_nodes):
        lines += [f"[nodes.n{i}]", 'logic="ik"', "rate_hz=40"]
    for i in range(n_wires):
        lines += ["[[wires]]", 'from="world.occupancy"', f'to="n{i % max(n_nodes, 1)}.goal"']
    return "\n".join(lines) + "\n"


def test_a_20000_node_stack_is_one_problem_found_before_any_node_is_checked(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(node_stack(20_000))
    with bounded(seconds=60, megabytes=256):
        result = runner.invoke(app, ["check", str(path)])
    error = result.exception
    assert isinstance(error, StackError), result.output
    assert str(error).count("\n  - ") == 1 and len(error.problems) == 1, str(error)[:2000]
    assert f"nodes: 20,000 nodes, over the limit of {MAX_NODES} a stack may have" in error.problems[0]


def test_a_stack_with_more_wires_than_allowed_is_one_problem(tmp_path):
    path = tmp_path / "wired.toml"
    path.write_text(node_stack(2, n_wires=MAX_WIRES + 1))
    error = refused(lambda: load_stack(path), StackError, f"over the limit of {MAX_WIRES:,}")
    assert len(error.problems) == 1


def test_a_stack_with_20000_certificate_bars_is_one_problem(tmp_path):
    path = tmp_path / "bars.toml"
    path.write_text(node_stack(1, n_wires=1, bars=20_000))
    error = refused(lambda: load_stack(path), StackError, "requirements.certified_min: 20,000 bars, over the limit of 16")
    assert len(error.problems) == 1


def test_a_trials_file_with_more_trials_than_allowed_is_one_problem(tmp_path):
    path = tmp_path / "trials.toml"
    path.write_text("[[trial]]\ncubes=[[0,0],[1,0],[2,1]]\ngoal=[1,1]\n" * (MAX_TRIALS + 1))  # under 1 MiB
    error = refused(lambda: load_trials(path), StackError, f"{MAX_TRIALS + 1:,} trials, over the limit of {MAX_TRIALS:,}")
    assert len(error.problems) == 1


def test_a_lock_with_2000_agents_is_one_problem(tmp_path):
    from agentpkg.runtime.lock import read_lock

    lock = tmp_path / "stack.lock"
    entry = {"requirement": "a@^1", "version": "1.0.0", "sha256": "0" * 64}
    lock.write_text(tomli_w.dumps({"stack_sha256": "0" * 64, "agents": {f"n{i}": entry for i in range(2_000)}}))
    error = refused(lambda: read_lock(lock), StackError, f"agents: 2,000 agents, over the limit of {MAX_NODES}")
    assert len(error.problems) == 1


# ---- numbers on a command line: one strict grammar ---------------------------------------------------

@pytest.mark.parametrize("value", ["1_0", "\uff12", "\u0662", "nan", "inf", "0x10", "1e999", " ", "2.", "+-1"])
def test_perturb_values_take_only_plain_ascii_numbers(value):
    from agentpkg.runtime.perturb import parse

    error = refused(lambda: parse(f"obs_noise={value}"), ConfigError, "is not a number")
    assert "obs_noise" in error.message


@pytest.mark.parametrize("value, number", [("2", 2.0), ("0.05", 0.05), (".5", 0.5), ("1e-3", 0.001), ("-0", 0.0)])
def test_perturb_values_in_plain_ascii_still_parse(value, number):
    from agentpkg.runtime.perturb import parse

    key = "obs_noise" if number >= 0 else "drop"
    assert parse(f"{key}={value}")[key] == number


@pytest.mark.parametrize("option, value", [("--episodes", "1_0"), ("--seed", "1_0"), ("--episodes", "\uff11"),
                                           ("--seed", "\u0661")])
def test_runtime_run_integer_options_take_only_ascii_digits(option, value):
    result = runner.invoke(app, ["run", GRID, option, value])
    assert result.exit_code == 2, result.output
    assert "is not a whole number" in result.output


@pytest.mark.parametrize("spec, bounds, message", [
    ("box:1_0", None, "the shape must be whole numbers"),
    ("box:\uff13", None, "the shape must be whole numbers"),
    ("discrete:1_0", None, "n must be whole numbers"),
    ("box:1", "-1_0,1_0", "bounds are LOW,HIGH"),
    ("box:1", "-\uff12,\uff12", "bounds are LOW,HIGH"),
    ("box:1:nan,1", None, "bounds are LOW,HIGH"),
])
def test_spaces_and_ranges_take_only_ascii_numbers(spec, bounds, message):
    from agentpkg.client.spaces import parse_space

    refused(lambda: parse_space(spec, bounds), AgentpkgError, message)


def test_ranges_in_plain_ascii_still_parse():
    from agentpkg.client.spaces import parse_space

    space = parse_space("box:2x3", "-2.5,1e1")
    assert space.shape == (2, 3) and float(space.low.min()) == -2.5 and float(space.high.max()) == 10.0
    assert parse_space("box:1:-inf,inf").is_bounded() is False  # unbounded stays written as -inf,inf


@pytest.mark.parametrize("args", [["eval", "x", "--episodes", "1_0"], ["gc", "--grace", "1_0"],
                                  ["gc", "--grace", "nan"],
                                  # the database is refused at once should the port be taken for 8000
                                  ["serve", "--port", "8_000", "--database", "mongodb://nowhere"],
                                  ["serve", "--workers", "\uff12", "--database", "mongodb://nowhere"], ["certify", "x@1.0.0", "--wait", "inf"]])
def test_agentpkg_number_options_take_only_plain_ascii_numbers(args):
    from agentpkg.client.cli import app as cli_app

    cli_app._register()
    result = CliRunner().invoke(cli_app.app, args)
    assert result.exit_code == 2, result.output
    assert "is not a" in result.output and "number" in result.output


# ---- agentpkg export's folder: checked before the model is loaded -------------------------------------

def export(*args: str):
    from agentpkg.client.cli import app as cli_app

    cli_app._register()
    return CliRunner().invoke(cli_app.app, ["export", *args])


def test_export_into_a_folder_under_a_file_is_refused_before_the_model_is_loaded(tmp_path):
    (tmp_path / "notes.txt").write_text("a file")
    model = tmp_path / "model.zip"
    model.write_bytes(b"not even a zip: it is never opened")
    before = snapshot(tmp_path)
    result = export(str(model), str(tmp_path / "notes.txt" / "agent"), "--env", "CartPole-v1")
    assert result.exit_code == 1 and f"{tmp_path / 'notes.txt'} is a file, not a folder" in str(result.exception)
    assert_unchanged(before, tmp_path)


def test_export_into_an_unwritable_place_is_refused_before_the_model_is_loaded(tmp_path):
    model = tmp_path / "model.zip"
    model.write_bytes(b"never opened")
    result = export(str(model), "/sys/agentpkg-agent", "--env", "CartPole-v1")
    assert result.exit_code == 1 and "FOLDER: cannot write in /sys" in str(result.exception), result.output


def test_export_into_a_file_is_refused_before_the_model_is_loaded(tmp_path):
    model = tmp_path / "model.zip"
    model.write_bytes(b"never opened")
    result = export(str(model), str(model), "--env", "CartPole-v1")
    assert result.exit_code == 1 and f"FOLDER {model}: is a file, not a folder" in str(result.exception)


def test_the_output_refusal_docs_runtime_md_shows_is_what_runtime_prints(tmp_path):
    """docs/runtime.md ("Output files") shows a command and its answer: run it, compare them."""
    text = (ROOT / "docs" / "runtime.md").read_text()
    block = text[text.index("### Output files"):text.index("### Running a report again")]
    lines = [line[4:] for line in block.splitlines() if line.startswith("    ")]
    command, shown = lines[0], lines[1:]
    assert command.startswith("$ runtime run ") and "# out/ is a folder" in command
    (tmp_path / "out").mkdir()
    args = command.removeprefix("$ runtime ").partition("#")[0].split()
    result = subprocess.run([str(BIN / "runtime"), *args], capture_output=True, text=True, timeout=120,
                            cwd=tmp_path, env={**os.environ, "COLUMNS": "200", "AGENTPKG_REGISTRY": str(tmp_path / "r")},
                            stdin=subprocess.DEVNULL)
    assert result.returncode == 1 and result.stdout == ""
    assert result.stderr.splitlines() == shown
