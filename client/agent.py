"""`load` an agent (by requirement from the registry, or from a folder or archive) and call it: `Agent.act`.

This is the layer under the public `agentpkg` module:

    import agentpkg
    agent = agentpkg.load("low_reach_ur5e@^1")     # installs if needed, then loads from the store
    agent = agentpkg.load("./my_agent")            # a folder or an .agent archive, verified first
    action = agent.act({"goal": ..., ...})         # one sample -> the action; a leading batch axis -> a batch
    action, state = agent.predict(obs)            # Stable-Baselines3's predict (client/sb3_compat.py)

Every package is verified before use, the same checks `agentpkg verify` runs (manifest, declared
files, digests for archives, the ONNX graph against the ports); an installed one is verified in
full the first time it is loaded and from its record after that (`client.package.load_installed`),
so loading it again needs neither `onnx` nor the verification sandbox. `act` and `reset` are the policy
runner's (`manifests.policy_runner.PolicyRunner`, which the runtime and verify use too): its input
checks are precomputed, so a call with arrays of the declared dtype and shape costs one
concatenation and one range comparison on top of onnxruntime.
"""
from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agentpkg.client.settings import Settings
from agentpkg.client.verified_record import on_record
from agentpkg.manifests.errors import ManifestError, NotFound
from agentpkg.manifests.package_io import ARCHIVE_SUFFIX
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.manifests.runner_plan import PortPlan, RunnerPlan
from agentpkg.manifests.semver import Requirement

if TYPE_CHECKING:
    from agentpkg.client.package import LoadedPackage
    from agentpkg.client.sb3_compat import Predictor
    from agentpkg.manifests.manifest import AgentManifest
    from agentpkg.manifests.verify import VerifiedPackage



