"""Verifying an upload, the registry's CPU-heavy work, kept off the worker's event loop and GIL.

A publish re-verifies the whole package: it inflates and hashes the archive, parses the manifest,
loads and checks the ONNX graph and runs it on sampled inputs (`manifests.package_io.sandbox`). That is a
second or more of CPU on a busy machine, mostly with the GIL held. Inside a worker of
`agentpkg serve --workers N` it starved the thread that answers uvicorn's health ping, and the
supervisor killed the worker with every request it held. So the server verifies elsewhere:

- `check_upload(path, limit, principal)`: the verification, the one implementation. The embedded
  registry calls it in-process; the server's helpers call it for the API. It returns the
  manifest's text, or raises the `AgentpkgError` a refusal is.
- `Verifiers`: up to N helper processes per worker (`verify_processes`), each a plain interpreter
  started with `-I` and a minimal environment (no database URL, no tokens), one upload at a time.
  A request and its answer are one line of JSON each over the helper's pipes: the temp file's
  path in, the manifest's text or the error's fields out, rebuilt into the same exception type
  (`ERRORS_BY_CODE`); nothing is unpickled. A helper that dies (a crafted file that crashes a
  parser) fails only its own upload, and is replaced on the next one.
- `Admission`: the worker's bound on publishes in progress, `publish_queue` at once (each holds a
  temp file up to the package limit), none waiting more than `publish_wait_s` for a helper. Past
  either, the publish is answered `503 registry_busy` with a `Retry-After` estimated from recent
  verification times, and the client retries (`client.retry`).
"""
from __future__ import annotations

import asyncio
import atexit
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from contextlib import asynccontextmanager
from pathlib import Path
from typing import AsyncIterator

from agentpkg.manifests.composite import COMPOSITE_FILE, parse_any_manifest
from agentpkg.manifests.errors import ERRORS_BY_CODE, AgentpkgError, RegistryBusy, VerificationError
from agentpkg.manifests.manifest import MANIFEST_FILE
from agentpkg.manifests.package_io.archive import package_limits
from agentpkg.manifests.package_io.archive_stream import VerifiableFiles, keep_for_verify, read_stream
from agentpkg.manifests.package_io.helper_pool import HelperPool
from agentpkg.manifests.verify import verify_package
from agentpkg.registry_server.auth import Principal

