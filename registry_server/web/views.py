"""What each page shows, as plain data for its template: an agent version, and the diff of two.

Built from the registry's stored facts only (rows, the stored manifest, certificates it signed);
the templates do the HTML, escaping every value.
"""
from __future__ import annotations

from pathlib import PurePosixPath

import agentpkg.registry_server.web.queries as queries
from agentpkg.manifests.claims import compare_claims
from agentpkg.manifests.compat import breaking_changes, compatibility_line
from agentpkg.manifests.composite import CompositeManifest
from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.ports import Port
from agentpkg.registry_server.web.render import IMAGE_TYPES, card_html, is_image

CARD_FILE = "README.md"
VERSIONS_SHOWN = 100  # the versions table of an agent page; `?versions=all` lists every one
PORT_FIELDS = ("role", "type", "shape", "dtype", "unit", "frame", "range", "joints", "n")


def port_row(port: Port) -> dict:
    low, high = port.range if port.range is not None else (None, None)
    return {"name": port.name, "role": port.role, "type": port.type, "shape": port.shape, "dtype": port.dtype,
            "unit": port.unit, "frame": port.frame, "low": low, "high": high, "joints": port.joints or [],
            "n": port.n, "description": port.description}


def images(manifest: AgentManifest) -> list[dict]:
    """The package's image files, the training curve and episode GIFs first, each with its alt text."""
    found = []
    for path in manifest.files:
        suffix = PurePosixPath(path).suffix.lower()
        if suffix not in IMAGE_TYPES:
            continue
        kind = "episode" if suffix == ".gif" else "curve" if "curve" in path.lower() else "image"
        what = {"episode": "Episode animation", "curve": "Training curve", "image": "Image"}[kind]
        found.append({"path": path, "kind": kind, "caption": what, "type": IMAGE_TYPES[suffix],
                      "alt": f"{what} of {manifest.name} {manifest.version} ({path})"})
    return sorted(found, key=lambda image: ("curve", "episode", "image").index(image["kind"]))


def file_url(name: str, version: str, path: str) -> str:
    return f"/agents/{name}/{version}/files/{path}"


def _versions(service, session, name: str, wanted: str | None, all_versions: bool) -> tuple[list, object, list]:
    """(every version, the page's own row, the versions its table shows): what both package pages list."""
    versions = queries.versions_of(service, session, name)
    row = queries.shown_version(name, versions, wanted)
    shown = versions if all_versions else versions[:VERSIONS_SHOWN]
    if row not in shown:  # the page's own version is always in its table
        shown = [*shown, row]
    return versions, row, shown


def version_view(service, session, name: str, wanted: str | None, all_versions: bool = False) -> dict:
    versions, row, shown = _versions(service, session, name, wanted, all_versions)
    manifest = queries.manifest_of(session, row.id)
    certificate, pending = queries.certificate_of(session, name, row.version)
    # only files that are the images they claim to be (the files route refuses the others)
    pictures = [image for image in images(manifest) if is_image(
        queries.archive_file(service, row.sha256, image["path"]) or b"", image["type"])]
    image_paths = {image["path"] for image in pictures}
    card = None
    if CARD_FILE in manifest.files:
        text = (queries.archive_file(service, row.sha256, CARD_FILE) or b"").decode("utf-8", errors="replace")
        card = card_html(text, lambda src: file_url(name, row.version, src) if src in image_paths else None)
    claims = {(c["evaluator"], c["metric"]): c for c in compare_claims(manifest, certificate)}
    evaluations = [{"entry": e, "claim": claims.get((e.evaluator, e.metric)) if e.evaluator else None}
                   for e in manifest.evaluation]
    return {
        "name": name, "row": row, "versions": versions, "shown_versions": shown, "manifest": manifest,
        "previous": _previous(versions), "latest_shown": wanted is None,
        "ports": [port_row(p) for p in manifest.ports], "images": pictures, "card": card,
        "evaluations": evaluations, "certificate": certificate, "certificate_pending": pending,
        "any_claim": bool(claims), "signers": queries.signers(session, row.id),
        "install": f"agentpkg install {name}@{row.version}",
        "file_url": lambda path: file_url(name, row.version, path),
    }


