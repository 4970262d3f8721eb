"""Behaviour certificates from the client's side: fetch, check, pin the registry's key, compare with claims.

A certificate is what a registry measured when it re-ran a version's claimed evaluations itself
(`registry_server.certify`), signed with the registry's ed25519 key. The client trusts none of it
until it has checked it:

- the answer parses strictly (`manifests.api_schema.Certificate`: every field, bounded, no coercion);
- its signature verifies over `canonical_payload("certificate", fields)` with the registry key this
  client pinned: on first use (TOFU) the key from `GET /registry-key` is written to
  `$AGENTPKG_HOME/registry-keys.toml` (0600), or the user wrote it there first ("configured");
  a registry that later presents another key is refused until the pin is removed or replaced;
- it is for this name, version and archive sha256, and was signed by that key's id.

`compare_claims` sets the manifest's claims (entries with an `evaluator`) against the certified
figures, with a tolerance for sampling noise (`tolerance`); `certificate_problems` is what
`runtime check --require-certified` and a stack's `[requirements]` refuse.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from agentpkg.client.file_modes import TRUST_ANCHOR, check_mode
from agentpkg.manifests.claims import compare_claims
from agentpkg.manifests.errors import AgentpkgError, ConfigError, IntegrityError, NotFound
from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.signatures import CERTIFICATE_KIND, canonical_payload, check_public_key, key_id, verify
from agentpkg.manifests.toml_safe import load_toml_file

PINS_FILE = "registry-keys.toml"
MAX_PINS = 1000


@dataclass
class CertificateView:
    """A checked certificate (or why there is none that can be used) and the claims set against it."""

    status: str  # verified | missing | invalid
    fields: dict | None = None
    problems: list[str] = field(default_factory=list)
    claims: list[dict] = field(default_factory=list)
    key_id: str | None = None

    def to_dict(self) -> dict:
        return {"status": self.status, "certificate": self.fields, "problems": self.problems, "claims": self.claims,
                "registry_key_id": self.key_id}


# ---- the pinned registry key -----------------------------------------------------------------

def pins_file(settings) -> Path:
    return settings.home / PINS_FILE


def read_pins(path: Path) -> dict[str, str]:
    if not path.is_file():
        return {}
    check_mode(path, "the registry key pins", TRUST_ANCHOR,
               "and check the keys in it: whoever could write it chose which registry keys are believed")
    data, _ = load_toml_file(path, "registry key pins", ConfigError)
    pins = data.get("registries", {})
    problems = [f"unknown key '{k}' (only [registries])" for k in data if k != "registries"]
    if not isinstance(pins, dict) or len(pins) > MAX_PINS:
        problems.append(f"[registries] must be a table of at most {MAX_PINS} `\"URL_OR_DIR\" = \"ed25519:...\"`")
        pins = {}
    for where, key in pins.items():
        try:
            check_public_key(key, f"registry key of {where[:200]}")
        except ValueError as error:
            problems.append(str(error))
    if problems:
        raise ConfigError(f"{path}: invalid registry key pins:", problems=problems,
                          hint="Fix or delete the file: agentpkg pins a registry's key again on its next use.")
    return pins


def pinned_key(registry, notify=None) -> str:
    """The registry's certificate key as this client pinned it; pinned now (first use) if it was not yet."""
    path = pins_file(registry.settings)
    pins = read_pins(path)
    where = registry.location
    if where in pins:
        return pins[where]
    backend = _backend(registry, "checking a certificate")
    served = backend.registry_key()  # checked by the backend (`manifests.api_schema.RegistryKeyAnswer`)
    if key_id(served.public_key) != served.key_id:
        raise IntegrityError(f"the registry at {where} serves a key whose id is not {served.key_id}; refused")
    pins[where] = served.public_key
    write_atomic(path, tomli_w.dumps({"registries": pins}).encode(), mode=0o600)
    if notify is not None:
        notify(f"pinned the certificate key of {where} (key {served.key_id}) in {path} on first use")
    return served.public_key


def _backend(registry, what: str):
    if registry.backend is None:
        raise ConfigError(f"{what} needs the registry, and agentpkg is offline (--offline / AGENTPKG_OFFLINE)")
    return registry.backend


# ---- fetching and checking -------------------------------------------------------------------

