"""Behaviour certificates: the registry re-runs what a package claims, signs what it measured, and stacks can require it.

Real parts throughout: the registry's queue and worker process (`python -m agentpkg.runtime.certify_eval`
under rlimits), PyBullet for reach agents, the grid world for the high level, real ed25519 keys,
the real CLIs, and a real uvicorn server for the queue over HTTP. Reach certifications use a few
goals (`certify_episodes`) to keep the module fast; the full numbers are in docs/certificates.md.
"""
from __future__ import annotations

import copy
import json
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from onnx import TensorProto, helper, numpy_helper
from sqlalchemy import select, update
from typer.testing import CliRunner

from agentpkg.client.certificates import certificate_view
from agentpkg.client.registry import open_registry
from agentpkg.manifests.claims import tolerance
from agentpkg.manifests.errors import ManifestError, StackError
from agentpkg.manifests.manifest import load_manifest, parse_manifest
from agentpkg.manifests.signatures import (
    CERTIFICATE_KIND,
    canonical_payload,
    generate_keypair,
    private_key_to_pem,
    sign,
    verify,
)
from agentpkg.manifests.stack import load_stack
from agentpkg.registry_server import certify
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.db import CertificateRow, CertifyJobRow
from agentpkg.registry_server.serve import ThreadedServer
from agentpkg.registry_server.service import RegistryService
from agentpkg.runtime.cli.app import _register as register_runtime
from agentpkg.runtime.cli.app import app as runtime_app
from agentpkg.runtime.robots.reach_policy import obs_size
from tests.factory import manifest_dict, write_agent
from tests.hostile import bounded
from tests.registry_fixtures import RUNNER, cli_app

ROOT = Path(__file__).resolve().parent.parent
AGENTS = ROOT / "agents"
EPISODES = 6  # reach goals per certification here; a registry's default is 50
register_runtime()
runtime_runner = CliRunner()


def zero_reach_onnx(dof: int) -> bytes:
    """A reach policy that never moves: obs [B, n] -> obs x 0 -> [B, dof] zero joint velocities."""
    weights = numpy_helper.from_array(np.zeros((obs_size(dof), dof), np.float32), "w")
    graph = helper.make_graph([helper.make_node("MatMul", ["obs", "w"], ["action"])], "still",
                              [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_size(dof)])],
                              [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", dof])], [weights])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def lying_agent(folder: Path, name: str = "lying_reach") -> Path:
    """The shipped ur5e manifest around a policy that never moves, still claiming 100 % within 5 mm."""
    data = tomllib.loads((AGENTS / "low_reach_ur5e" / "agent.toml").read_text())
    data.update(name=name, version="1.0.0", description="Claims to reach every goal; never moves.", files=["README.md"])
    for pin in ("description_sha256", "description_file"):  # the pinned description's file is not packed here
        data["embodiment"].pop(pin)
    data["evaluation"] = [{"metric": "within_5mm", "value": 1.0, "episodes": 200, "evaluator": "reach_pybullet",
                           "where": "pybullet 240 Hz physics, random goals in the stacking region"}]
    return write_agent(folder, data, zero_reach_onnx(6))


def make_service(folder: Path, **settings) -> RegistryService:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "registry.toml").write_text("".join(f"{k} = {v!r}\n" for k, v in {"certify_episodes": EPISODES,
                                                                                  **settings}.items()))
    return RegistryService(RegistryConfig.for_folder(folder))


def publish(service: RegistryService, folder: Path) -> dict:
    from agentpkg.client.package import load_package
    from agentpkg.manifests.package_io.archive_stream import pack_files

    return service.publish(pack_files(load_package(folder).files))


@pytest.fixture(scope="module")
def certified(tmp_path_factory):
    """One embedded registry with the shipped ur5e and high-level agents and the liar, all certified."""
    folder = tmp_path_factory.mktemp("certified") / "registry"
    service = make_service(folder)
    for agent in (AGENTS / "low_reach_ur5e", AGENTS / "high_stacking", lying_agent(folder.parent / "lying")):
        publish(service, agent)
    assert certify.run_pending(service) == 3
    yield service
    service.close()


