"""`verify`: every check a package must pass, on its files in memory, listing every problem.

The client runs it before packing and publishing; the registry runs it again on every upload
(never trust the client). Both call `verify_files`. The policy is untrusted: its graph is checked
against an operator allow-list and size bounds before anything runs, and its sampled run happens
in a sandboxed child process with limits on time and memory (`manifests/package_io/sandbox.py`), so a
hostile model is refused with a problem line instead of hanging or exhausting the verifier.

An installed package whose verification is on record (`client.package.load_installed`: the same
manifest and policy, verified under the same `VERIFY_RULES`) passes `graph_warnings`: every check
runs again except the graph's, which is the one that imports `onnx` and starts the sandbox.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from agentpkg.manifests.errors import AgentpkgError, ManifestError, VerificationError
from agentpkg.manifests.manifest import MANIFEST_FILE, AgentManifest, parse_manifest
from agentpkg.manifests.package_io.archive import NameSpace, check_file_kind
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.rules import VERIFY_RULES  # noqa: F401 (read from here too)


def verify_package(files: Mapping[str, bytes], source: str):
    """`verify_files` for an agent; for a composite (its `composite.toml` at the root, no `agent.toml`),
    `manifests.composite_verify.verify_composite`. What publish and the registry's upload check call."""
    from agentpkg.manifests.composite import COMPOSITE_FILE
    from agentpkg.manifests.composite_verify import verify_composite

    if MANIFEST_FILE not in files and COMPOSITE_FILE in files:
        return verify_composite(files, source)
    return verify_files(files, source)


@dataclass
class VerifiedPackage:
    manifest: AgentManifest
    files: Mapping[str, bytes]
    warnings: list[str] = field(default_factory=list)  # legal but suspicious (actions outside the range)


def verify_files(files: Mapping[str, bytes], source: str, *, graph_warnings: list[str] | None = None
                 ) -> VerifiedPackage:
    """Checks a package's files; raises VerificationError listing every problem found.

    `graph_warnings`: the policy's graph passed verification already (on record, with these
    warnings), so it is not inspected again; everything else is checked as always.
    """
    if MANIFEST_FILE not in files:
        raise VerificationError(f"{source}: no {MANIFEST_FILE}", hint="Every agent package starts with its manifest.")
    try:
        manifest = parse_manifest(files[MANIFEST_FILE].decode("utf-8", errors="replace"), f"{source}/{MANIFEST_FILE}")
    except ManifestError as error:
        raise VerificationError(error.message, problems=error.problems, hint=error.hint) from None
    problems: list[Problem] = []
    names = NameSpace(source)
    for name in manifest.packed_files():
        where = Where(file=name, field=("files",), label=source)
        try:
            names.add(name)
        except AgentpkgError as error:
            problems.append(Problem(Where(file=name, field=("files",)), error.message))
        if name not in files:
            problems.append(Problem(where, f"'{name}' is declared in {MANIFEST_FILE} but missing"))
        else:
            try:
                check_file_kind(name, source)
            except AgentpkgError as error:
                problems.append(Problem(Where(file=name), f"{error.message}.", error.hint))
    extra = sorted(set(files) - set(manifest.packed_files()))
    for name in extra:
        problems.append(Problem(Where(file=name, field=("files",), label=source),
                                f"'{name}' is not declared in {MANIFEST_FILE} (add it to `files`)"))
    warnings: list[str] = []
    if manifest.policy.file in files and graph_warnings is not None:
        warnings = list(graph_warnings)
    elif manifest.policy.file in files:
        # onnx (with ml_dtypes) and onnxruntime take ~1 s to import: loaded when a graph is checked,
        # not by every module that imports this one (the CLI's start-up)
        from agentpkg.manifests.onnx_policy import inspect_onnx_graph

        report = inspect_onnx_graph(manifest, files[manifest.policy.file], source)
        problems += report.problems
        warnings = list(report.warnings)  # each its line (a Problem is a str)
    if problems:
        raise VerificationError(
            f"{source}: {manifest.name} {manifest.version} failed verification ({len(problems)} problem"
            f"{'s' if len(problems) != 1 else ''}):",
            problems=problems,
        )
    return VerifiedPackage(manifest=manifest, files=files, warnings=warnings)
