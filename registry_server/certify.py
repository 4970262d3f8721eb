"""Behaviour certificates: the registry re-runs a package's claimed evaluations itself and signs what it measured.

A manifest's `[[evaluation]]` entries that name an `evaluator` (`manifests.manifest.EVALUATORS`)
are claims. Publishing a version that makes claims queues a job (a `certify_jobs` row, written in
the publish's own transaction); `POST .../certify` (admin) queues another. A worker drains the
queue one job at a time: the background `CertifyWorker` thread of `agentpkg serve`, or, for an
embedded registry, `agentpkg certify` inline. Jobs are rows, so they survive restarts; a job left
`running` by a worker that died is queued again once it is older than `certify_wall_s` + 60 s.

Per job the stored manifest is parsed by today's rules first (one written by an older agentpkg,
say with a robot named by a path, fails the certificate and nothing of it runs); then the archive
is read from the blob store (digest checked), unpacked into a private temporary folder (0700) and
each claimed evaluator runs in a separate process:
`python -I -B -m agentpkg.runtime.certify_eval FOLDER --evaluator E --episodes N --seed S --json --confine`
(the runtime is a subprocess, never imported here), in its own session, with a minimal environment,
its working folder, HOME and TMPDIR a private empty folder beside the package, its own rlimits
(`certify_cpu_s` CPU seconds, `certify_memory_mb` address space, 64 MiB of output), Landlock
confinement where the kernel has it (read: the package and the installed code; write: its working
folder) and a wall-clock deadline (`certify_wall_s`) after which its process group is killed.
Every way it can end becomes the evaluation's status and reason; a run that overruns or crashes is
a failed certificate, never a hang. The seed is drawn by the registry (`secrets`) and recorded.

A signed certificate is public, so its reasons are the registry's own words: a fixed sentence per
way of failing (`FAILURE_REASONS`, the worker reports a code), naming at most a validated robot
name and the registry's own limits; never the worker's messages, a path or a file's contents.

The certificate's fields are signed with the registry's key (`registry_server.keys`) over
`canonical_payload("certificate", fields)` and stored with the signature (`certificates` rows);
the newest one of a version is served.
"""
from __future__ import annotations

import json
import math
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
from datetime import datetime, timedelta, timezone
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as dist_version
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from sqlalchemy import exc as sa_exc
from sqlalchemy import func, select, update

from agentpkg.manifests import api_schema as api
from agentpkg.manifests.errors import Conflict, ManifestError, NotFound, TooManyRequests
from agentpkg.manifests.evaluators import measured_range
from agentpkg.manifests.identifiers import REFERENCE_MAX, REFERENCE_RE
from agentpkg.manifests.kinds import DEFAULT_KIND
from agentpkg.manifests.manifest import EVALUATORS, AgentManifest, parse_manifest
from agentpkg.manifests.package_io.archive import package_limits, read_archive
from agentpkg.manifests.signatures import CERTIFICATE_KIND, canonical_payload
from agentpkg.registry_server.auth import LOCAL, Principal
from agentpkg.registry_server.db import CertificateRow, CertifyJobRow, VersionRow, utcnow
from agentpkg.registry_server.keys import RegistryKey, load_or_create

MAX_REPORT_BYTES = 1024 * 1024  # of the evaluator's stdout
REASON_CHARS = 500
STALE_GRACE_S = 60.0
# a request over the queue's limits is told to come back after this long: the queue drains one job
# at a time, a reach certification in seconds (docs/certificates.md)
QUEUE_RETRY_AFTER_S = 60
# what the worker reports as `failed` (runtime.certify_eval.FAILURES), in the certificate's words
FAILURE_REASONS = {
    "invalid_manifest": "the package's agent.toml does not pass the manifest checks of this registry's agentpkg",
    "unknown_robot": "the agent's robot '{robot}' is not one this registry certifies on: it evaluates agents on the "
                     "robots agentpkg ships",
    "interface_mismatch": "the agent does not fit the evaluator: its level, ports, joints or actions are not the "
                          "ones the evaluator drives",
    "invalid_policy": "the policy could not be loaded or run",
    "error": "the evaluation failed",
}
STORED_MANIFEST_REASON = ("the manifest stored for this version does not pass this registry's manifest checks (it was "
                          "published by an older agentpkg); nothing of it was evaluated")