class Agent:
    """A loaded, verified agent: its manifest, its ports, `act`, and `predict` (Stable-Baselines3's).

    Non-finite inputs are always refused (InterfaceMismatch); `strict=True` also refuses values outside
    a port's declared range (by default they reach the policy as they are, as in the runtime).
    An agent loaded from its verification record (an installed one, loaded again) parses its
    manifest only when `manifest` is first asked for.
    """

    def __init__(self, spec: AgentManifest | RunnerPlan, model_bytes: bytes, *, source: str, strict: bool = False,
                 sha256: str | None = None, files: Mapping[str, bytes] | None = None,
                 warnings: list[str] | None = None, manifest_text: bytes | None = None):
        self._manifest = None if isinstance(spec, RunnerPlan) else spec
        self._manifest_text = manifest_text  # the verified manifest's bytes, parsed when first needed
        self.warnings = list(warnings or [])  # what verify found legal but suspicious (e.g. actions off range)
        self.source = source
        self.strict = strict
        self._sha256 = sha256
        self._files = files
        self._model_bytes = model_bytes
        self._runner = PolicyRunner(spec, model_bytes)
        self.plan = self._runner.plan

    # What it is ---------------------------------------------------------------------------------
    @property
    def manifest(self) -> AgentManifest:
        if self._manifest is None:
            from agentpkg.manifests.manifest import parse_manifest

            self._manifest = parse_manifest((self._manifest_text or b"").decode(), self.source)
        return self._manifest

    @property
    def name(self) -> str:
        return self.plan.name

    @property
    def version(self) -> str:
        return self.plan.version

    @property
    def ports(self) -> dict[str, PortPlan]:
        """The input ports (observations and goals) by name, in the manifest's order: each its name,
        shape, dtype, range and `summary()` (the whole `Port` is in `manifest.ports`)."""
        return {p.name: p for p in self.plan.input_ports}

    @property
    def action_port(self) -> PortPlan:
        return self.plan.action_port

    @property
    def rate_hz(self) -> float:
        return self.manifest.rate.hz

    @functools.cached_property
    def sha256(self) -> str:
        """The package digest: the archive's sha256 (for a folder, of the archive `agentpkg pack` would write)."""
        if self._sha256 is None:
            from agentpkg.manifests.package_io.archive import sha256_hex
            from agentpkg.manifests.package_io.archive_stream import pack_files

            self._sha256 = sha256_hex(pack_files(dict(self._files or {})))
        return self._sha256

    @functools.cached_property
    def policy_sha256(self) -> str:
        """The ONNX policy file's sha256 (unchanged when only the manifest changes, e.g. an evaluation added)."""
        import hashlib

        return hashlib.sha256(self._model_bytes).hexdigest()

    def __repr__(self) -> str:
        inputs = ", ".join(f"{p.name} {list(p.shape)}" for p in self.plan.input_ports)
        action = self.action_port
        out = f"{action.name} n={action.n}" if action.n else f"{action.name} {list(action.shape)}"
        return (f"<Agent {self.name} {self.version} ({self.manifest.level} level, {self.rate_hz:g} Hz): "
                f"{inputs} -> {out}>")

    # Calling it ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Start of an episode: a recurrent policy's state goes back to its initial value (a feed-forward
        policy has none, so nothing changes); call it anyway, so a loop works with either."""
        self._runner.reset()

    def act(self, observation: Mapping[str, object] | np.ndarray | object) -> np.ndarray:
        """The action for one sample (shape of the action port), or for a batch ([B, *action shape]).

        `observation` is a dict {input port: array}, or for an agent with one input port the array
        itself. Each port takes its shape, the flat [size], or a scalar for a size-1 port; a leading
        batch axis on every port gives a batch of actions. A discrete action is an int64 array [1].
        A recurrent policy's state is carried from one call to the next (see `reset`).
        """
        return self._runner.act(observation, strict=self.strict)

    def predict(self, observation: Mapping[str, object] | np.ndarray | object, state: object = None,
                episode_start: object = None, deterministic: bool = True) -> tuple[np.ndarray, tuple | None]:
        """Stable-Baselines3's `predict`: `(action, state)` for one observation or a batch (one row per env),
        so SB3's `evaluate_policy`, enjoy loops and huggingface_sb3 code run this agent unchanged.

        Actions are shaped as SB3 returns them (a Discrete action: a 0-d int64 array, `[n_envs]` for a
        batch). A recurrent agent's state is passed in and returned as SB3 does (None to start, then what
        the last call returned; `episode_start` resets the rows whose flag is set), never carried here:
        `act`'s own state is untouched. A feed-forward agent returns None as the state. See
        `client/sb3_compat.py`.
        """
        return self._predictor.predict(observation, state, episode_start, deterministic)

    @functools.cached_property
    def _predictor(self) -> Predictor:
        from agentpkg.client.sb3_compat import Predictor

        return Predictor(self._runner, self.strict)


def _looks_like_path(text: str) -> bool:
    return "/" in text or os.sep in text or text.endswith(ARCHIVE_SUFFIX) or text in (".", "..")


def load(source: str | os.PathLike, *, strict: bool = False, registry: str | None = None,
         offline: bool | None = None) -> Agent:
    """An `Agent` from a requirement (`NAME`, `NAME@^1`, `NAME@1.2.3`) or a folder / `.agent` archive.

    A `Path`, or a string with a `/` or ending in `.agent`, is a path; any other string is a
    requirement. An installed version that matches it is used as it is (the highest; a range never
    picks one yanked when it was installed), without asking a registry: `agentpkg install` is how
    the store gets newer versions. Otherwise, or when `registry` is given, it is installed as
    `agentpkg install` does (from `registry`, else the configured one; `offline` or an unreachable
    registry: the best match in the store and cache). Either way the package is verified before
    use; an installed one that was loaded before starts from its verification record
    (`client/verified_record.py`), which needs neither the manifest models nor `onnx`.
    Under AGENTPKG_REQUIRE_SIGNED every load goes through the install's signature check.
    """
    text = os.fspath(source)
    if isinstance(source, os.PathLike) or _looks_like_path(text):
        from agentpkg.client.package import verify_path

        path = Path(text)
        if not path.exists():
            raise NotFound(f"{text}: no such agent folder or archive",
                           hint="Give a folder holding agent.toml, an .agent archive, or a requirement like NAME@^1.")
        package, verified = verify_path(path)
        return _agent(package, verified, strict, package.archive_sha256)
    try:
        requirement = Requirement.parse(text)
    except ManifestError as error:
        raise NotFound(f"'{text}' is neither a requirement (NAME or NAME@REQ) nor an agent path: {error.message}",
                       hint="Agent names are lowercase letters, digits and underscores; give a folder as ./NAME.") \
            from None
    from agentpkg.client.store import best_installed

    settings = Settings()
    found = best_installed(requirement, settings) if registry is None and not settings.require_signed else None
    if found is not None and found.kind != "agent":  # a composite in the store: it runs, it is not loaded
        raise NotFound(f"{found.name} {found.version} is installed as a package of kind '{found.kind}' (a composite "
                       "stack), not an agent: `agentpkg.load` loads agents",
                       hint=f"Run it with `runtime run {found.name}@{found.version}`; `agentpkg tree {found.name}` "
                            "lists the agents it pins, which load by name.")
    notes: list[str] = []  # e.g. a yanked exact pin: kept as the agent's warnings
    if found is None or found.yanked:  # a yanked exact pin: the install path says so
        from agentpkg.client.registry import open_registry  # the registry (and its backends) only when one is needed

        try:
            with open_registry(registry=registry, offline=offline, notify=notes.append) as opened:
                found = opened.install(requirement)
        except NotFound as error:
            if Path(text).exists():
                error.hint = f"A folder or file named '{text}' exists here: load it as ./{text}."
            raise
    kept = on_record(found.path, found.sha256)  # loaded before: no manifest models, no onnx
    if kept is not None:
        return Agent(kept.plan, kept.policy, source=str(found.path), strict=strict, sha256=found.sha256,
                     warnings=[*notes, *kept.warnings], manifest_text=kept.manifest)
    from agentpkg.client.package import load_installed

    package, verified = load_installed(found.path, found.sha256)  # verified once, then on record
    verified.warnings[:0] = notes
    return _agent(package, verified, strict, found.sha256)


def _agent(package: LoadedPackage, verified: VerifiedPackage, strict: bool, sha256: str | None) -> Agent:
    manifest = verified.manifest
    return Agent(manifest, package.files[manifest.policy.file], source=package.source, strict=strict,
                 sha256=sha256, files=package.files, warnings=verified.warnings)
