"""Hostile model files for `agentpkg export`: nothing stored in them runs unless `--trust-pickles` says so.

A real SB3 zip (a tiny PPO trained for a few hundred steps) is altered the way an attacker would:
its JSON `data` keeps the readable fields but every `:serialized:` cloudpickle becomes a payload
whose `__reduce__` calls `os.system("touch MARKER")`; `policy.pth` becomes a torch.save whose
pickle holds the same payload; a VecNormalize file holds it too. Each test proves the marker is
never created without the flag (and, so that it cannot pass for the wrong reason, that the same
file does create it where the flag lets SB3 / pickle load it).
"""
from __future__ import annotations

import base64
import io
import json
import os
import pickle
import shlex
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from agentpkg.client.cli.app import _register, app  # noqa: E402
from agentpkg.client.export import ExportError, export_sb3  # noqa: E402
from agentpkg.manifests.manifest import load_manifest  # noqa: E402
from agentpkg.manifests.policy_runner import PolicyRunner  # noqa: E402
from tests.hostile import refused  # noqa: E402

torch.set_num_threads(1)
_register()
runner = CliRunner()


class _Payload:
    """Unpickling this runs a shell command that creates `marker`."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(self.marker)}",)


def _payload(marker: Path) -> str:
    return base64.b64encode(pickle.dumps(_Payload(marker))).decode()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    folder = tmp_path_factory.mktemp("model")
    env = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    model = sb3.PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    model.save(folder / "model.zip")
    env.save(str(folder / "vecnormalize.pkl"))
    return model, folder


def _rewrite(source: Path, target: Path, **members: bytes) -> Path:
    """A copy of the zip `source` with some members replaced."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as copy:
        for info in original.infolist():
            copy.writestr(info.filename, members.get(info.filename.replace(".", "_"), original.read(info)))
    return target


def _hostile_data(source: Path, marker: Path, edit=None) -> bytes:
    data = json.loads(zipfile.ZipFile(source).read("data"))
    poisoned = [key for key, value in data.items() if isinstance(value, dict) and ":serialized:" in value]
    for key in poisoned:
        data[key][":serialized:"] = _payload(marker)
    assert {"observation_space", "action_space", "policy_class", "lr_schedule"} <= set(poisoned)
    if edit is not None:
        edit(data)
    return json.dumps(data).encode()