_ENV = {"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}


def claimed_evaluators(manifest: AgentManifest) -> list[str]:
    """The evaluators the manifest's entries claim, in order, each once."""
    return list(dict.fromkeys(e.evaluator for e in manifest.evaluation if e.evaluator))


def publish_job(manifest: AgentManifest, sha256: str) -> CertifyJobRow | None:
    """The job a publish queues (in its own transaction), or None when the manifest claims nothing."""
    if not isinstance(manifest, AgentManifest) or not claimed_evaluators(manifest):  # a composite claims nothing
        return None
    return CertifyJobRow(name=manifest.name, version=manifest.version, sha256=sha256, requested_by="publish")


def agentpkg_version() -> str:
    try:
        return dist_version("agentpkg")
    except PackageNotFoundError:
        return "unknown"


def _iso(moment: datetime | None) -> str | None:
    if moment is None:
        return None
    if moment.tzinfo is None:  # SQLite drops the zone; only UTC is stored
        moment = moment.replace(tzinfo=timezone.utc)
    return moment.isoformat(timespec="seconds")


def job_info(row: CertifyJobRow) -> api.CertifyJob:
    return api.CertifyJob.model_validate({
        "id": row.id, "name": row.name, "version": row.version, "sha256": row.sha256, "state": row.state,
        "requested_by": row.requested_by, "queued_at": _iso(row.queued_at), "started_at": _iso(row.started_at),
        "finished_at": _iso(row.finished_at)})


def registry_key(service) -> RegistryKey:
    return load_or_create(service.config.registry_key_file)


# ---- asking and reading ----------------------------------------------------------------------

def request(service, name: str, version: str, principal: Principal = LOCAL) -> api.CertifyJob:
    """Queues a certification of `name` `version` (admin); a job already queued for it is returned instead.

    Bounded: a token may have `certify_queue_per_token` jobs queued, the registry `certify_queue_max`
    in all; past either `TooManyRequests` (429, Retry-After). Asking again for a version that is
    queued is never refused. Two requests at once for one version queue one job (the partial unique
    index `ux_certify_jobs_queued`: the loser answers the winner's job). The counts are read before
    the insert, so requests at the same instant may pass a limit by as many as are in flight.
    """
    principal.require_admin("request certifications")
    with service.sessions() as session:
        row = service._row(session, name, version)
        if row.kind != DEFAULT_KIND:
            raise Conflict(f"{name} {version} is a package of kind '{row.kind}'; certificates measure agents",
                           hint="Certify the agents it uses (`agentpkg tree` lists them).")
        if not claimed_evaluators(parse_manifest(row.manifest_toml, f"{name}@{version}")):
            raise Conflict(f"{name} {version} claims no evaluation the registry can run, so there is nothing to "
                           "certify", hint=f"An [[evaluation]] entry claims one with evaluator = one of "
                                           f"{', '.join(EVALUATORS)} (docs/certificates.md).")
        for _attempt in range(3):  # another request may queue it, and a worker claim it, in between
            queued = _queued_job(session, name, version)
            if queued is not None:
                return job_info(queued)
            _admit(session, service.config, principal)
            queued = CertifyJobRow(name=name, version=version, sha256=row.sha256, requested_by=principal.label)
            session.add(queued)
            try:
                session.commit()
            except sa_exc.IntegrityError:  # a request at the same time queued it first
                session.rollback()
                continue
            return job_info(queued)
        raise Conflict(f"{name} {version}: other requests kept queuing and starting its certification; "
                       "ask again", hint=f"agentpkg info {name}@{version} shows the certificate once it exists.")


def _queued_job(session, name: str, version: str) -> CertifyJobRow | None:
    return session.scalar(select(CertifyJobRow).where(
        CertifyJobRow.name == name, CertifyJobRow.version == version, CertifyJobRow.state == "queued"))


def _admit(session, config, principal: Principal) -> None:
    """Raises `TooManyRequests` when the principal, or the whole queue, is at its limit of queued jobs."""
    queued = select(func.count()).select_from(CertifyJobRow).where(CertifyJobRow.state == "queued")
    mine = session.scalar(queued.where(CertifyJobRow.requested_by == principal.label))
    if mine >= config.certify_queue_per_token:
        raise TooManyRequests(
            f"{principal.label} has {mine} certification job{'s' if mine != 1 else ''} queued, the most one token "
            f"may have (certify_queue_per_token = {config.certify_queue_per_token}); nothing was queued",
            hint=f"Ask again once they have run (the registry runs one job at a time; try in "
                 f"{QUEUE_RETRY_AFTER_S} s), or ask the registry admin to raise certify_queue_per_token.",
            retry_after=QUEUE_RETRY_AFTER_S)
    everyone = session.scalar(queued)
    if everyone >= config.certify_queue_max:
        raise TooManyRequests(
            f"the registry's certification queue is full ({everyone:,} job{'s' if everyone != 1 else ''} queued, "
            f"certify_queue_max = {config.certify_queue_max}); nothing was queued",
            hint=f"Ask again in {QUEUE_RETRY_AFTER_S} s (the registry runs one job at a time), or ask the registry "
                 "admin to raise certify_queue_max.", retry_after=QUEUE_RETRY_AFTER_S)


def certificate(service, name: str, version: str) -> api.Certificate:
    """The newest certificate of a version: `{"certificate": fields, "signature": ...}`; NotFound if none."""
    with service.sessions() as session:
        service._row(session, name, version)  # an unknown agent or version says so, with did-you-mean
        row = session.scalar(select(CertificateRow).where(CertificateRow.name == name, CertificateRow.version == version)
                             .order_by(CertificateRow.id.desc()).limit(1))
        pending = session.scalar(select(CertifyJobRow.id).where(
            CertifyJobRow.name == name, CertifyJobRow.version == version, CertifyJobRow.state != "done").limit(1))
    if row is None:
        state = "a certification is queued; try again later" if pending else \
            "none was requested (publishing queues one for versions that claim an evaluation)"
        raise NotFound(f"{name} {version} has no certificate yet: {state}",
                       hint=f"An admin can ask for one: agentpkg certify {name}@{version}")
    return api.Certificate(certificate=json.loads(row.body), signature=row.signature)


# ---- running jobs ----------------------------------------------------------------------------

def run_pending(service, limit: int | None = None) -> int:
    """Runs queued jobs, oldest first, one at a time, until none is left (or `limit`); returns how many ran."""
    requeue_stale(service)
    done = 0
    while limit is None or done < limit:
        job = _claim(service)
        if job is None:
            break
        _run(service, job)
        done += 1
    return done


def run_job(service, job_id: int) -> api.CertifyJob:
    """Runs one queued job now (the embedded registry's `agentpkg certify`); returns it when done."""
    job = _claim(service, job_id)
    if job is not None:
        _run(service, job)
    with service.sessions() as session:
        return job_info(session.get(CertifyJobRow, job_id))


def requeue_stale(service) -> int:
    """Queues again the jobs left `running` by a worker that died (older than the wall limit + grace)."""
    cutoff = utcnow() - timedelta(seconds=service.config.certify_wall_s + STALE_GRACE_S)
    with service.sessions() as session:
        stale = [r for r in session.scalars(select(CertifyJobRow).where(CertifyJobRow.state == "running"))
                 if r.started_at is None or _aware(r.started_at) < cutoff]
        for row in stale:
            if _queued_job(session, row.name, row.version) is not None:
                # asked for again meanwhile: that job runs instead (one queued job per version)
                row.state, row.finished_at = "done", utcnow()
            else:
                row.state, row.started_at = "queued", None
        session.commit()
        return len(stale)


def _aware(moment: datetime) -> datetime:
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=timezone.utc)


