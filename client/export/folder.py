"""Writing an exported agent folder: agent.toml, policy.onnx and README.md, verified before written.

An export into a folder with an agent.toml (one `agentpkg init` made, or an earlier export being
replaced with --force) keeps the author's choices from it
(name, version, description, license, authors, tags, rate, environment, embodiment, files, and per
port the type, unit, frame, description, labels and joints) and fills in the rest; the card's
"Training" skeleton section gets the export facts, and a `# TODO` stays only on a field still
holding the placeholder export writes. The environment is the one `--env` / `--env-entry-point`
names or, without them, the folder's `[environment]` (client/environments.py); the rate is
`--rate`, the folder's, or the environment's render_fps (said so), never a placeholder
(`export_rate`). The whole package is checked with `verify` in memory first, so a refused export
writes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from agentpkg.client.environments import EnvFacts, as_table, describe, env_facts, environment_option
from agentpkg.client.export.base import ExportError
from agentpkg.client.export.scaffold import Comments, card_text, chosen_name, default_author, manifest_text
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.manifests.kinds import DEFAULT_KIND
from agentpkg.manifests.manifest import MANIFEST_FILE, AgentManifest, Environment
from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.manifests.ports import PORT_TYPES
from agentpkg.manifests.toml_safe import load_toml_file
from agentpkg.manifests.verify import verify_files

CARD_FILE = "README.md"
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


def exported_manifest(folder: Path, *, name: str | None, level: str, description: str,
                      environment: Environment | None, rate_hz: float, ports: list[dict], inputs: list[dict],
                      output: str, transform: str) -> tuple[dict, dict]:
    """(manifest data, TODO comments) every export starts from; the exporter adds [training]."""
    check_target(folder, True, env_id=describe(environment) if environment is not None else None, level=level)
    data: dict = {
        "kind": DEFAULT_KIND, "name": chosen_name(folder, name), "version": "0.1.0", "level": level,
        "description": description, "license": "UNLICENSED", "authors": [default_author()], "files": [CARD_FILE],
        "rate": {"hz": rate_hz, "tolerance": 0.05, "mode": "periodic"},
    }
    if environment is not None:
        data["environment"] = as_table(environment)
    data["policy"] = {"file": "policy.onnx", "output": output, "action": ports[-1]["name"], "transform": transform,
                      "inputs": inputs}
    data["ports"] = ports
    comments: Comments = {("license",): LICENSE_TODO}
    for i, port in enumerate(ports):
        if port["type"] == "vector":
            comments[("ports", i, "unit")] = UNIT_TODO
    return data, comments


def export_environment(folder: Path, env: str | None, entry_point: str | None) -> tuple[Environment | None, bool]:
    """(the environment the export acts in, whether the command named it): `--env` / `--env-entry-point`
    (client/environments.py), else the `[environment]` of the folder's agent.toml (an `agentpkg init` folder)."""
    given = environment_option(env, entry_point)
    if given is not None:
        return given, True
    table = (existing_manifest(folder) or {}).get("environment")
    try:
        return (Environment.model_validate(table) if isinstance(table, dict) else None), False
    except ValueError:  # a broken table: the merged manifest's verify names it
        return None, False


def environment_facts(environment: Environment | None, *, quiet: bool) -> tuple[EnvFacts | None, list[str]]:
    """(the env's facts, warnings) where it can be made here: its spaces give exact bounds, its render_fps the
    rate. The env need not be installed where the export runs; `quiet` for one the command did not name."""
    if environment is None:
        return None, []
    try:
        return env_facts(environment), []
    except AgentpkgError as error:
        return None, [] if quiet else [f"could not make {describe(environment)} here, so its spaces were not "
                                       f"checked: {error.message}"]


def export_rate(folder: Path, rate_hz: float | None, facts: EnvFacts | None,
                environment: Environment | None) -> tuple[float, list[str]]:
    """(the control rate in Hz, what to tell the author about it): `--rate`; else the rate of the folder's
    agent.toml (the author's, kept; not the placeholder `agentpkg init` marks with a TODO); else the env's
    metadata["render_fps"], said so; else refused. Never a placeholder: a wrong rate passes every check and
    makes the runtime call the policy at the wrong times. The exporter writes what this returns."""
    if rate_hz is not None:
        return rate_hz, []
    rate = (existing_manifest(folder) or {}).get("rate")
    if isinstance(rate, dict) and isinstance(rate.get("hz"), (int, float)) and not isinstance(rate["hz"], bool) \
            and not _placeholder_rate(folder):
        return float(rate["hz"]), []
    if facts is not None and facts.render_fps is not None:
        return facts.render_fps, [f"the rate is {facts.render_fps:g} Hz, {describe(facts.environment)}'s "
                                  "metadata['render_fps']: check that the policy acts at that rate (--rate sets it)"]
    why = ("no environment was named" if environment is None else
           f"{describe(environment)} could not be made here" if facts is None else
           f"{describe(environment)} gives no metadata['render_fps']")
    raise ExportError(f"the control rate is unknown: {why}, and no --rate was given",
                      hint="Give the rate the policy acts at (steps per second of the environment) with --rate HZ, "
                           "e.g. --rate 50; the runtime calls the agent at this rate.")


def _placeholder_rate(folder: Path) -> bool:
    """Whether the folder's agent.toml still has the rate `agentpkg init` wrote as a placeholder: its `hz`
    line carries init's TODO (the author has not chosen it)."""
    path = folder / MANIFEST_FILE
    text = path.read_text(encoding="utf-8", errors="replace") if path.is_file() else ""
    return any(line.lstrip().startswith("hz") and "# TODO" in line for line in text.splitlines())


def open_todos(comments: Comments, exported: dict, merged: dict) -> Comments:
    """`comments` less each TODO whose field the author has filled: where the kept agent.toml's value differs
    from the placeholder the export writes (license "UNLICENSED", unit "1"), the choice is made."""
    missing = object()

    def at(data: object, path: tuple) -> object:
        for key in path:
            try:
                data = data[key]  # type: ignore[index]
            except (KeyError, IndexError, TypeError):
                return missing
        return data

    return {path: text for path, text in comments.items()
            if not text.startswith("TODO") or at(merged, path) == at(exported, path)}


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
    merged = merge_author_choices(data, existing_manifest(folder), explicit)
    text, manifest = manifest_text(merged, open_todos(comments, data, merged), header, f"{folder}/{MANIFEST_FILE}")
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