def test_export_reads_a_zip_with_poisoned_pickles_without_running_them(trained, tmp_path):
    model, folder = trained
    marker = tmp_path / "marker"
    hostile = _rewrite(folder / "model.zip", tmp_path / "hostile.zip", data=_hostile_data(folder / "model.zip", marker))
    result = runner.invoke(app, ["export", str(hostile), str(tmp_path / "out"), "--env", "Pendulum-v1",
                                 "--vecnormalize", str(folder / "vecnormalize.pkl"), "--json"])
    assert result.exit_code == 0, result.output
    assert not marker.exists()
    # the safe path exported the real policy: the installed-agent path matches the trained model
    manifest = load_manifest(tmp_path / "out")
    policy = PolicyRunner(manifest, (tmp_path / "out" / "policy.onnx").read_bytes())
    obs = np.random.default_rng(5).uniform([-1, -1, -8], [1, 1, 8], (500, 3)).astype(np.float32)
    vecnorm = VecNormalize.load(str(folder / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    expected, _ = model.predict(vecnorm.normalize_obs(obs), deterministic=True)
    assert np.max(np.abs(policy.act_batch({"observation": obs}).reshape(500, -1) - expected)) < 1e-6
    assert "nothing in the zip was unpickled" in manifest.training.notes

    # the payload is real: Stable-Baselines3's own load (the opt-in) runs it
    runner.invoke(app, ["export", str(hostile), str(tmp_path / "trusted"), "--env", "Pendulum-v1", "--trust-pickles"])
    assert marker.exists()


def test_a_policy_pth_holding_a_pickled_payload_is_refused_by_the_weights_only_loader(trained, tmp_path):
    _, folder = trained
    marker = tmp_path / "marker"
    state = torch.load(io.BytesIO(zipfile.ZipFile(folder / "model.zip").read("policy.pth")), weights_only=True)
    buffer = io.BytesIO()
    torch.save({**state, "evil": _Payload(marker)}, buffer)
    hostile = _rewrite(folder / "model.zip", tmp_path / "hostile.zip", policy_pth=buffer.getvalue())
    refused(lambda: export_sb3(hostile, tmp_path / "out", env_id="Pendulum-v1"), ExportError,
            r"hostile\.zip: its policy\.pth is not plain weights: torch's weights-only loader refused it "
            r"\(UnpicklingError: Trying to load unsupported GLOBAL posix\.system[^)]*\); nothing in it was run")
    assert not marker.exists() and not (tmp_path / "out").exists()
    # with the opt-in it is still refused: SB3 itself reads policy.pth weights-only
    refused(lambda: export_sb3(hostile, tmp_path / "out", env_id="Pendulum-v1", trust_pickles=True), ExportError,
            "Stable-Baselines3 could not load it as PPO")
    assert not marker.exists()


def test_the_refusal_is_one_paragraph_from_the_real_console_script(trained, tmp_path):
    _, folder = trained
    marker = tmp_path / "marker"
    state = torch.load(io.BytesIO(zipfile.ZipFile(folder / "model.zip").read("policy.pth")), weights_only=True)
    buffer = io.BytesIO()
    torch.save({**state, "evil": _Payload(marker)}, buffer)
    hostile = _rewrite(folder / "model.zip", tmp_path / "hostile.zip", policy_pth=buffer.getvalue(),
                       data=_hostile_data(folder / "model.zip", marker))
    agentpkg = Path(sys.executable).parent / "agentpkg"
    result = subprocess.run([str(agentpkg), "export", str(hostile), str(tmp_path / "out"), "--env", "Pendulum-v1"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert "error:" in result.stderr and "its policy.pth is not plain weights" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_spaces_that_only_the_pickle_holds_need_env_or_the_flag(trained, tmp_path):
    _, folder = trained
    marker = tmp_path / "marker"

    def strip_readable(data):  # as if the space's fields were not written: only its pickle says it
        data["observation_space"] = {k: v for k, v in data["observation_space"].items() if k.startswith(":")}

    hostile = _rewrite(folder / "model.zip", tmp_path / "hostile.zip",
                       data=_hostile_data(folder / "model.zip", marker, strip_readable))
    error = refused(lambda: export_sb3(hostile, tmp_path / "out", env_id="Nowhere-v0", rate_hz=20), ExportError,
                    r"hostile\.zip: its observation_space cannot be read from the zip's text \(its readable fields "
                    r"lack 'low'\); export reads SB3 zips without unpickling them, and this needs it")
    assert "Give --env ENV_ID" in str(error) and "--trust-pickles" in str(error)
    assert "runs the pickled code" in str(error)
    assert not marker.exists() and not (tmp_path / "out").exists()
    # the safe path: the environment says the spaces
    result = export_sb3(hostile, tmp_path / "out", env_id="Pendulum-v1")
    assert "observation_space cannot be read without unpickling" in " ".join(result.warnings)
    assert not marker.exists()


@pytest.mark.parametrize("key, text, message", [
    ("features_extractor_class", "<class '__main__.Evil'>", r"uses the features extractor Evil"),
    ("activation_fn", "<class 'os.system'>", r"policy_kwargs\['activation_fn'\] is os\.system, which is not one of "
                                              r"the classes read without unpickling"),
    ("activation_fn", "<function evil at 0x7f00>", r"policy_kwargs\['activation_fn'\] is '<function evil at 0x7f00>'"),
    ("optimizer_hook", "<function evil at 0x7f00>", r"policy_kwargs\['optimizer_hook'\] is <function evil"),
])
def test_policy_kwargs_naming_code_are_refused(trained, tmp_path, key, text, message):
    _, folder = trained
    marker = tmp_path / "marker"

    def name_code(data):
        data["policy_kwargs"] = {":type:": "<class 'dict'>", ":serialized:": _payload(marker), key: text}

    hostile = _rewrite(folder / "model.zip", tmp_path / "hostile.zip",
                       data=_hostile_data(folder / "model.zip", marker, name_code))
    refused(lambda: export_sb3(hostile, tmp_path / "out", env_id="Pendulum-v1"), ExportError, message)
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_a_vecnormalize_file_holding_a_payload_is_refused(trained, tmp_path):
    _, folder = trained
    marker = tmp_path / "marker"
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    refused(lambda: export_sb3(folder / "model.zip", tmp_path / "out", env_id="Pendulum-v1",
                               vecnormalize=tmp_path / "evil.pkl"), ExportError,
            r"evil\.pkl: it names posix\.system, which VecNormalize statistics never hold; nothing in it was run")
    assert not marker.exists() and not (tmp_path / "out").exists()
    # hidden inside real statistics (a RunningMeanStd's state), it is found all the same
    stats = VecNormalize.load(str(folder / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    stats.obs_rms.count = _Payload(marker)
    stats.save(str(tmp_path / "inside.pkl"))
    refused(lambda: export_sb3(folder / "model.zip", tmp_path / "out", env_id="Pendulum-v1",
                               vecnormalize=tmp_path / "inside.pkl"), ExportError, r"it names posix\.system")
    assert not marker.exists()
    # the payload is real: pickle (the opt-in) runs it
    refused(lambda: export_sb3(folder / "model.zip", tmp_path / "out", env_id="Pendulum-v1",
                               vecnormalize=tmp_path / "evil.pkl", trust_pickles=True), ExportError,
            "holds an object of type int, not a VecNormalize")
    assert marker.exists()


def test_the_flag_says_what_it_does():
    result = runner.invoke(app, ["export", "--help"], terminal_width=200)
    assert result.exit_code == 0
    text = " ".join(result.output.replace("│", " ").split())
    assert "--trust-pickles" in text
    assert "executes code stored in the files; only for files you made yourself" in text


def test_a_model_file_name_cannot_write_keys_into_agent_toml(trained, tmp_path):
    _, folder = trained
    crafted = tmp_path / 'm\ntags = ["evil"] #.zip'
    crafted.write_bytes((folder / "model.zip").read_bytes())
    export_sb3(crafted, tmp_path / "out", env_id="Pendulum-v1")
    text = (tmp_path / "out" / "agent.toml").read_text()
    manifest = load_manifest(tmp_path / "out")
    assert manifest.tags == []
    assert text.splitlines()[0].endswith('from m\\u000atags = ["evil"] #.zip.')