def _claim(service, job_id: int | None = None) -> CertifyJobRow | None:
    """Marks the oldest queued job (or `job_id`) running; the conditional UPDATE makes one worker win."""
    with service.sessions() as session:
        query = select(CertifyJobRow.id).where(CertifyJobRow.state == "queued")
        if job_id is not None:
            query = query.where(CertifyJobRow.id == job_id)
        for candidate in list(session.scalars(query.order_by(CertifyJobRow.id).limit(8))):
            claimed = session.execute(update(CertifyJobRow).where(
                CertifyJobRow.id == candidate, CertifyJobRow.state == "queued").values(
                state="running", started_at=utcnow()))
            session.commit()
            if claimed.rowcount == 1:
                return session.get(CertifyJobRow, candidate)
    return None


def _run(service, job: CertifyJobRow) -> None:
    fields = measure(service, job)
    key = registry_key(service)
    fields["key_id"] = key.key_id
    signature = key.sign(canonical_payload(CERTIFICATE_KIND, fields))
    with service.sessions() as session:  # the certificate and the job's end: one transaction
        session.add(CertificateRow(name=job.name, version=job.version, sha256=job.sha256, status=fields["status"],
                                   body=json.dumps(fields, sort_keys=True), signature=signature, key_id=key.key_id))
        row = session.get(CertifyJobRow, job.id)
        row.state, row.finished_at = "done", utcnow()
        session.commit()


