"""`load` an agent (by requirement from the registry, or from a folder or archive) and call it: `Agent.act`.

This is the layer under the public `agentpkg` module:

    import agentpkg
    agent = agentpkg.load("low_reach_ur5e@^1")     # installs if needed, then loads from the store
    agent = agentpkg.load("./my_agent")            # a folder or an .agent archive, verified first
    action = agent.act({"goal": ..., ...})         # one sample -> the action; a leading batch axis -> a batch

Every package is verified before use, the same checks `agentpkg verify` runs (manifest, declared
files, digests for archives, the ONNX graph against the ports). `act` runs the package's ONNX
policy through `manifests.onnx_policy.OnnxPolicy`; its input checks are precomputed
(`client.agent_inputs`) so a call with arrays of the declared dtype and shape costs one
concatenation and one range comparison on top of onnxruntime.
"""
from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from operator import itemgetter
from pathlib import Path

import numpy as np

from client.agent_inputs import InputLayout, check_keys, check_range, convert, refuse
from client.package import LoadedPackage, verify_path
from manifests.archive import ARCHIVE_SUFFIX, sha256_hex
from manifests.archive_stream import pack_files
from manifests.errors import ManifestError, NotFound
from manifests.manifest import AgentManifest
from manifests.onnx_policy import OnnxPolicy
from manifests.ports import Port
from manifests.semver import Requirement
from manifests.verify import VerifiedPackage


