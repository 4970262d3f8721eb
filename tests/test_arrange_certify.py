"""The registry certifies high_arrange's claims: `grid_arrange_starts`, greedy on all 13,776 arrange starts.

Real parts: an embedded registry in a temporary folder, the real `agentpkg certify` CLI, the limited
worker process (`python -I -m agentpkg.runtime.certify_eval` under rlimits), onnxruntime and the grid world.
The arrange evaluation is deterministic (no seed), so the certificate must reproduce the figures
the training script wrote into the manifest exactly. About 5-10 s on the shared 2-core machines.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

from agentpkg.client.certificates import certificate_view
from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.manifest import load_manifest, parse_manifest
from tests.factory import write_agent
from tests.registry_fixtures import RUNNER, cli_app

ROOT = Path(__file__).resolve().parent.parent
HIGH_ARRANGE = ROOT / "agents" / "high_arrange"


def test_high_arrange_claims_the_arrange_evaluator_for_both_figures():
    claims = {(e.evaluator, e.metric): e for e in load_manifest(HIGH_ARRANGE).evaluation if e.evaluator}
    assert set(claims) == {("grid_arrange_starts", "success_rate"), ("grid_arrange_starts", "plan_length_ratio")}
    assert claims["grid_arrange_starts", "success_rate"].episodes == 13_776


def test_agentpkg_certify_measures_high_arrange_on_every_arrange_start_and_supports_its_claims(
        tmp_path, monkeypatch):
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(tmp_path / "registry"))
    with open_registry() as opened:
        opened.publish(HIGH_ARRANGE)
    shipped = f"high_arrange@{load_manifest(HIGH_ARRANGE).version}"
    result = RUNNER.invoke(cli_app.app, ["certify", shipped])
    assert result.exit_code == 0, result.output
    claimed = {e.metric: e.value for e in load_manifest(HIGH_ARRANGE).evaluation}
    with open_registry() as opened:
        manifest, sha256, _ = opened.info(shipped)
        view = certificate_view(opened, manifest, sha256)
    assert view.status == "verified"
    [run] = view.fields["evaluations"]
    assert (run["evaluator"], run["status"], run["episodes"], run["seed"]) == \
        ("grid_arrange_starts", "measured", 13_776, None)
    assert run["metrics"] == pytest.approx(claimed, abs=1e-12)  # deterministic: the training script's figures
    assert [row["supported"] for row in view.claims] == [True, True], view.claims
    info = RUNNER.invoke(cli_app.app, ["info", shipped])
    assert info.exit_code == 0, info.output
    assert "claimed success_rate 1.00, certified 1.00 ✓" in info.output
    assert "claimed plan_length_ratio 1.02, certified 1.02 ✓" in info.output


def test_the_arrange_evaluator_reports_success_per_goal_shape_by_hand():
    """What a user running the worker by hand sees: the registry's figures and each shape's success."""
    done = subprocess.run([sys.executable, "-m", "agentpkg.runtime.certify_eval", str(HIGH_ARRANGE), "--evaluator",
                           "grid_arrange_starts", "--starts", "400", "--json"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert (report["evaluator"], report["episodes"]) == ("grid_arrange_starts", 400)
    by_shape = report["details"]["success_rate_by_shape"]
    assert set(by_shape) <= {"tower", "column", "table"} and len(by_shape) >= 2
    assert report["metrics"]["success_rate"] >= 0.99


def test_the_arrange_evaluator_refuses_an_agent_that_is_not_a_grid_high_level(tmp_path):
    done = subprocess.run([sys.executable, "-m", "agentpkg.runtime.certify_eval", str(write_agent(tmp_path / "reach")),
                           "--evaluator", "grid_arrange_starts", "--json"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 1
    assert json.loads(done.stdout) == {"evaluator": "grid_arrange_starts", "revision": 1, "failed": "interface_mismatch",
                                       "robot": None}
    assert "error: reach_test: grid_arrange_starts runs a high-level agent with one occupancy_grid " \
           "[3, 3, 3, 3] input and a discrete action of 29" in done.stderr


def test_a_low_level_agent_cannot_claim_the_arrange_evaluator():
    data = tomllib.loads((ROOT / "agents" / "low_reach_ur5e" / "agent.toml").read_text())
    data["evaluation"] = [{"metric": "success_rate", "value": 1.0, "episodes": 1, "where": "x",
                           "evaluator": "grid_arrange_starts"}]
    with pytest.raises(ManifestError) as caught:
        parse_manifest(tomli_w.dumps(data))
    assert "evaluator 'grid_arrange_starts' runs a high-level agent; this one is low-level" in str(caught.value)