def measure(service, job: CertifyJobRow) -> dict:
    """The certificate's fields for `job` (unsigned): every claimed evaluation, measured or failed."""
    config = service.config
    seed = secrets.randbelow(2**32)
    with service.sessions() as session:
        row = session.scalar(select(VersionRow).where(VersionRow.name == job.name, VersionRow.version == job.version))
    evaluations, reason = [], None
    manifest = None
    if row is None or row.sha256 != job.sha256:
        reason = "the version is no longer in the registry with the digest this job was for"
    else:
        try:  # today's rules: a row written before them (a robot named by a path) must not steer the worker
            manifest = parse_manifest(row.manifest_toml, f"{job.name}@{job.version}")
        except ManifestError:
            reason = STORED_MANIFEST_REASON
    if manifest is not None:
        with tempfile.TemporaryDirectory(prefix="agentpkg-certify-") as tmp:  # mkdtemp: 0700
            try:
                folder = _unpack(service, job.sha256, Path(tmp) / "agent")
            except Exception:  # a damaged blob fails the certificate; it must not stop the worker
                evaluations = [_failed(e, "the registry could not read the archive it holds for this version")
                               for e in claimed_evaluators(manifest)]
            else:
                work = Path(tmp) / "work"  # the worker's cwd, HOME and TMPDIR: empty, private, nothing of the registry
                work.mkdir(mode=0o700)
                evaluations = [_evaluate(config, folder, work, evaluator, seed)
                               for evaluator in claimed_evaluators(manifest)]
    status = "measured" if evaluations and all(e["status"] == "measured" for e in evaluations) else "failed"
    return {"name": job.name, "version": job.version, "sha256": job.sha256, "job": job.id, "status": status,
            "reason": reason,
            "evaluations": evaluations, "agentpkg_version": agentpkg_version(),
            "issued_at": _iso(datetime.now(timezone.utc))}


def _unpack(service, sha256: str, target: Path) -> Path:
    # the registry's one package limit, as publish read it (a member may be as large as the package)
    contents = read_archive(service.blobs.read_verified(sha256), package_limits(service.config.max_upload_bytes),
                            source=f"blob {sha256[:12]}")
    root = target.resolve()
    for name, data in contents.files.items():
        path = (target / name).resolve()
        if not path.is_relative_to(root):  # read_archive refuses such names already; checked again here
            raise ValueError(f"'{name}' points outside the folder")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return target


def _failed(evaluator: str, reason: str) -> dict:
    return {"evaluator": evaluator, "revision": None, "status": "failed", "reason": _clean(reason)[:REASON_CHARS],
            "robot": None, "episodes": 0, "seed": None, "metrics": {}}


def _clean(text: str) -> str:
    return "".join(c if c.isprintable() else " " for c in text).strip()


def _evaluate(config, folder: Path, work: Path, evaluator: str, seed: int) -> dict:
    """One evaluator in its own limited process, in the private folder `work`; the certificate's entry for it."""
    command = [sys.executable, "-I", "-B", "-m", "agentpkg.runtime.certify_eval", str(folder), "--evaluator", evaluator,
               "--episodes", str(config.certify_episodes), "--seed", str(seed), "--cpu-s", f"{config.certify_cpu_s:g}",
               "--memory-mb", str(config.certify_memory_mb), "--json", "--confine"]
    env = {**_ENV, "HOME": str(work), "TMPDIR": str(work)}
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile(dir=work) as err:
        # stderr (the worker's own messages, for a person debugging by hand) is never read into the certificate
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=out, stderr=err, cwd=work,
                                   env=env, start_new_session=True, close_fds=True)
        try:
            status = process.wait(timeout=config.certify_wall_s)
        except subprocess.TimeoutExpired:
            status = None
        finally:
            _kill_group(process)
        if status is None:
            return _failed(evaluator, f"the evaluation did not finish within {config.certify_wall_s:g} s of wall time "
                                      "(certify_wall_s); it was stopped")
        out.seek(0)
        report = out.read(MAX_REPORT_BYTES + 1)
    if status != 0:
        return _failed(evaluator, _death(status, config, report, evaluator))
    return _read_report(report, evaluator, config.certify_episodes, seed)


def _kill_group(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)  # it and anything it started
    except (ProcessLookupError, PermissionError):
        pass
    process.wait()


