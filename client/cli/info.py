"""`agentpkg info PATH|NAME[@VER]`: a readable summary of an agent (`--json` for machines)."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import print_certificate, print_json, print_manifest_summary

if TYPE_CHECKING:
    from agentpkg.client.certificates import CertificateView
    from agentpkg.manifests.composite import CompositeManifest
    from agentpkg.manifests.manifest import AgentManifest


def _local_info(path: str) -> tuple[AgentManifest, str | None, dict]:
    # imported here: reading a package loads the manifest models, which every other command's
    # start-up (this module is imported for `--help`) would otherwise pay for
    from agentpkg.client.package import load_package
    from agentpkg.manifests.manifest import MANIFEST_FILE, parse_manifest

    package = load_package(path)
    manifest = parse_manifest(package.files[MANIFEST_FILE].decode(), f"{package.source}/{MANIFEST_FILE}")
    return manifest, package.archive_sha256, {}


def _registry_info(ref: str, registry: str | None = None
                   ) -> tuple[AgentManifest | CompositeManifest, str, dict, CertificateView | None]:
    from agentpkg.client.certificates import certificate_view
    from agentpkg.client.registry import open_registry
    from agentpkg.manifests.composite import CompositeManifest

    with open_registry(registry=registry) as opened:
        manifest, digest, extra = opened.info(ref)
        if isinstance(manifest, CompositeManifest):  # a composite: its tree, not certificates
            from agentpkg.client.dependencies import dependency_tree

            return manifest, digest, {**extra, "tree": dependency_tree(opened, f"{manifest.name}@{manifest.version}")}, None
        if not any(entry.evaluator for entry in manifest.evaluation):
            return manifest, digest, extra, None  # it claims nothing a registry could certify
        # what the registry measured itself, checked against its pinned key, beside the claims
        return manifest, digest, extra, certificate_view(opened, manifest, digest, notify=opened.notify)


@app.command()
def info(
    ref: str = typer.Argument(..., help="an agent folder, an .agent archive, or NAME[@VERSION] in the registry"),
    json_out: bool = typer.Option(False, "--json", help="print the manifest as JSON"),
    registry: RegistryOption = None,
    show_tree: bool = typer.Option(False, "--tree", help="for a composite, show only its dependency tree"),
) -> None:
    """Show an agent's ports, rate, embodiment, training facts and evaluation; a composite's exposed ports and
    dependency tree."""
    manifest, digest, extra, certificate = (*_local_info(ref), None) if Path(ref).exists() else \
        _registry_info(ref, registry)
    tree = extra.pop("tree", None)
    from agentpkg.manifests.composite import CompositeManifest

    if isinstance(manifest, CompositeManifest):
        from agentpkg.client.cli.tree import print_tree, tree_dict

        if json_out:
            print_json({"manifest": manifest.model_dump(mode="json", exclude_none=True, by_alias=True),
                        "sha256": digest, **extra, "tree": tree_dict(tree)})
        elif show_tree:
            print_tree(tree)
        else:
            _print_composite(manifest, digest or "", extra, tree)
        return
    if json_out:
        print_json({"manifest": manifest.model_dump(mode="json", exclude_none=True), "sha256": digest, **extra,
                    **({"certificate": certificate.to_dict()} if certificate is not None else {})})
        return
    print_manifest_summary(manifest, digest, extra)
    if certificate is not None:
        print_certificate(certificate)


def _print_composite(manifest, digest: str, extra: dict, tree) -> None:
    from agentpkg.client.cli.output import console, safe_text
    from agentpkg.client.cli.tree import tree_lines

    lines = [f"{manifest.name} {manifest.version}  (stack: a composite)  sha256 {digest[:16]}...",
             f"  {manifest.description}" if manifest.description else "",
             f"  task {manifest.task}; robot {manifest.robot or 'none'}"
             + (f" ({manifest.embodiment.dof} joints: {', '.join(manifest.embodiment.joints)})"
                if manifest.embodiment else "") + f"; license {manifest.license}",
             f"  registry {extra.get('registry', '')}; versions {extra.get('versions', '')}",
             "  exposes:"]
    for entry, port in zip(manifest.exposes, manifest.ports):
        rate = "event-driven" if entry.rate_hz is None else f"{entry.rate_hz:g} Hz"
        arrow = "in " if entry.direction == "in" else "out"
        lines.append(f"    {arrow} {entry.name}: {port.summary()}  ({', '.join(entry.inner)}; {rate})")
    lines.append("  depends on:")
    lines += [f"    {line}" for child in tree.children for line in tree_lines(child)]
    for line in filter(None, lines):
        console.print(safe_text(line, markup=False), markup=False, highlight=False, soft_wrap=True)
