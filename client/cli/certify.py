"""`agentpkg certify NAME@VERSION`: have the registry re-run a version's claimed evaluations and sign what it measured.

Admin only. A served registry queues the job for its worker and answers at once (`--wait S` polls
for the certificate up to S seconds); an embedded registry has no worker running, so the job runs
here, inline, in the same limited worker process a server uses. See docs/certificates.md.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption, decimal_number
from agentpkg.client.cli.output import console, print_certificate, print_json
from agentpkg.manifests.errors import AgentpkgError, ConfigError, InvalidAnswer

if TYPE_CHECKING:
    from agentpkg.manifests.api_schema import CertifyJob

POLL_S = 1.0
MAX_WAIT_S = 24 * 3600.0


@app.command()
def certify(
    ref: str = typer.Argument(..., help="NAME@VERSION (exact)"),
    wait: float = typer.Option(0.0, "--wait", parser=decimal_number(), help="served registry: wait up to this many seconds for the certificate"),
    json_out: bool = typer.Option(False, "--json", help="print the job and the certificate as JSON"),
    registry: RegistryOption = None,
) -> None:
    """Certify a version: the registry runs its claimed evaluations itself (admin)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.registry import open_registry
    from agentpkg.manifests.semver import Requirement

    wanted = Requirement.parse(ref)
    if wanted.exact is None:
        raise AgentpkgError(f"certify takes NAME@VERSION with an exact version, not '{ref}'",
                            hint="e.g. agentpkg certify low_reach_ur5e@1.0.0")
    if not 0 <= wait <= MAX_WAIT_S:
        raise AgentpkgError(f"--wait must be 0 to {MAX_WAIT_S:g} seconds, not {wait:g}")
    name, version = wanted.name, wanted.exact
    with open_registry(registry=registry) as opened:
        if opened.backend is None:
            raise ConfigError("certify needs the registry, and agentpkg is offline (--offline / AGENTPKG_OFFLINE)")
        job = opened.backend.certify(name, version)  # checked by the backend (`manifests.api_schema.CertifyJob`)
        if (job.name, job.version) != (name, version):
            raise InvalidAnswer(f"the registry at {opened.location} answered the certification of {name} {version} "
                                f"with a job for {job.name} {job.version}; refused")
        view = None
        if job.state == "done" or wait > 0:
            view = _wait_for(opened, name, version, job, wait)
        where = opened.location
    if json_out:
        print_json({"job": job.model_dump(), "registry": where, **({"certificate": view.to_dict()} if view else {})})
        return
    if view is None:
        console.print(f"queued certification job {job.id} of {name} {version} on {where}; "
                      f"`agentpkg info {name}@{version}` shows the certificate when it is done", markup=False,
                      soft_wrap=True)
        return
    console.print(f"{name} {version} (registry: {where})", markup=False, soft_wrap=True)
    print_certificate(view)


def _wait_for(opened, name: str, version: str, job: CertifyJob, wait: float):
    """The checked certificate the job produced; polls a served registry for up to `wait` seconds."""
    from agentpkg.client.certificates import certificate_view
    from agentpkg.manifests.manifest import parse_manifest

    detail = opened.backend.version(name, version)
    if (detail.name, detail.version, detail.sha256) != (name, version, job.sha256):
        raise InvalidAnswer(f"the registry at {opened.location} describes {name} {version} differently in two "
                            "answers; refused")
    manifest = parse_manifest(detail.manifest, f"{name}@{version}")
    deadline = time.monotonic() + wait
    while True:
        view = certificate_view(opened, manifest, job.sha256, notify=opened.notify)
        if view.status != "missing" and (view.fields or {}).get("job", 0) >= job.id:
            return view  # the certificate of this job (or of a later one)
        if time.monotonic() >= deadline:
            raise AgentpkgError(f"no new certificate of {name} {version} after {wait:g} s; job {job.id} is still "
                                "queued or running", hint=f"`agentpkg info {name}@{version}` shows it once it is done.")
        time.sleep(POLL_S)
