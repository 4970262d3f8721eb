"""A busy registry: uploads are verified in helper processes, saturation is a 503 the client retries.

A real uvicorn server in this process (`ThreadedServer`), real helper processes, real sockets.
Saturation is made deterministic, never by timing: an upload held half-sent on a raw socket keeps
its publish in progress (the worker's `publish_queue` of 1 is then full), a verification that is
running keeps the worker's one verifier busy (`publish_wait_s` then runs out for the next). The
test waits for those states (the admission counters, the busy helpers), not for a time. Each
waiting loop is bounded only by pytest's own timeout: a hang fails, a slow machine does not.
"""
from __future__ import annotations

import asyncio
import os
import signal
import socket
import threading
import time
from urllib.parse import urlsplit

import httpx
import pytest

from agentpkg.client.remote import RemoteBackend
from agentpkg.client.retry import RetryPolicy
from agentpkg.manifests.errors import RegistryBusy
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.verification import Admission
from tests.factory import manifest_dict, write_agent
from tests.registry_fixtures import _make_env
from tests.test_hostile_onnx import cpu_bomb

API = "/api/v1"


def archive(env, name: str = "reach_test", version: str = "1.0.0", **overrides) -> bytes:
    folder = env.agent(name, version, **overrides)
    return pack_files({p.name: p.read_bytes() for p in sorted(folder.iterdir())})


def until(condition, pause: float = 0.02) -> None:
    """Waits for a state of the server (bounded by pytest's timeout, not by a clock of its own)."""
    while not condition():
        time.sleep(pause)


@pytest.fixture
def served(tmp_path, monkeypatch):
    """A served registry whose worker takes one publish at a time, with one verifier process."""
    env, server = _make_env("http", tmp_path, monkeypatch, publish_queue=1, verify_processes=1, publish_wait_s=0.5)
    env.server = server
    env.app = server.server.config.app
    yield env
    server.__exit__(None, None, None)
    env.service.close()


class HalfSent:
    """A publish whose upload stops half way on a raw socket: it stays in progress until closed."""

    def __init__(self, env):
        parts = urlsplit(env.url)
        self.sock = socket.create_connection((parts.hostname, parts.port))
        self.sock.sendall((f"POST {API}/agents HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {env.admin_token}\r\n"
                           "Content-Type: application/octet-stream\r\nContent-Length: 5000\r\n\r\n").encode()
                          + b"x" * 100)
        until(lambda: env.app.state.admission.in_progress == 1)

    def close(self) -> None:
        self.sock.close()


def test_a_publish_is_verified_in_a_helper_process_not_in_the_server(served):
    answer = httpx.post(served.url + API + "/agents", content=archive(served),
                        headers={"Authorization": f"Bearer {served.admin_token}"})
    assert answer.status_code == 201, answer.text
    helpers = served.app.state.verifiers.pids()
    assert helpers and os.getpid() not in helpers
    assert served.app.state.admission.in_progress == 0


def test_a_publish_past_the_workers_limit_is_a_503_with_retry_after_and_publishes_nothing(served):
    held = HalfSent(served)
    try:
        answer = httpx.post(served.url + API + "/agents", content=archive(served),
                            headers={"Authorization": f"Bearer {served.admin_token}"})
    finally:
        held.close()
    assert answer.status_code == 503, answer.text
    assert answer.headers["content-type"].startswith("application/json")
    assert int(answer.headers["retry-after"]) >= 1
    error = answer.json()["error"]
    assert error["code"] == "registry_busy"
    assert error["message"] == ("the registry is busy verifying other uploads: this worker has 1 publish in progress, "
                                "its limit (publish_queue); nothing was published")
    assert "agentpkg retries on its own" in error["hint"]
    assert httpx.get(served.url + API + "/agents/reach_test").status_code == 404


def test_the_client_retries_a_busy_publish_says_so_and_publishes_once_the_registry_has_room(served):
    held = HalfSent(served)
    lines: list[str] = []
    done: dict = {}
    # patient: how many tries it takes depends on how soon the server notices the hang-up, not the outcome
    client = RemoteBackend(served.url, served.admin_token, retry=RetryPolicy(attempts=20, total_s=600),
                           notice=lines.append)
    data = archive(served)
    publishing = threading.Thread(target=lambda: done.update(result=client.publish(data)))
    publishing.start()
    until(lambda: lines)  # refused once, and told so
    held.close()  # room again: the next try gets in
    publishing.join()
    client.close()
    assert done["result"].created is True and done["result"].name == "reach_test"
    assert lines[0].startswith("registry busy (503), retrying in ")
    assert lines[0].endswith(" s (attempt 2 of 20)")


