"""Writing an exported agent folder: agent.toml, policy.onnx and README.md, verified before written.

An export into a folder with an agent.toml (one `agentpkg init` made, or an earlier export being
replaced with --force) keeps the author's choices from it
(name, version, description, license, authors, tags, rate, environment, embodiment, files, and per
port the type, unit, frame, description, labels and joints) and fills in the rest; the card's
"Training" skeleton section gets the export facts. The whole package is checked with `verify` in
memory first, so a refused export writes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from agentpkg.client.export.base import ExportError
from agentpkg.client.export.scaffold import Comments, card_text, chosen_name, default_author, manifest_text
from agentpkg.client.spaces import env_version
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.manifests.kinds import DEFAULT_KIND
from agentpkg.manifests.manifest import MANIFEST_FILE, AgentManifest
from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.manifests.ports import PORT_TYPES
from agentpkg.manifests.toml_safe import load_toml_file
from agentpkg.manifests.verify import verify_files

CARD_FILE = "README.md"
DEFAULT_RATE_HZ = 10.0  # a placeholder where neither --rate nor the env's render_fps gives one
KEPT_TOP = ("name", "version", "level", "description", "license", "authors", "tags", "rate", "environment",
            "embodiment")
KEPT_PORT = ("type", "unit", "frame", "description", "labels", "joints", "channels")
TRAINING_SKELETON = "## Training\n\nTODO:"


@dataclass
class Written:
    manifest: AgentManifest
    manifest_path: Path
    policy_path: Path
    card_path: Path
    card_written: bool


def existing_manifest(folder: Path) -> dict | None:
    path = folder / MANIFEST_FILE
    if not path.is_file():
        return None
    try:
        return load_toml_file(path, "agent manifest", ExportError)[0]
    except ExportError as error:
        raise ExportError(f"{error.message}; the export would keep its choices",
                          hint="Fix it, or remove it to export into a fresh manifest.") from None


def _merge_port(new: dict, old: dict) -> dict:
    """The author's choices for a port, where they still fit the exported shape."""
    merged = dict(new)
    if old.get("shape") != new["shape"] or old.get("role", "observation") != new["role"]:
        return merged
    for key in KEPT_PORT:
        if key in old:
            merged[key] = old[key]
    kind = PORT_TYPES.get(str(merged.get("type")))
    if kind is None or (kind.shape is not None and list(kind.shape) != new["shape"]) \
            or ((new["type"] in ("index", "discrete_action")) != (merged["type"] in ("index", "discrete_action"))):
        merged["type"] = new["type"]
    return merged


def merge_author_choices(data: dict, old: dict | None, explicit: tuple[str, ...] = ()) -> dict:
    """`data` with the author's choices from the old manifest, except where the command gave them (`explicit`)."""
    if not old:
        return data
    merged = dict(data)
    for key in KEPT_TOP:
        if key in old and key not in explicit:
            merged[key] = old[key]
    merged["files"] = sorted({*data.get("files", []), *old.get("files", [])})
    old_ports = {p.get("name"): p for p in old.get("ports", []) if isinstance(p, dict)}
    merged["ports"] = [_merge_port(p, old_ports[p["name"]]) if p["name"] in old_ports else p for p in data["ports"]]
    return merged


UNIT_TODO = 'TODO: choose the unit ("1" = dimensionless)'
LICENSE_TODO = "TODO: choose a license (an SPDX id, e.g. Apache-2.0 or MIT)"