class Agent:
    """A loaded, verified agent: its manifest, its ports, and `act`.

    Non-finite inputs are always refused (InterfaceMismatch); `strict=True` also refuses values outside
    a port's declared range (by default they reach the policy as they are, as in the runtime).
    """

    def __init__(self, manifest: AgentManifest, model_bytes: bytes, *, source: str, strict: bool = False,
                 sha256: str | None = None, files: dict[str, bytes] | None = None, warnings: list[str] | None = None):
        self.manifest = manifest
        self.warnings = list(warnings or [])  # what verify found legal but suspicious (e.g. actions off range)
        self.source = source
        self.strict = strict
        self._sha256 = sha256
        self._files = files
        self._model_bytes = model_bytes
        self._policy = OnnxPolicy(manifest, model_bytes)
        self._session = self._policy.session
        self._outputs = [manifest.policy.output]
        self._layouts = [InputLayout.build(manifest, i) for i in manifest.policy.inputs]
        self._dtype_of = {p.name: layout.dtype for layout in self._layouts for p in layout.ports}
        # the fast path, per ONNX input: (layout, a getter for its ports or None for one port, the first
        # port's name, the ports' shapes, the one-sample ONNX shape); several ports concatenate flat, so
        # only ports of one axis take it
        self._fast = [(layout, itemgetter(*[p.name for p in layout.ports]) if len(layout.ports) > 1 else None,
                       layout.ports[0].name, [tuple(p.shape) for p in layout.ports], (1, *layout.shape))
                      for layout in self._layouts
                      if len(layout.ports) == 1 or all(len(p.shape) == 1 for p in layout.ports)]
        if len(self._fast) != len(self._layouts):
            self._fast = []  # a multi-axis port concatenated with others: always the checked path
        self._port_count = len(manifest.input_ports)
        self._only_port = manifest.input_ports[0].name
        # identity without scale changes nothing: skip the call (a tenth of the budget on a small policy)
        self._plain = manifest.policy.transform == "identity" and manifest.policy.scale is None

    # What it is ---------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.manifest.name

    @property
    def version(self) -> str:
        return self.manifest.version

    @property
    def ports(self) -> dict[str, Port]:
        """The input ports (observations and goals) by name, in the manifest's order."""
        return {p.name: p for p in self.manifest.input_ports}

    @property
    def action_port(self) -> Port:
        return self.manifest.action_port

    @property
    def rate_hz(self) -> float:
        return self.manifest.rate.hz

    @functools.cached_property
    def sha256(self) -> str:
        """The package digest: the archive's sha256 (for a folder, of the archive `agentpkg pack` would write)."""
        if self._sha256 is None:
            self._sha256 = sha256_hex(pack_files(self._files or {}))
        return self._sha256

    @functools.cached_property
    def policy_sha256(self) -> str:
        """The ONNX policy file's sha256 (unchanged when only the manifest changes, e.g. an evaluation added)."""
        return sha256_hex(self._model_bytes)

    def __repr__(self) -> str:
        inputs = ", ".join(f"{p.name} {p.shape}" for p in self.manifest.input_ports)
        action = self.action_port
        out = f"{action.name} n={action.n}" if action.n else f"{action.name} {action.shape}"
        return (f"<Agent {self.name} {self.version} ({self.manifest.level} level, {self.rate_hz:g} Hz): "
                f"{inputs} -> {out}>")

    # Calling it ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Start of an episode. Today's policies are feed-forward (no state), so this does nothing;
        call it anyway, so a loop keeps working when an agent with memory arrives."""

    def act(self, observation: Mapping[str, object] | np.ndarray | object) -> np.ndarray:
        """The action for one sample (shape of the action port), or for a batch ([B, *action shape]).

        `observation` is a dict {input port: array}, or for an agent with one input port the array
        itself. Each port takes its shape, the flat [size], or a scalar for a size-1 port; a leading
        batch axis on every port gives a batch of actions. A discrete action is an int64 array [1].
        """
        feeds = self._fast_feeds(observation)
        batch = None
        if feeds is None:
            feeds, batch = self._checked_feeds(observation)
        action = self._session.run(self._outputs, feeds)[0]
        if not self._plain:
            action = self._policy.transform(action)
        return action[0] if batch is None else action

    def _fast_feeds(self, observation) -> dict[str, np.ndarray] | None:
        """Feeds for one sample given exactly as declared (arrays of the ports' dtype and shape), or None
        to take the checked path, which converts what it can and says what is wrong."""
        if type(observation) is dict:
            if len(observation) != self._port_count:
                return None
            values = observation
        elif type(observation) is np.ndarray and self._port_count == 1:
            values = {self._only_port: observation}
        else:
            return None
        feeds = {}
        for layout, getter, first, shapes, one in self._fast:
            try:
                if getter is None:
                    x = values[first]
                    if x.shape != shapes[0] or type(x) is not np.ndarray:
                        return None
                else:
                    parts = getter(values)
                    if [p.shape for p in parts] != shapes:
                        return None
                    x = np.concatenate(parts)
            except (KeyError, AttributeError, ValueError):  # a missing port, a list, a multi-axis port
                return None
            # builtin dtypes are singletons: `is` is the cheap exact test (float64 or '>f4' take the checked path)
            if x.dtype is not layout.dtype or not (layout.in_range(x) if self.strict else layout.finite(x)):
                return None
            x = x.reshape(one)
            feeds[layout.name] = x if layout.mean is None else (x - layout.mean) / layout.std
        return feeds

    def _checked_feeds(self, observation) -> tuple[dict[str, np.ndarray], int | None]:
        ports = self.manifest.input_ports
        names = [p.name for p in ports]
        who = f"{self.name} {self.version}"
        if isinstance(observation, Mapping):
            problems = check_keys(names, observation.keys())
            values = {str(k): v for k, v in observation.items()}
        elif len(ports) == 1:
            problems, values = [], {names[0]: observation}
        else:
            raise refuse(who, [f"got {type(observation).__name__}, but this agent has {len(ports)} input ports "
                               f"({', '.join(names)}): pass a dict {{port name: array}}"], ports)
        arrays: dict[str, np.ndarray] = {}
        batches: dict[str, int | None] = {}
        for port in ports:
            if port.name not in values:
                continue
            converted = convert(port, values[port.name], self._dtype_of[port.name], problems)
            if converted is not None:
                arrays[port.name], batches[port.name] = converted
                if self.strict:
                    check_range(port, arrays[port.name], problems)
        if len(set(batches.values())) > 1:
            shown = ", ".join(f"{n}: {'one sample' if b is None else f'a batch of {b}'}" for n, b in batches.items())
            problems.append(f"the ports disagree on the batch ({shown}); give every port the same leading axis")
        if problems:
            raise refuse(who, problems, ports)
        batch = next(iter(batches.values()))
        rows = 1 if batch is None else batch
        feeds = {}
        for layout in self._layouts:
            parts = [arrays[p.name] for p in layout.ports]
            x = parts[0] if len(parts) == 1 else np.concatenate([a.reshape(rows, -1) for a in parts], axis=1)
            x = x.reshape(rows, *layout.shape)
            feeds[layout.name] = x if layout.mean is None else (x - layout.mean) / layout.std
        return feeds, batch


def _looks_like_path(text: str) -> bool:
    return "/" in text or os.sep in text or text.endswith(ARCHIVE_SUFFIX) or text in (".", "..")


def load(source: str | os.PathLike, *, strict: bool = False, registry: str | None = None,
         offline: bool | None = None) -> Agent:
    """An `Agent` from a requirement (`NAME`, `NAME@^1`, `NAME@1.2.3`) or a folder / `.agent` archive.

    A `Path`, or a string with a `/` or ending in `.agent`, is a path; any other string is a
    requirement, installed as `agentpkg install` does (from `registry`, else the configured one;
    `offline` or an unreachable registry: the best match in the store and cache) unless it is
    installed already. Either way the package is verified before use.
    """
    text = os.fspath(source)
    if isinstance(source, os.PathLike) or _looks_like_path(text):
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
    from client.registry import open_registry  # the registry (and its backends) only when one is needed

    notes: list[str] = []  # e.g. a yanked exact pin: kept as the agent's warnings
    try:
        with open_registry(registry=registry, offline=offline, notify=notes.append) as opened:
            installed = opened.install(requirement)
    except NotFound as error:
        if Path(text).exists():
            error.hint = f"A folder or file named '{text}' exists here: load it as ./{text}."
        raise
    package, verified = verify_path(installed.path)
    verified.warnings[:0] = notes
    return _agent(package, verified, strict, installed.sha256)


def _agent(package: LoadedPackage, verified: VerifiedPackage, strict: bool, sha256: str | None) -> Agent:
    manifest = verified.manifest
    return Agent(manifest, package.files[manifest.policy.file], source=package.source, strict=strict,
                 sha256=sha256, files=package.files, warnings=verified.warnings)