def use(monkeypatch, service: RegistryService) -> None:
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(service.config.data_dir))


def view_of(name: str, version: str | None = None):
    """The certificate view of NAME at VERSION (default: the shipped agent's version, else 1.0.0)."""
    shipped = AGENTS / name / "agent.toml"
    version = version or (tomllib.loads(shipped.read_text())["version"] if shipped.is_file() else "1.0.0")
    with open_registry() as opened:
        manifest, sha256, _ = opened.info(f"{name}@{version}")
        return certificate_view(opened, manifest, sha256)


def ur5e_stack(tmp_path: Path, low: str, requirements: dict | None = None) -> Path:
    data = tomllib.loads((ROOT / "examples" / "ur5e_stack.toml").read_text())
    data["nodes"]["low"]["agent"] = low
    if requirements is not None:
        data["requirements"] = requirements
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(data))
    return path


# ---- claims that lie, claims that hold --------------------------------------------------------

def test_a_lying_reach_agent_is_certified_as_it_is_and_a_stack_that_requires_certificates_refuses_it(
        certified, monkeypatch, tmp_path):
    use(monkeypatch, certified)
    result = RUNNER.invoke(cli_app.app, ["info", "lying_reach@1.0.0"])
    assert result.exit_code == 0, result.output
    assert "claimed within_5mm 1.00, certified 0.00 ✗" in result.output
    view = view_of("lying_reach")
    assert view.status == "verified" and view.fields["evaluations"][0]["metrics"]["within_5mm"] == 0.0
    assert view.fields["evaluations"][0]["episodes"] == EPISODES and view.claims[0]["supported"] is False

    stack = ur5e_stack(tmp_path, "lying_reach@^1", {"certified_min": {"within_5mm": 0.95}})
    result = runtime_runner.invoke(runtime_app, ["check", str(stack)])
    assert result.exit_code != 0
    text = str(result.exception)
    assert f"low (lying_reach 1.0.0): certified within_5mm 0 (reach_pybullet, {EPISODES} episodes) is below the " \
           "stack's [requirements] certified_min.within_5mm = 0.95" in text
    assert "low (lying_reach 1.0.0): claimed within_5mm 1.00, certified 0.00 ✗ (the certificate does not support " \
           "the claim)" in text
    assert not [line for line in text.splitlines() if line.startswith("  - high")]  # the certified high level passes


def test_the_shipped_agents_certify_near_their_claims_and_pass_a_stack_that_requires_certificates(
        certified, monkeypatch, tmp_path):
    use(monkeypatch, certified)
    ur5e, high = view_of("low_reach_ur5e"), view_of("high_stacking")
    assert ur5e.status == high.status == "verified"
    assert all(row["supported"] for row in ur5e.claims + high.claims), ur5e.claims + high.claims
    reach = ur5e.fields["evaluations"][0]
    assert (reach["evaluator"], reach["robot"], reach["episodes"]) == ("reach_pybullet", "ur5e", EPISODES)
    assert reach["seed"] is not None and reach["metrics"]["within_5mm"] == 1.0
    grid = high.fields["evaluations"][0]  # every one of the 756 standard starts, solved optimally
    assert grid["episodes"] == 756 and grid["metrics"] == {"plan_length_ratio": 1.0, "success_rate": 1.0}

    stack = ur5e_stack(tmp_path, "low_reach_ur5e@^1", {"certified_min": {"within_5mm": 0.95, "success_rate": 1.0}})
    result = runtime_runner.invoke(runtime_app, ["check", str(stack), "--require-certified"])
    assert result.exit_code == 0, result.exception
    assert "ok ur5e_stack" in result.output