def exported_manifest(folder: Path, *, name: str | None, level: str, description: str, env_id: str | None,
                      rate_hz: float, ports: list[dict], inputs: list[dict], output: str,
                      transform: str) -> tuple[dict, dict]:
    """(manifest data, TODO comments) every export starts from; the exporter adds [training]."""
    check_target(folder, True, env_id=env_id, level=level)
    data: dict = {
        "kind": DEFAULT_KIND, "name": chosen_name(folder, name), "version": "0.1.0", "level": level,
        "description": description, "license": "UNLICENSED", "authors": [default_author()], "files": [CARD_FILE],
        "rate": {"hz": rate_hz, "tolerance": 0.05, "mode": "periodic"},
    }
    if env_id:
        version = env_version(env_id)
        data["environment"] = {"id": env_id, **({"version": version} if version else {})}
    data["policy"] = {"file": "policy.onnx", "output": output, "action": ports[-1]["name"], "transform": transform,
                      "inputs": inputs}
    data["ports"] = ports
    comments: Comments = {("license",): LICENSE_TODO}
    for i, port in enumerate(ports):
        if port["type"] == "vector":
            comments[("ports", i, "unit")] = UNIT_TODO
    return data, comments


def explicit_keys(name: str | None, env_id: str | None, rate_hz: float | None) -> tuple[str, ...]:
    """The manifest keys an export command set explicitly: they win over an existing agent.toml."""
    return tuple(key for key, given in (("name", name), ("environment", env_id), ("rate", rate_hz)) if given)


def check_target(folder: Path, force: bool, policy_file: str = "policy.onnx", *, env_id: str | None = None,
                 level: str | None = None) -> None:
    """Refuses early (before any model is loaded) what `write_folder` would refuse at the end."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ExportError(f"{folder} exists and is not a folder")
    if level == "low" and env_id is None and not (folder / MANIFEST_FILE).is_file():
        raise ExportError("give --env ENV_ID: the Gymnasium environment the model acts in goes into the manifest "
                          "([environment]); a model file does not record it")
    if (folder / policy_file).exists() and not force:
        raise ExportError(f"{folder / policy_file} already exists; export does not overwrite a policy",
                          hint="Pass --force to replace it, or export into another folder.")


def write_folder(folder: Path, data: dict, *, onnx_bytes: bytes, header: list[str], comments: dict,
                 card_sections: dict[str, str], force: bool, explicit: tuple[str, ...] = ()) -> Written:
    """Checks the package in memory (verify), then writes policy.onnx, README.md and agent.toml."""
    folder = Path(folder)
    check_target(folder, force, data["policy"]["file"])
    policy_path = folder / data["policy"]["file"]
    # also with --force: a re-export after more training keeps the author's units and description
    data = merge_author_choices(data, existing_manifest(folder), explicit)
    text, manifest = manifest_text(data, comments, header, f"{folder}/{MANIFEST_FILE}")
    card_path = folder / CARD_FILE
    card_written = force or not card_path.exists()
    facts = card_sections.get("Training", "")
    if card_written:
        card = card_text(manifest, sections=card_sections)
    else:
        card = card_path.read_text(encoding="utf-8", errors="replace")
        if TRAINING_SKELETON in card:  # init's skeleton: fill in the facts, keep the rest as the author left it
            head, _, tail = card.partition(TRAINING_SKELETON)
            rest = tail.split("\n## ", 1)
            card = head + "## Training\n\n" + facts.strip() + "\n" + ("\n## " + rest[1] if len(rest) > 1 else "")
            card_written = True
    files = {MANIFEST_FILE: text.encode(), manifest.policy.file: onnx_bytes, CARD_FILE: card.encode()}
    for name in manifest.files:
        if name not in files and (folder / name).is_file():
            files[name] = (folder / name).read_bytes()
    try:
        verify_files(files, str(folder))
    except AgentpkgError as error:
        raise ExportError(f"the exported package does not pass verify; nothing was written: {error.message}",
                          problems=error.problems, hint=error.hint) from None
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(policy_path, onnx_bytes)
    if card_written:
        write_atomic(card_path, card.encode())
    manifest_path = folder / MANIFEST_FILE
    write_atomic(manifest_path, text.encode())  # last: the folder is whole once its manifest is there
    return Written(manifest, manifest_path, policy_path, card_path, card_written)