def certificate_view(registry, manifest: AgentManifest, sha256: str, notify=None) -> CertificateView:
    """The version's certificate, checked against the pinned key and the archive digest, and its claims."""
    name, version = manifest.name, manifest.version
    try:
        answer = _backend(registry, "a certificate").certificate(name, version)  # parsed strictly by the backend
    except NotFound as error:
        return CertificateView("missing", problems=[error.message], claims=compare_claims(manifest, None))
    # exactly what was signed: every field present, nothing coerced (`api_schema.CertificateFields`)
    fields = answer.certificate.model_dump()
    public = pinned_key(registry, notify)
    pinned_id = key_id(public)
    problems = []
    if not verify(public, canonical_payload(CERTIFICATE_KIND, fields), answer.signature):
        problems.append(f"its signature does not verify with the registry key pinned for {registry.location} "
                        f"(key {pinned_id}, in {pins_file(registry.settings)}); it was changed or not signed by "
                        "that registry")
    if answer.certificate.key_id != pinned_id:
        problems.append(f"it names the signing key {answer.certificate.key_id}, not the pinned key {pinned_id} "
                        "(if the registry rotated its key, remove its line from the pins file to pin the new one)")
    found = answer.certificate
    if (found.name, found.version) != (name, version):
        problems.append(f"it is for {found.name} {found.version}, not {name} {version}")
    if found.sha256 != sha256:
        problems.append(f"it is for the archive sha256 {found.sha256[:12]}..., not this one ({sha256[:12]}...)")
    if problems:
        return CertificateView("invalid", fields=fields, problems=problems, key_id=pinned_id,
                               claims=compare_claims(manifest, None))
    return CertificateView("verified", fields=fields, key_id=pinned_id, claims=compare_claims(manifest, fields))


def claim_text(row: dict) -> str:
    """`claimed within_5mm 1.00, certified 0.62 ✗`."""
    certified = "not measured" if row["certified"] is None else f"{row['certified']:.2f}"
    mark = {True: "✓", False: "✗", None: "?"}[row["supported"]]
    return f"claimed {row['metric']} {row['claimed']:.2f}, certified {certified} {mark}"


# ---- what a stack that requires certificates refuses --------------------------------------------

def certificate_problems(registry, agents: dict, certified_min: dict[str, float] | None = None,
                         certified_max: dict[str, float] | None = None) -> list[Problem]:
    """Every reason to refuse the stack's agents (`{node: ResolvedAgent}`): a certificate that is
    missing, failed, badly signed, for another digest, a claim it does not support, or a figure on
    the wrong side of a bar. One line per problem, naming the node and the agent."""
    problems: list[Problem] = []
    bars = [(m, v, ">=") for m, v in (certified_min or {}).items()] + \
           [(m, v, "<=") for m, v in (certified_max or {}).items()]
    measured_anywhere: set[str] = set()
    unread = 0
    for node, agent in agents.items():
        who = Where(node=node, label=f"{node} ({agent.name} {agent.version})")
        try:
            view = certificate_view(registry, agent.manifest, agent.sha256)
        except AgentpkgError as error:
            problems.append(Problem(who, f"its certificate could not be checked: {error.message}"))
            unread += 1
            continue
        fields = view.fields
        if view.status != "verified" or fields is None:  # a verified view has its fields
            what = "no certificate" if view.status == "missing" else "certificate refused"
            problems += [Problem(who, f"{what}: {p}") for p in view.problems]
            unread += 1
            continue
        for run in fields["evaluations"]:
            if run["status"] != "measured":
                problems.append(Problem(who, f"the registry's {run['evaluator']} evaluation failed: {run['reason']}"))
        if fields["status"] != "measured" and fields.get("reason"):
            problems.append(Problem(who, f"the certificate failed: {fields['reason']}"))
        for row in view.claims:
            if row["supported"] is False:
                problems.append(Problem(who, f"{claim_text(row)} (the certificate does not support the claim)"))
        figures = {m: (v, run["evaluator"], run["episodes"]) for run in fields["evaluations"]
                   if run["status"] == "measured" for m, v in run["metrics"].items()}
        measured_anywhere |= set(figures)
        for metric, bar, sense in bars:
            if metric not in figures:
                continue
            value, evaluator, episodes = figures[metric]
            if (value < bar) if sense == ">=" else (value > bar):
                side, key = ("below", "certified_min") if sense == ">=" else ("above", "certified_max")
                problems.append(Problem(who, f"certified {metric} {value:.3g} ({evaluator}, {episodes} episodes) is {side} "
                                f"the stack's [requirements] {key}.{metric} = {bar:g}"))
    for metric, bar, sense in bars:
        # a bar no certificate measures guards nothing (a typo'd node, the wrong agents): said once,
        # unless some certificates could not be read, whose problems are said already
        if metric not in measured_anywhere and unread == 0:
            key = "certified_min" if sense == ">=" else "certified_max"
            problems.append(Problem(Where(field=("requirements", key, metric), label=f"[requirements] {key}.{metric}"),
                                    f"no agent of the stack has a certificate that measures {metric}"))
    return problems
