"""CLI start-up: the everyday commands import none of the heavy libraries they do not use.

Each command runs as a real subprocess (the console scripts' `main`) with an `atexit` hook that
prints the top-level packages in `sys.modules` when the process exits, so what is checked is what
the command really loaded, not what a module imports at first sight. No wall-clock thresholds here:
the timings are in `bench/bench_cli.py`. The help texts' numbers, copied into the command modules
so that those need not import the libraries that own them, are checked against their sources.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.factory import write_agent

# what the issue names, plus what the embedded registry's list/search/info never needs
HEAVY = {"onnx", "onnxruntime", "ml_dtypes", "torch", "pybullet", "zenoh", "fastapi", "uvicorn", "starlette",
         "gymnasium", "stable_baselines3"}
NOT_FOR_HELP = HEAVY | {"sqlalchemy", "alembic", "httpx", "pydantic_settings", "numpy"}

_PROBE = """
import atexit, json, sys
atexit.register(lambda: print("\\nMODULES " + json.dumps(sorted({m.split('.')[0] for m in sys.modules}))))
script = sys.argv.pop(1)
if script == "agentpkg":
    from agentpkg.client.cli.app import main
else:
    from agentpkg.runtime.cli.app import main
main()
"""


def _loaded(script: str, *args: str, env: dict) -> tuple[set[str], subprocess.CompletedProcess]:
    done = subprocess.run([sys.executable, "-c", _PROBE, script, *args], capture_output=True, text=True,
                          env=env, timeout=120)
    line = [text for text in done.stdout.splitlines() if text.startswith("MODULES ")]
    assert line, f"no module list from {script} {' '.join(args)}: {done.stdout}\n{done.stderr}"
    return set(json.loads(line[-1].removeprefix("MODULES "))), done


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict:
    """A home with one agent published to its embedded registry and installed."""
    root = tmp_path_factory.mktemp("startup")
    environ = {**os.environ, "AGENTPKG_HOME": str(root / "home"), "AGENTPKG_REGISTRY": str(root / "registry")}
    environ.pop("AGENTPKG_DEBUG", None)
    folder = write_agent(root / "agent")
    for command in (["publish", str(folder)], ["install", "reach_test"]):
        done = subprocess.run([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", *command],
                              capture_output=True, text=True, env=environ, timeout=300)
        assert done.returncode == 0, done.stderr
    return environ


@pytest.mark.parametrize("args", [["list"], ["list", "--json"], ["search"], ["search", "reach", "--level", "low"],
                                  ["info", "reach_test"], ["info", "reach_test@1.0.0", "--json"]])
def test_everyday_commands_import_no_heavy_library(env, args):
    loaded, done = _loaded("agentpkg", *args, env=env)
    assert done.returncode == 0, done.stderr
    assert "reach_test" in done.stdout  # the command did its work (not an early error)
    # the embedded registry needs no HTTP client; only `info` parses a manifest (numpy checks its ranges)
    unwanted = HEAVY | {"httpx", "alembic"} | ({"numpy"} if args[0] != "info" else set())
    if args[0] != "info":  # `list` needs no database, `search` reads it with sqlite3 (registry_server.reading)
        unwanted |= {"sqlalchemy"}
    assert loaded & unwanted == set(), f"agentpkg {' '.join(args)} imported {sorted(loaded & unwanted)}"


@pytest.mark.parametrize("script,args", [("agentpkg", ["--help"]), ("agentpkg", ["--version"]),
                                         ("agentpkg", ["list", "--help"]), ("runtime", ["--help"]),
                                         ("runtime", ["--version"])])
def test_help_and_version_import_neither_libraries_nor_the_registry(env, script, args):
    loaded, done = _loaded(script, *args, env=env)
    assert done.returncode == 0, done.stderr
    assert "Usage" in done.stdout or done.stdout.startswith(script)
    assert loaded & NOT_FOR_HELP == set(), f"{script} {' '.join(args)} imported {sorted(loaded & NOT_FOR_HELP)}"


def test_top_level_help_still_lists_every_command(env):
    from agentpkg.client.cli.app import COMMANDS

    _loaded_modules, done = _loaded("agentpkg", "--help", env=env)
    for command in COMMANDS:
        assert command in done.stdout


def test_a_misspelt_command_still_gets_did_you_mean(env):
    _loaded_modules, done = _loaded("agentpkg", "lisst", env=env)
    assert done.returncode == 2
    assert "No such command 'lisst'" in done.stderr and "Did you mean 'list'" in done.stderr


def test_the_numbers_copied_into_help_texts_match_their_sources():
    from agentpkg.client.cli import eval as eval_cli
    from agentpkg.client.cli import export as export_cli
    from agentpkg.client.cli import init as init_cli
    from agentpkg.client.cli import serve as serve_cli
    from agentpkg.client.evaluate import MAX_EPISODES
    from agentpkg.client.export.parity import MAX_SAMPLES
    from agentpkg.client.spaces import SPACE_GRAMMAR
    from agentpkg.registry_server.config import DEFAULT_MAX_UPLOAD
    from agentpkg.registry_server.serve import MAX_WORKERS

    assert eval_cli.MAX_EPISODES == MAX_EPISODES
    assert export_cli.MAX_SAMPLES == MAX_SAMPLES
    assert init_cli.SPACE_GRAMMAR == SPACE_GRAMMAR
    assert (serve_cli.DEFAULT_MAX_UPLOAD, serve_cli.MAX_WORKERS) == (DEFAULT_MAX_UPLOAD, MAX_WORKERS)


def test_the_runtime_constants_copied_into_its_cli_match_their_sources():
    from agentpkg.manifests.stack import WORLD
    from agentpkg.runtime.cli import node as node_cli
    from agentpkg.runtime.transport.zenoh_session import DEFAULT_PORT

    assert (node_cli.WORLD, node_cli.DEFAULT_PORT) == (WORLD, DEFAULT_PORT)
    from agentpkg.runtime.cli import ros2_reach as reach_cli
    from agentpkg.runtime.ros2 import reach

    assert (reach_cli.EPISODE_S, reach_cli.FIRST_STATE_S) == (reach.EPISODE_S, reach.FIRST_STATE_S)