def test_a_claim_within_sampling_noise_is_supported_and_one_beyond_it_is_not():
    assert tolerance("within_5mm", 1.0, 50) == pytest.approx(0.04)
    assert 0.96 >= 1.0 - tolerance("within_5mm", 1.0, 50) > 0.94
    assert 0.62 < 1.0 - tolerance("within_5mm", 1.0, 50)
    assert tolerance("median_time_s", 0.35, 50) == pytest.approx(0.095)
    # a median of fewer episodes is noisier: 6 random goals measured a 0.475 s claim at 0.6125 s
    assert tolerance("median_time_s", 0.475, 6) == pytest.approx(0.2 * (50 / 6) ** 0.5 * 0.475 + 0.025)
    assert 0.475 + tolerance("median_time_s", 0.475, 6) > 0.6125 > 0.475 + tolerance("median_time_s", 0.475, 50)


# ---- signatures ---------------------------------------------------------------------------------

def _leaves(data, path=()):
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _leaves(value, (*path, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _leaves(value, (*path, i))
    else:
        yield path


def _changed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1
    if value is None:
        return "x"
    return value + "x"


def test_a_certificate_verifies_with_the_registry_key_alone_and_not_once_any_field_changes(certified):
    with ThreadedServer(certified) as server:
        import httpx

        key = httpx.get(f"{server.url}/api/v1/registry-key").json()
        answer = httpx.get(f"{server.url}/api/v1/agents/low_reach_ur5e/versions/1.1.1/certificate").json()
    fields, signature = answer["certificate"], answer["signature"]
    assert fields["key_id"] == key["key_id"]
    assert verify(key["public_key"], canonical_payload(CERTIFICATE_KIND, fields), signature)
    leaves = list(_leaves(fields))
    assert len(leaves) > 15
    for path in leaves:
        tampered = copy.deepcopy(fields)
        target = tampered
        for step in path[:-1]:
            target = target[step]
        target[path[-1]] = _changed(target[path[-1]])
        assert not verify(key["public_key"], canonical_payload(CERTIFICATE_KIND, tampered), signature), path
    # and a package signature can never pass for a certificate: the kind is signed too
    assert not verify(key["public_key"], canonical_payload("package", fields), signature)


def _store(service: RegistryService, name: str, fields: dict, signature: str) -> int:
    with service.sessions() as session:
        row = CertificateRow(name=name, version="1.1.1", sha256=fields["sha256"], status=fields["status"],
                             body=json.dumps(fields), signature=signature, key_id=fields["key_id"])
        session.add(row)
        session.commit()
        return row.id


@pytest.mark.parametrize("case", ["tampered", "other_digest", "other_key", "malformed"])
def test_a_certificate_that_is_changed_misdirected_or_signed_by_another_key_is_refused(
        case, certified, monkeypatch, tmp_path):
    use(monkeypatch, certified)
    original = certify.certificate(certified, "low_reach_ur5e", "1.1.1").model_dump()
    view_of("low_reach_ur5e")  # pins the registry's key (first use)
    fields = copy.deepcopy(original["certificate"])
    signature = original["signature"]
    registry_key = certify.registry_key(certified)
    if case == "tampered":
        fields["evaluations"][0]["metrics"]["within_5mm"] = 0.5
    elif case == "other_digest":  # signed by the registry, but for other bytes
        fields["sha256"] = "0" * 64
        signature = registry_key.sign(canonical_payload(CERTIFICATE_KIND, fields))
    elif case == "other_key":
        other, other_public = generate_keypair()
        from agentpkg.manifests.signatures import key_id

        fields["key_id"] = key_id(other_public)
        signature = sign(other, canonical_payload(CERTIFICATE_KIND, fields))
    else:
        fields["evaluations"][0]["metrics"]["within_5mm"] = "1.0"
    stored = _store(certified, "low_reach_ur5e", fields, signature)
    try:
        if case == "malformed":
            result = RUNNER.invoke(cli_app.app, ["info", "low_reach_ur5e@1.1.1"])
            assert result.exit_code == 1
            text = str(result.exception)
            assert "answered the certificate of low_reach_ur5e 1.1.1 with something agentpkg does not accept" in \
                text and "within_5mm: Input should be a valid number" in text
            return
        view = view_of("low_reach_ur5e")
        assert view.status == "invalid"
        expected = {"tampered": "its signature does not verify with the registry key pinned",
                    "other_digest": "it is for the archive sha256 000000000000..., not this one",
                    "other_key": "not the pinned key"}[case]
        assert any(expected in p for p in view.problems), view.problems
        result = RUNNER.invoke(cli_app.app, ["info", "low_reach_ur5e@1.1.1"])
        assert "certificate: REFUSED:" in result.output
        stack = ur5e_stack(tmp_path, "low_reach_ur5e@^1")
        result = runtime_runner.invoke(runtime_app, ["check", str(stack), "--require-certified"])
        refusals = [line for line in str(result.exception).splitlines() if "certificate refused: " in line]
        assert refusals and all(line.startswith("  - low (low_reach_ur5e 1.1.1): ") for line in refusals)
        assert any(expected in line for line in refusals), refusals
    finally:  # the real certificate is the newest again for the other tests
        with certified.sessions() as session:
            session.execute(CertificateRow.__table__.delete().where(CertificateRow.id == stored))
            session.commit()


def test_a_registry_whose_key_changed_is_refused_until_its_pin_is_removed(tmp_path, monkeypatch):
    service = make_service(tmp_path / "registry")
    publish(service, lying_agent(tmp_path / "lying"))
    certify.run_pending(service)
    use(monkeypatch, service)
    assert view_of("lying_reach").status == "verified"  # pinned now
    other, _ = generate_keypair()
    service.config.registry_key_file.write_bytes(private_key_to_pem(other))  # the registry's key "rotated"
    certify.request(service, "lying_reach", "1.0.0")
    certify.run_pending(service)
    view = view_of("lying_reach")
    assert view.status == "invalid" and any("not the pinned key" in p for p in view.problems)
    pins = tmp_path / "agentpkg_home" / "registry-keys.toml"
    assert oct(pins.stat().st_mode & 0o777) == "0o600"
    pins.unlink()  # the user accepts the new key: it is pinned again on next use
    assert view_of("lying_reach").status == "verified"
    service.close()


def test_a_pins_file_that_does_not_hold_keys_is_refused_naming_it(certified, monkeypatch, isolated_home):
    use(monkeypatch, certified)
    pins = isolated_home / "registry-keys.toml"
    pins.parent.mkdir(parents=True, exist_ok=True)
    pins.write_text(f'[registries]\n"{certified.config.data_dir}" = "ed25519:not-a-key"\n')
    result = RUNNER.invoke(cli_app.app, ["info", "low_reach_ur5e@1.1.1"])
    assert result.exit_code == 1
    assert f"{pins}: invalid registry key pins:" in str(result.exception)
    assert "'ed25519:not-a-key' is not a valid registry key of" in str(result.exception)


# ---- limits and the queue ---------------------------------------------------------------------

def test_an_evaluation_over_its_wall_limit_is_recorded_as_a_failed_certificate_not_a_hang(tmp_path, monkeypatch):
    service = make_service(tmp_path / "registry", certify_wall_s=0.3)
    publish(service, lying_agent(tmp_path / "lying"))
    with bounded(seconds=60):
        assert certify.run_pending(service) == 1
    use(monkeypatch, service)
    result = RUNNER.invoke(cli_app.app, ["info", "lying_reach@1.0.0", "--json"])
    shown = json.loads(result.stdout)["certificate"]
    assert shown["status"] == "verified" and shown["certificate"]["status"] == "failed"
    run = shown["certificate"]["evaluations"][0]
    assert run["status"] == "failed" and run["metrics"] == {}
    assert run["reason"] == "the evaluation did not finish within 0.3 s of wall time (certify_wall_s); it was stopped"
    stack = ur5e_stack(tmp_path, "lying_reach@^1", {"certified": True})
    result = runtime_runner.invoke(runtime_app, ["check", str(stack)])
    assert "low (lying_reach 1.0.0): the registry's reach_pybullet evaluation failed: the evaluation did not " \
           "finish within 0.3 s" in str(result.exception)
    service.close()


def test_an_evaluation_over_its_cpu_limit_is_stopped_and_says_so(tmp_path):
    service = make_service(tmp_path / "registry", certify_cpu_s=0.5, certify_episodes=10_000)
    publish(service, lying_agent(tmp_path / "lying"))
    with bounded(seconds=60):
        certify.run_pending(service)
    run = certify.certificate(service, "lying_reach", "1.0.0").model_dump()["certificate"]["evaluations"][0]
    assert run["status"] == "failed"
    assert run["reason"] == "the evaluation used more than 0.5 s of CPU time (certify_cpu_s); it was stopped"
    service.close()


def test_an_evaluation_that_fails_in_the_worker_is_recorded_with_its_reason(tmp_path):
    # a claim the runtime cannot evaluate: the factory's agent drives a robot "toy" it has no model of
    claim = {"metric": "within_5mm", "value": 1.0, "episodes": 1, "where": "x", "evaluator": "reach_pybullet"}
    service = make_service(tmp_path / "registry")
    publish(service, write_agent(tmp_path / "toy", manifest_dict(evaluation=[claim])))
    with bounded(seconds=60):
        certify.run_pending(service)
    found = certify.certificate(service, "reach_test", "1.0.0").model_dump()["certificate"]
    assert found["status"] == "failed"
    assert found["evaluations"][0]["reason"] == ("the agent's robot 'toy' is not one this registry certifies on: it "
                                                 "evaluates agents on the robots agentpkg ships")
    service.close()


def test_publishing_over_http_queues_the_job_and_returns_before_the_certificate_exists(
        tmp_path, monkeypatch):
    service = make_service(tmp_path / "registry")
    with ThreadedServer(service, certify=True) as server:
        monkeypatch.setenv("AGENTPKG_REGISTRY", server.url)
        monkeypatch.setenv("AGENTPKG_TOKEN", service.create_token(["publish:*"], "ci").token)
        with open_registry() as opened:
            opened.publish(lying_agent(tmp_path / "lying"))
        result = RUNNER.invoke(cli_app.app, ["info", "lying_reach@1.0.0"])
        assert "certificate: none (lying_reach 1.0.0 has no certificate yet: a certification is queued" in \
            result.output
        result = RUNNER.invoke(cli_app.app, ["certify", "lying_reach@1.0.0"])  # not an admin
        assert result.exit_code == 1
        assert "may not request certifications: that needs the admin scope" in str(result.exception)
        while view_of("lying_reach").status == "missing":  # the worker runs it (pytest's timeout bounds a hang)
            time.sleep(0.2)
        assert view_of("lying_reach").claims[0]["supported"] is False
        monkeypatch.setenv("AGENTPKG_TOKEN", service.create_token(["admin"], "admin").token)
        result = RUNNER.invoke(cli_app.app, ["certify", "lying_reach@1.0.0", "--wait", "60"])
        assert result.exit_code == 0, result.output
        assert "claimed within_5mm 1.00, certified 0.00 ✗" in result.output
    with service.sessions() as session:
        assert [j.state for j in session.scalars(select(CertifyJobRow))] == ["done", "done"]
    service.close()


def test_queued_jobs_survive_a_restart_and_a_job_left_running_is_queued_again(tmp_path):
    folder = tmp_path / "registry"
    service = make_service(folder)
    publish(service, lying_agent(tmp_path / "lying"))
    publish(service, lying_agent(tmp_path / "liar_two", name="liar_two"))
    with service.sessions() as session:  # a worker died while running the second one
        session.execute(update(CertifyJobRow).where(CertifyJobRow.name == "liar_two").values(
            state="running", started_at=certify.utcnow().replace(year=2020)))
        session.commit()
    service.close()
    restarted = RegistryService(RegistryConfig.for_folder(folder))
    assert certify.run_pending(restarted) == 2
    for name in ("lying_reach", "liar_two"):
        assert certify.certificate(restarted, name, "1.0.0").certificate.status == "measured"
    restarted.close()


def test_certify_refuses_what_it_cannot_certify(certified, monkeypatch, tmp_path):
    use(monkeypatch, certified)
    with open_registry() as opened:
        opened.publish(write_agent(tmp_path / "plain"))  # claims nothing
    result = RUNNER.invoke(cli_app.app, ["certify", "reach_test@1.0.0"])
    assert result.exit_code == 1 and "reach_test 1.0.0 claims no evaluation the registry can run" in \
        str(result.exception)
    result = RUNNER.invoke(cli_app.app, ["certify", "reach_test@^1"])
    assert "certify takes NAME@VERSION with an exact version, not 'reach_test@^1'" in str(result.exception)
    result = RUNNER.invoke(cli_app.app, ["certify", "reach_test@9.9.9"])
    assert "reach_test has no version 9.9.9" in str(result.exception)


# ---- claims and requirements are validated ----------------------------------------------------

def _manifest_text(**evaluation) -> str:
    data = tomllib.loads((AGENTS / "low_reach_ur5e" / "agent.toml").read_text())
    data["evaluation"] = [{"metric": "within_5mm", "value": 1.0, "episodes": 1, "where": "x", **evaluation}]
    return tomli_w.dumps(data)


@pytest.mark.parametrize("evaluation, message", [
    ({"evaluator": "reach_pybulet"}, "unknown evaluator 'reach_pybulet' (did you mean 'reach_pybullet'?)"),
    ({"evaluator": "reach_pybullet", "metric": "success_rate"},
     "evaluator 'reach_pybullet' measures within_5mm, within_10mm, median_time_s, not 'success_rate'"),
    ({"evaluator": "grid_standard_starts", "metric": "success_rate"},
     "evaluator 'grid_standard_starts' runs a high-level agent; this one is low-level"),
])
def test_a_claim_names_a_known_evaluator_and_a_metric_it_measures(evaluation, message):
    with pytest.raises(ManifestError) as caught:
        parse_manifest(_manifest_text(**evaluation))
    assert message in str(caught.value)


def test_the_shipped_agents_claim_the_evaluations_the_registry_runs():
    claims = {name: {(e.evaluator, e.metric) for e in load_manifest(AGENTS / name).evaluation if e.evaluator}
              for name in ("low_reach_ur5e", "low_reach_panda", "high_stacking")}
    assert claims["low_reach_panda"] == claims["low_reach_ur5e"] == {
        ("reach_pybullet", "within_5mm"), ("reach_pybullet", "within_10mm"), ("reach_pybullet", "median_time_s")}
    assert claims["high_stacking"] == {("grid_standard_starts", "success_rate"),
                                       ("grid_standard_starts", "plan_length_ratio")}


@pytest.mark.parametrize("requirements, message", [
    ({"certified_min": {"within_5m": 0.95}}, "unknown certified metric 'within_5m' (did you mean 'within_5mm'?)"),
    ({"certified_min": {"within_5mm": "0.95"}}, "requirements.certified_min.within_5mm: Input should be a valid number"),
    ({"certified_min": {"within_5mm": 95}}, "within_5mm is a fraction (0 to 1), so a bar of 95 can never be met"),
    ({"certified": "yes"}, "requirements.certified: Input should be a valid boolean"),
    ({"certifed": True}, "unknown field 'certifed' (did you mean 'certified'?)"),
    ({"certified_min": {f"m{i}": 0.5 for i in range(100)}}, "100 bars, over the limit of 16 a stack may set"),
])
def test_a_stack_s_requirements_are_strict_and_bounded(tmp_path, requirements, message):
    with pytest.raises(StackError) as caught:
        load_stack(ur5e_stack(tmp_path, "low_reach_ur5e@^1", requirements))
    assert message in str(caught.value)