SOURCE = "upload"
# a liveness bound, not a performance one: a verification needs about a second (the sandbox stops
# a model's run at 20 s); a helper still silent after this is stuck, and is killed
HELPER_DEADLINE_S = 600.0
MAX_ANSWER_BYTES = 16 * 1024 * 1024
_ENV = {"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}


def check_upload(path: Path, limit: int, principal: Principal) -> str:
    """Reads and verifies the archive at `path` (at most `limit` bytes); returns its manifest's text.

    The archive is read once, as a stream: every member checked against the index, only the
    manifest and the policy held in memory (`manifests.package_io.archive_stream`). The token's scope is
    checked on the manifest alone, before the expensive part (running the ONNX model): a token may
    not make the server work for names it cannot publish.
    """
    with open(path, "rb") as handle:
        streamed = read_stream(handle, package_limits(limit), SOURCE, keep=keep_for_verify())
    files = VerifiableFiles(streamed, SOURCE)
    principal.require("publish", _declared_name(files))
    verify_package(files, SOURCE)
    return files[_manifest_file(files)].decode("utf-8", errors="replace")


def _manifest_file(files) -> str:
    return COMPOSITE_FILE if MANIFEST_FILE not in files and COMPOSITE_FILE in files else MANIFEST_FILE


def manifest_of(text: str):
    """The manifest `check_upload` returned (an agent's or a composite's), parsed as verification parsed it."""
    return parse_any_manifest(text, f"{SOURCE}/manifest")


def _declared_name(files) -> str:
    """The agent name the upload's manifest declares, parsing nothing but the manifest."""
    try:
        return manifest_of(files[_manifest_file(files)].decode("utf-8", errors="replace")).name
    except (KeyError, AgentpkgError):
        # a missing or invalid manifest fails `verify_files` at its first step, before any model
        # runs: let it raise the error a full verification gives
        verify_package(files, SOURCE)
        raise AgentpkgError(f"{SOURCE}: the manifest could not be read") from None


# The helpers ------------------------------------------------------------------------------------
class _Helper:
    def __init__(self):
        root = str(Path(__file__).resolve().parent.parent)
        bootstrap = f"import sys; sys.path.insert(0, {root!r}); from {__name__} import _serve; _serve()"
        # stderr is the worker's (the server log): a helper's own failure is written there
        # its own process group: dropping a helper kills the sandbox processes it started too
        self.proc = subprocess.Popen([sys.executable, "-I", "-c", bootstrap], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=_ENV, bufsize=0, cwd="/", close_fds=True,
                                     start_new_session=True)
        self.pending = b""

    def send(self, request: dict) -> None:
        os.write(self.proc.stdin.fileno(), json.dumps(request).encode() + b"\n")

    def receive(self, deadline: float) -> dict:
        """The one-line answer; EOFError if the helper died first, TimeoutError past `deadline`."""
        out = self.proc.stdout.fileno()
        while b"\n" not in self.pending:
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([out], [], [], wait)[0]:
                raise TimeoutError
            chunk = os.read(out, 1 << 16)
            if not chunk or len(self.pending) > MAX_ANSWER_BYTES:
                raise EOFError
            self.pending += chunk
        line, _, self.pending = self.pending.partition(b"\n")
        return json.loads(line)

    def close(self, kill: bool = False) -> None:
        if not kill:
            try:
                self.proc.stdin.close()  # EOF: the helper exits on its own
                self.proc.wait(timeout=5)
                return
            except (OSError, subprocess.TimeoutExpired):
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()  # reaped: no zombie

    def ended(self) -> str:
        """How the helper ended (once it has): its exit status or signal."""
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            return "it stopped answering"
        return f"signal {-code}" if code < 0 else f"exit status {code}"


class Verifiers:
    """Idle helper processes, one caller (thread) at a time each; at most `processes` alive."""

    def __init__(self, processes: int):
        self.processes = processes
        self._pool: HelperPool[_Helper] = HelperPool(_Helper, processes)
        self._lock = threading.Lock()
        self._busy: set[_Helper] = set()  # those an upload has been sent to and not yet answered

    def check(self, path: Path, limit: int, principal: Principal) -> str:
        """`check_upload` in a helper process (blocking; call it from a thread)."""
        request = {"path": str(path), "limit": limit, "token_id": principal.token_id, "scopes": list(principal.scopes)}
        with self._pool.slots:
            for _ in range(2):
                helper = self._pool.take()
                try:
                    helper.send(request)
                except OSError:  # it had died while idle, before this upload reached it: a fresh one, once
                    self._pool.drop(helper)
                    continue
                with self._lock:
                    self._busy.add(helper)
                try:
                    answer = helper.receive(time.monotonic() + HELPER_DEADLINE_S)
                except (OSError, EOFError, ValueError):
                    self._drop(helper)
                    raise VerificationError(
                        f"{SOURCE}: the registry's verifier process ended while checking this package "
                        f"({helper.ended()}); refused",
                        hint="A package that crashes the verifier cannot be published. If `agentpkg verify` "
                             "passes on your machine, tell the registry admin.") from None
                except TimeoutError:
                    self._drop(helper)
                    raise VerificationError(f"{SOURCE}: verification did not finish within {HELPER_DEADLINE_S:g} "
                                            "s; refused", hint="Check the package with `agentpkg verify`.") from None
                with self._lock:
                    self._busy.discard(helper)
                self._pool.give_back(helper)
                return _answer(answer)
        raise VerificationError(f"{SOURCE}: the registry could not start a verifier process; nothing was published",
                                hint="Tell the registry admin (the server log has the details).")

    def busy(self) -> list[int]:
        """The process ids of the helpers checking an upload now."""
        with self._lock:
            return [h.proc.pid for h in self._busy]

    def _drop(self, helper: _Helper) -> None:
        self._pool.drop(helper)
        with self._lock:
            self._busy.discard(helper)

    def pids(self) -> list[int]:
        return self._pool.pids()

    def close(self) -> None:
        self._pool.close()


def _answer(answer: dict) -> str:
    if "manifest" in answer:
        return str(answer["manifest"])
    if "error" in answer:
        error = answer["error"]
        cls = ERRORS_BY_CODE.get(error.get("code"), AgentpkgError)
        raised = cls(str(error.get("message")), hint=error.get("hint"), problems=error.get("problems"))
        if error.get("status") is not None and error.get("status") != cls.status:
            raised.status = int(error["status"])
        raise raised
    raise RuntimeError(f"the verifier process failed: {answer.get('failed', answer)}")


_pools: dict[int, Verifiers] = {}
_pools_lock = threading.Lock()


def verifiers(processes: int) -> Verifiers:
    """This process's helpers for `processes` at a time (shared by every app in the process)."""
    with _pools_lock:
        if processes not in _pools:
            _pools[processes] = Verifiers(processes)
        return _pools[processes]


@atexit.register
def _close_all() -> None:
    for pool in list(_pools.values()):
        pool.close()


def _serve() -> None:
    """The helper's loop: one JSON request per line on stdin, one JSON answer per line on stdout."""
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the server's terminal is the server's
    import agentpkg.manifests.onnx_policy  # noqa: F401  (onnx and onnxruntime, ~1 s: imported before the first upload)

    # the answers' own stream: whatever a library prints goes to stderr, never into the protocol
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    for line in sys.stdin.buffer:
        try:
            request = json.loads(line)
            principal = Principal(token_id=request["token_id"], scopes=tuple(request["scopes"]))
            answer: dict = {"manifest": check_upload(Path(request["path"]), int(request["limit"]), principal)}
        except AgentpkgError as error:
            answer = {"error": {**error.to_dict(), "status": error.status}}
        except Exception as error:  # a bug, not a refusal: the server answers 500 and its log has this
            traceback.print_exc(file=sys.stderr)
            answer = {"failed": f"{type(error).__name__}: {str(error)[:300]}"}
        out.write(json.dumps(answer).encode() + b"\n")
        out.flush()


# Admission --------------------------------------------------------------------------------------
class Admission:
    """A worker's bound on publishes in progress, kept in its event loop (no locks needed).

    `publish()` wraps a whole publish: refused when `queue` are in progress (`refusal()` says so
    before the upload is read). `verifying()`
    wraps the verification: it waits its turn for one of `processes` helpers (first come, first
    served), at most `wait_s`. The refusal is `RegistryBusy` (503) with a `Retry-After` of the
    expected wait: recent verification times times the publishes ahead, per helper.
    """

    def __init__(self, processes: int, queue: int, wait_s: float):
        self.processes, self.queue, self.wait_s = processes, max(queue, processes), wait_s
        self.in_progress = 0
        self._turns: asyncio.Semaphore | None = None
        self._seconds = 1.0  # a moving average of verification times; a guess until the first

    def refusal(self) -> RegistryBusy | None:
        """The refusal a publish arriving now gets (this worker has its limit in progress), or None."""
        if self.in_progress < self.queue:
            return None
        many = "es" if self.in_progress != 1 else ""
        return self._busy(f"this worker has {self.in_progress} publish{many} in progress, its limit (publish_queue)")

    @asynccontextmanager
    async def publish(self) -> AsyncIterator[None]:
        refused = self.refusal()
        if refused is not None:
            raise refused
        self.in_progress += 1
        try:
            yield
        finally:
            self.in_progress -= 1

    @asynccontextmanager
    async def verifying(self) -> AsyncIterator[None]:
        if self._turns is None:
            self._turns = asyncio.Semaphore(self.processes)
        try:
            await asyncio.wait_for(self._turns.acquire(), self.wait_s)
        except TimeoutError:
            raise self._busy(f"this upload waited {self.wait_s:g} s for one of the worker's {self.processes} "
                             "verifier processes (publish_wait_s)") from None
        started = time.monotonic()
        try:
            yield
        finally:
            self._turns.release()
            self._seconds = 0.8 * self._seconds + 0.2 * (time.monotonic() - started)

    def retry_after(self) -> int:
        ahead = max(self.in_progress - self.processes, 0) + 1
        return max(1, min(60, math.ceil(self._seconds * ahead / self.processes)))

    def _busy(self, why: str) -> RegistryBusy:
        seconds = self.retry_after()
        return RegistryBusy(f"the registry is busy verifying other uploads: {why}; nothing was published",
                            hint=f"Publish again in {seconds} s (agentpkg retries on its own); if this persists, "
                                 "ask the registry admin to raise verify_processes or publish_queue.",
                            retry_after=seconds)
