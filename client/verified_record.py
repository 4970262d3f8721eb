"""The verification record beside an installed agent, and loading the agent from it.

`client.package.load_installed` verifies an installed agent in full the first time it is loaded and
writes `VERIFIED_RECORD` beside its files: the rules it was verified under (`VERIFY_RULES`), the
archive digest, the sha256 of the manifest and of the policy, verify's warnings and the runner's
plan (`manifests/runner_plan.py`). `on_record` is the start-up path of a later load: it reads the
record, hashes the two files and, when everything matches, gives what `PolicyRunner` needs without
parsing the manifest, so a new process imports neither pydantic and the manifest models nor `onnx`
(`bench/bench_cold_start.py`). Anything that does not match (a changed file, another archive, other
rules, a record it cannot read) gives None, and the caller verifies in full.

The record is the store's own file, but it is read as data from outside: bounded in size, no link
followed, every field checked (`RunnerPlan.from_record`), file names kept inside the agent's folder.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from agentpkg.manifests.errors import AgentpkgError, ManifestError
from agentpkg.manifests.identifiers import SHA256_RE, check_file_path
from agentpkg.manifests.rules import VERIFY_RULES
from agentpkg.manifests.runner_plan import RunnerPlan
from agentpkg.manifests.toml_safe import load_json

VERIFIED_RECORD = ".agentpkg-verified.json"
RECORD_FORMAT = 2
MAX_RECORD_BYTES = 4 * 1024 * 1024  # the plan's port summaries make most of it
MAX_WARNINGS = 1000


def record_facts(sha256: str, digests: dict[str, str]) -> dict:
    """What a record must say for these files: compared whole, key by key, with a record read back."""
    return {"format": RECORD_FORMAT, "rules": VERIFY_RULES, "sha256": sha256, "files": digests}


def read_record(path: Path) -> dict | None:
    """The record at `path` as a dict, or None when there is none, it is a link, too big, too deep or not JSON."""
    try:
        if path.is_symlink() or path.stat().st_size > MAX_RECORD_BYTES:
            return None
        data = load_json(path.read_bytes(), str(path), "verification record", max_bytes=MAX_RECORD_BYTES)
    except (OSError, AgentpkgError):
        return None
    return data if isinstance(data, dict) else None


def record_warnings(record: dict) -> list[str] | None:
    warnings = record.get("warnings")
    if (not isinstance(warnings, list) or len(warnings) > MAX_WARNINGS
            or not all(isinstance(w, str) and len(w) <= 4096 for w in warnings)):
        return None
    return warnings


def plan_holds(data: object) -> bool:
    try:
        RunnerPlan.from_record(data)
    except ManifestError:
        return False
    return True


@dataclass
class OnRecord:
    """An installed agent as its record gives it: the runner's plan, the policy's bytes, verify's warnings."""

    plan: RunnerPlan
    policy: bytes
    manifest: bytes
    warnings: list[str]


def on_record(folder: Path, sha256: str) -> OnRecord | None:
    """The agent installed in `folder` (from archive `sha256`) if its record holds for the files there now."""
    record = read_record(folder / VERIFIED_RECORD)
    files = record.get("files") if record is not None else None
    policy_file = record.get("policy") if record is not None else None
    if (record is None or not isinstance(files, dict) or len(files) != 2 or policy_file not in files
            or record.get("format") != RECORD_FORMAT or record.get("rules") != VERIFY_RULES
            or record.get("sha256") != sha256):
        return None
    warnings = record_warnings(record)
    contents = {name: _read_inside(folder, name) for name in files}
    if warnings is None or any(data is None or not isinstance(files[name], str) or not SHA256_RE.match(files[name])
                               or hashlib.sha256(data).hexdigest() != files[name] for name, data in contents.items()):
        return None
    try:
        plan = RunnerPlan.from_record(record.get("plan"))
    except ManifestError:
        return None
    policy = contents[policy_file]
    manifest = next(data for name, data in contents.items() if name != policy_file)
    return None if policy is None or manifest is None else OnRecord(plan, policy, manifest, warnings)


def _read_inside(folder: Path, name: object) -> bytes | None:
    """The bytes of file `name` in `folder`, or None for a name that could leave it, a link or no file."""
    if not isinstance(name, str):
        return None
    try:
        check_file_path(name, "file name")  # the manifest's own rule for a declared file
    except ValueError:
        return None
    path = folder / name
    try:
        if path.is_symlink() or not path.resolve().is_relative_to(folder.resolve()):
            return None
        return path.read_bytes()
    except OSError:
        return None
