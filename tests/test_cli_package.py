"""The real `agentpkg` CLI: pack / verify / info, and errors as one paragraph without a traceback."""
from __future__ import annotations

import json
import subprocess
import sys

from typer.testing import CliRunner

from agentpkg.client.cli.app import _register, app
from tests.factory import manifest_dict, write_agent

_register()
runner = CliRunner()


def test_pack_prints_name_version_size_and_digest(agent_dir, tmp_path):
    result = runner.invoke(app, ["pack", str(agent_dir), "-o", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["name"] == "reach_test" and data["version"] == "1.0.0" and len(data["sha256"]) == 64


def test_info_json_describes_the_ports(agent_dir):
    result = runner.invoke(app, ["info", str(agent_dir), "--json"])
    assert result.exit_code == 0, result.output
    ports = {p["name"]: p for p in json.loads(result.output)["manifest"]["ports"]}
    assert ports["goal"]["unit"] == "m"


def test_verify_subprocess_reports_problems_without_traceback(tmp_path):
    data = manifest_dict()
    data["ports"][1]["type"] = "positon3d"
    folder = write_agent(tmp_path / "bad", data)
    proc = subprocess.run([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", "verify", str(folder)],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    assert "did you mean 'position3d'?" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_debug_env_shows_the_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", "verify", str(tmp_path / "nope")],
                          capture_output=True, text=True, env={**__import__("os").environ, "AGENTPKG_DEBUG": "1"})
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_missing_path_gives_a_clear_error(tmp_path):
    proc = subprocess.run([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", "verify", str(tmp_path / "nope")],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and "no such agent folder or archive" in proc.stderr