def test_a_client_out_of_tries_raises_the_busy_registrys_error(served):
    held = HalfSent(served)
    client = RemoteBackend(served.url, served.admin_token, retry=RetryPolicy(attempts=2), notice=lambda _line: None)
    try:
        with pytest.raises(RegistryBusy) as caught:
            client.publish(archive(served))
    finally:
        held.close()
        client.close()
    assert caught.value.code == "registry_busy" and caught.value.retry_after >= 1
    assert "publish_queue" in str(caught.value)


def test_reads_are_not_held_up_by_a_publish_in_progress(served):
    held = HalfSent(served)
    try:
        assert httpx.get(served.url + API + "/health").json()["status"] == "ok"
        assert httpx.get(served.url + API + "/agents").status_code == 200
    finally:
        held.close()


def test_a_verifier_that_dies_refuses_only_its_own_upload_and_is_replaced(served, tmp_path):
    # minutes of allowed work (until the sandbox stops it): the verifier is busy with it when killed
    folder = write_agent(tmp_path / "bomb", manifest_dict(name="slow_agent"), cpu_bomb())
    slow = pack_files({p.name: p.read_bytes() for p in sorted(folder.iterdir())})
    answers: dict = {}
    headers = {"Authorization": f"Bearer {served.admin_token}"}
    verifiers = served.app.state.verifiers
    publishing = threading.Thread(target=lambda: answers.update(slow=httpx.post(
        served.url + API + "/agents", content=slow, headers=headers, timeout=120)))
    publishing.start()
    until(lambda: verifiers.busy())
    victim = verifiers.busy()[0]
    os.kill(victim, signal.SIGKILL)
    publishing.join()
    answer = answers["slow"]
    assert answer.status_code == 422, answer.text
    assert answer.json()["error"]["message"] == ("upload: the registry's verifier process ended while checking this "
                                                 "package (signal 9); refused")
    fine = httpx.post(served.url + API + "/agents", content=archive(served), headers=headers)
    assert fine.status_code == 201, fine.text
    assert victim not in verifiers.pids()


def test_a_verifier_killed_while_idle_is_replaced_without_refusing_the_next_upload(served):
    headers = {"Authorization": f"Bearer {served.admin_token}"}
    first = httpx.post(served.url + API + "/agents", content=archive(served, version="1.0.0"), headers=headers)
    assert first.status_code == 201, first.text
    (idle,) = served.app.state.verifiers.pids()
    os.kill(idle, signal.SIGKILL)
    until(lambda: _gone(idle))
    second = httpx.post(served.url + API + "/agents", content=archive(served, version="1.0.1"), headers=headers)
    assert second.status_code == 201, second.text
    assert idle not in served.app.state.verifiers.pids()


def _gone(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state == "Z"


def test_a_verification_that_waits_past_publish_wait_s_for_a_verifier_is_refused_busy():
    async def scenario() -> RegistryBusy:
        admission = Admission(processes=1, queue=4, wait_s=0.2)
        async with admission.publish(), admission.verifying():  # the one verifier is taken
            async with admission.publish():
                with pytest.raises(RegistryBusy) as caught:
                    async with admission.verifying():
                        pass
        return caught.value

    error = asyncio.run(scenario())
    assert error.message == ("the registry is busy verifying other uploads: this upload waited 0.2 s for one of "
                             "the worker's 1 verifier processes (publish_wait_s); nothing was published")
    assert error.retry_after >= 1 and error.status == 503


def test_retry_waits_grow_honour_retry_after_and_stop_at_the_budget():
    import random

    policy = RetryPolicy(attempts=5, total_s=30.0, base_s=0.5, cap_s=8.0)
    rng = random.Random(1)
    waits = [policy.wait(n, 0.0, None, rng) for n in range(1, 5)]
    assert all(0.5 * 2 ** i <= w <= 0.75 * 2 ** i for i, w in enumerate(waits)), waits
    assert policy.wait(5, 0.0, None, rng) is None  # the fifth try was the last
    assert 10.0 <= policy.wait(1, 0.0, 10.0, rng) <= 15.0  # at least what Retry-After asked
    assert policy.wait(1, 29.6, None, rng) is None  # its least wait, 0.5 s, would end past the 30 s budget
    assert policy.wait(1, 0.0, 1e9, rng) is None  # a Retry-After past the budget: no retry