def composite_view(service, session, name: str, wanted: str | None, all_versions: bool = False) -> dict:
    """A composite's page: its exposed ports with their types and rates, what it pins, its versions."""
    versions, row, shown = _versions(service, session, name, wanted, all_versions)
    manifest = queries.manifest_of(session, row.id)
    exposed = [{"port": port_row(port), "direction": entry.direction, "inner": entry.inner,
                "rate": "event-driven" if entry.rate_hz is None else f"{entry.rate_hz:g} Hz"}
               for entry, port in zip(manifest.exposes, manifest.ports)]
    return {"name": name, "row": row, "versions": versions, "shown_versions": shown, "manifest": manifest,
            "previous": _previous(versions), "latest_shown": wanted is None, "exposed": exposed,
            "install": f"agentpkg install {name}@{row.version}"}


def _previous(versions: list) -> dict[str, str]:
    """Each version's next lower one (`versions` is highest first): its row's diff link."""
    return {higher.version: lower.version for higher, lower in zip(versions, versions[1:])}


def diff_view(service, session, name: str, old: str, new: str) -> dict:
    versions = queries.versions_of(service, session, name)
    rows = [queries.shown_version(name, versions, wanted) for wanted in (old, new)]
    a, b = (queries.manifest_of(session, row.id) for row in rows)
    ports_a, ports_b = {p.name: p for p in a.ports}, {p.name: p for p in b.ports}
    changed = []
    for port_name in [n for n in ports_a if n in ports_b]:
        before, after = ports_a[port_name].model_dump(), ports_b[port_name].model_dump()
        fields = [(f, before[f], after[f]) for f in PORT_FIELDS if before[f] != after[f]]
        if fields:
            changed.append({"name": port_name, "fields": fields})
    if isinstance(a, CompositeManifest) and isinstance(b, CompositeManifest):
        facts = [("task", a.task, b.task), ("robot", a.robot or "none", b.robot or "none"),
                 ("pins", _pins(a), _pins(b))]
    elif isinstance(a, AgentManifest) and isinstance(b, AgentManifest):
        facts = [("level", a.level, b.level),
                 ("rate", f"{a.rate.hz:g} Hz {a.rate.mode}", f"{b.rate.hz:g} Hz {b.rate.mode}"),
                 ("rate tolerance", f"{a.rate.tolerance:g}", f"{b.rate.tolerance:g}"),
                 ("embodiment", _embodiment(a), _embodiment(b)), ("environment", _environment(a), _environment(b))]
    else:
        facts = [("kind", a.kind, b.kind)]
    breaking = breaking_changes(a, b)
    return {
        "name": name, "old": rows[0], "new": rows[1],
        "added": [port_row(ports_b[n]) for n in ports_b if n not in ports_a],
        "removed": [port_row(ports_a[n]) for n in ports_a if n not in ports_b],
        "changed": changed, "facts": facts, "breaking": breaking,
        "verdict": verdict(a.version, b.version, breaking),
    }


def verdict(old: str, new: str, breaking: list[str]) -> dict:
    """The semver rule the registry applied to these two versions (`RegistryService._check_semver`)."""
    same_line = compatibility_line(old) == compatibility_line(new)
    line = ".".join(str(n) for n in compatibility_line(new)) + ".x"
    if not breaking:
        return {"kind": "compatible", "text": f"compatible: no interface change breaks a stack wired for {old}"}
    if not same_line:
        return {"kind": "major", "text": f"breaking, allowed: {new} starts a new compatibility line ({line}), "
                                         "so the registry accepted the breaking changes below"}
    return {"kind": "refused", "text": f"breaking on the same compatibility line ({line}): the registry refuses "
                                       "such a version at publish; these two were not neighbours then "
                                       "(one was yanked, or a version between them was)"}


def _pins(manifest: CompositeManifest) -> str:
    return ", ".join(f"{d.node}: {d.name} {d.version}" for d in manifest.dependencies) or "none"


def _embodiment(manifest: AgentManifest) -> str:
    e = manifest.embodiment
    return "none" if e is None else f"{e.robot} ({e.dof} DOF: {', '.join(e.joints)})"


def _environment(manifest: AgentManifest) -> str:
    return "none" if manifest.environment is None else manifest.environment.id