def _death(status: int, config, report: bytes, evaluator: str) -> str:
    if status < 0:
        number = -status
        if number == signal.SIGXCPU:
            return f"the evaluation used more than {config.certify_cpu_s:g} s of CPU time (certify_cpu_s); it was stopped"
        if number == signal.SIGXFSZ:
            return "the evaluation wrote more output than allowed; it was stopped"
        name = signal.Signals(number).name if number in signal.Signals._value2member_map_ else str(number)
        return f"the evaluation process died ({name}; SIGKILL is most likely the system running out of memory)"
    if status == 3:
        return f"the evaluation needed more than {config.certify_memory_mb} MB of memory (certify_memory_mb)"
    try:
        failure = _Failure.model_validate(json.loads(report.decode("utf-8")))
    except (ValueError, ValidationError, UnicodeDecodeError, RecursionError):
        return f"the evaluation failed (exit status {status})"
    if failure.evaluator != evaluator or failure.failed not in FAILURE_REASONS or \
            (failure.failed == "unknown_robot" and not REFERENCE_RE.match(failure.robot or "")):
        return f"the evaluation failed (exit status {status})"
    return FAILURE_REASONS[failure.failed].format(robot=failure.robot)


class _Failure(BaseModel):
    """What `runtime.certify_eval --json` prints when it fails: a code, and the robot's name for unknown_robot."""

    model_config = ConfigDict(extra="forbid", strict=True)

    evaluator: str = Field(max_length=64)
    revision: int = Field(ge=1, le=10**6)
    failed: str = Field(max_length=64)
    robot: str | None = Field(default=None, max_length=REFERENCE_MAX, pattern=r"^[a-z0-9][a-z0-9_-]*$")


class _Report(BaseModel):
    """What `runtime.certify_eval` prints; checked like any answer (it measured an untrusted policy)."""

    model_config = ConfigDict(extra="ignore", strict=True, allow_inf_nan=False)

    evaluator: str
    revision: int = Field(ge=1, le=10**6)
    robot: str | None = Field(default=None, max_length=64, pattern=r"^[a-z][a-z0-9_]*$")
    episodes: int = Field(ge=1, le=10**6)
    seed: int | None = Field(default=None, ge=0, lt=2**63)
    metrics: dict[str, float] = Field(max_length=8)

    @field_validator("metrics")
    @classmethod
    def _bounded(cls, metrics: dict[str, float]) -> dict[str, float]:
        for name, value in metrics.items():
            low, high = measured_range(name)
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name} = {value} is outside {low:g}..{high:g}")
        return metrics


def _read_report(raw: bytes, evaluator: str, episodes: int, seed: int) -> dict:
    try:
        if len(raw) > MAX_REPORT_BYTES:
            raise ValueError("over 1 MiB")
        report = _Report.model_validate(json.loads(raw.decode("utf-8")))
        if report.evaluator != evaluator or not set(report.metrics) <= set(EVALUATORS[evaluator]):
            raise ValueError(f"it reports {report.evaluator} with {sorted(report.metrics)}")
    except (ValueError, ValidationError, UnicodeDecodeError, RecursionError):
        return _failed(evaluator, "the evaluator's report could not be read")
    return {"evaluator": evaluator, "revision": report.revision, "status": "measured", "reason": None,
            "robot": report.robot, "episodes": report.episodes, "seed": report.seed,
            "metrics": {k: float(v) for k, v in sorted(report.metrics.items())}}


class CertifyWorker:
    """The background thread of `agentpkg serve`: drains the queue, one job at a time, polling every `poll_s`."""

    def __init__(self, service, poll_s: float = 1.0, log=None):
        self.service = service
        self.poll_s = poll_s
        self.log = log
        self._stop = threading.Event()
        self._wake = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="agentpkg-certify", daemon=True)

    def start(self) -> "CertifyWorker":
        self.thread.start()
        return self

    def wake(self) -> None:
        self._wake.set()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        self.thread.join(timeout)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                run_pending(self.service, limit=1)  # one, then check for stop: shutdown waits for one job at most
                ran_one = self._has_queued()
            except Exception as error:  # a database hiccup must not end the worker; try again next poll
                ran_one = False
                if self.log is not None:
                    self.log(f"certify worker: {type(error).__name__}: {error}")
            if not ran_one:
                self._wake.wait(self.poll_s)
                self._wake.clear()

    def _has_queued(self) -> bool:
        with self.service.sessions() as session:
            return session.scalar(select(CertifyJobRow.id).where(CertifyJobRow.state == "queued").limit(1)) is not None
