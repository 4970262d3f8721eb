"""The registry's small holes under load and under attack: wildcards, claims, queues, bounds.

- Search text is matched literally: `%`, `_`, `\\` and the escape character itself are text, not
  LIKE wildcards, on SQLite and PostgreSQL, embedded and served (Python's `in` is the oracle).
- A claimed evaluation is in its metric's range (fractions 0 .. 1, times and ratios not negative,
  episodes 1 .. 10^9), refused when the manifest is read, by `verify`, by the client's publish and
  by the server when a client skips its checks; so a claim of -1.0 can never be "supported" (✓).
- Certification requests are bounded per token and in all (`429 too_many_requests` with
  `Retry-After`, turned back into `TooManyRequests` by the client); asking again for a version
  that is queued answers its job, also when many ask at once.
- The embedded registry bounds a search as the served one does (text, limit, robot).

Real parts throughout: the real uvicorn server, SQLite files and a real PostgreSQL
(`tests/registry_fixtures.py`, `tests/postgres.py`), the real client and CLI.
"""
from __future__ import annotations

import re
import threading

import httpx
import pytest
import sqlalchemy as sa
import tomli_w
from sqlalchemy import select, update

from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.manifests.claims import compare_claims
from agentpkg.manifests.errors import AgentpkgError, ConfigError, ManifestError, TooManyRequests, VerificationError
from agentpkg.manifests.manifest import parse_manifest
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server import certify, db
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.db import CertifyJobRow
from agentpkg.registry_server.service import RegistryService
from tests.factory import manifest_dict, write_agent
from tests.hostile import refused
from tests.registry_fixtures import _backend_config, _make_env
from tests.test_migrations import _migrate, database  # noqa: F401 (a fixture)

API = "/api/v1"


def _env(request, tmp_path, monkeypatch, **config):
    env, server = _make_env(request.param, tmp_path, monkeypatch, **_backend_config(request, config))
    request.addfinalizer(env.service.close)
    if server is not None:
        request.addfinalizer(lambda: server.__exit__(None, None, None))
    return env


@pytest.fixture(params=["embedded-sqlite", "http-sqlite", "embedded-postgres", "http-postgres"])
def any_env(request, tmp_path, monkeypatch):
    return _env(request, tmp_path, monkeypatch)


@pytest.fixture(params=["embedded-sqlite", "embedded-postgres"])
def embedded_env(request, tmp_path, monkeypatch):
    return _env(request, tmp_path, monkeypatch)


@pytest.fixture(params=["http-sqlite", "http-postgres"])
def queue_env(request, tmp_path, monkeypatch):
    """A served registry whose certification queue takes 2 jobs per token and 4 in all; no worker runs."""
    return _env(request, tmp_path, monkeypatch, certify_queue_per_token=2, certify_queue_max=4)


# ---- 1. search text is literal --------------------------------------------------------------------

DESCRIBED = {
    "plain": "A tiny agent for tests.",
    "percent": "Reaches 100% of its goals.",
    "snake": "Named in snake_case.",
    "slash": "Reads a/b paths.",
    "backslash": "Escapes like C:\\temp.",
    "literal": "Matches a%b literally.",
}
QUERIES = ["%", "_", "\\", "a%b", "/", "%%", "a_b", "A", "tiny"]


def test_search_text_matches_only_agents_that_literally_contain_it(any_env):
    registry = any_env.open()
    for name, description in DESCRIBED.items():
        registry.publish(any_env.agent(name, "1.0.0", description=description))
    for text in QUERIES:
        literal = {n for n, d in DESCRIBED.items() if text.lower() in n or text.lower() in d.lower()}
        found = {hit["name"] for hit in open_registry().search(text)}
        assert found == literal, f"q={text!r}: found {sorted(found)}, literally containing it {sorted(literal)}"
    if any_env.mode == "http":  # the web page's search form runs the same SQL
        page = httpx.get(any_env.url + "/", params={"q": "%"}).text
        assert set(re.findall(r'href="/agents/([a-z_]+)"', page)) == {"percent", "literal"}


# ---- 2. claimed evaluations are in range ------------------------------------------------------------

CLAIM = {"metric": "within_5mm", "value": 1.0, "episodes": 50, "where": "tests", "evaluator": "reach_pybullet"}
OUT_OF_RANGE = [
    ({"value": -1.0}, r"evaluation\[0\]: within_5mm = -1 is outside its range 0 \.\. 1 \(a fraction\)"),
    ({"metric": "within_10mm", "value": 1.5}, r"within_10mm = 1\.5 is outside its range 0 \.\. 1 \(a fraction\)"),
    ({"metric": "success_rate", "value": 1.5, "evaluator": None},
     r"success_rate = 1\.5 is outside its range 0 \.\. 1 \(a fraction\)"),
    ({"episodes": 0}, r"within_5mm: episodes = 0 is outside 1 \.\. 1,000,000,000 \(a claim is measured on at "
                      r"least one episode\)"),
    ({"episodes": 10**10}, r"within_5mm: episodes = 10,000,000,000 is outside 1 \.\. 1,000,000,000"),
    ({"metric": "median_time_s", "value": -0.5}, r"median_time_s = -0\.5 is outside its range 0 \.\. 1e\+15"),
    ({"metric": "mean_reward", "value": 1e300, "evaluator": None},
     r"mean_reward = 1e\+300 is outside its range -1e\+15 \.\. 1e\+15"),
]


def _claiming(**edit) -> dict:
    entry = {k: v for k, v in {**CLAIM, **edit}.items() if v is not None}
    return manifest_dict(evaluation=[entry])


@pytest.mark.parametrize("edit, message", OUT_OF_RANGE, ids=[str(e) for e, _ in OUT_OF_RANGE])
def test_a_claimed_metric_outside_its_range_is_refused_naming_metric_value_and_range(edit, message):
    refused(lambda: parse_manifest(tomli_w.dumps(_claiming(**edit))), ManifestError, message)


def test_claims_at_the_ends_of_their_ranges_are_accepted():
    for edit in ({"value": 0.0}, {"value": 1.0, "episodes": 1}, {"metric": "median_time_s", "value": 0.0},
                 {"metric": "mean_reward", "value": -5.0, "evaluator": None}):
        parse_manifest(tomli_w.dumps(_claiming(**edit)))


def test_an_out_of_range_claim_is_refused_by_verify_by_publish_and_by_the_server(any_env, tmp_path):
    folder = any_env.agent(evaluation=[{**CLAIM, "value": -1.0}])
    message = r"within_5mm = -1 is outside its range 0 \.\. 1"
    result = any_env.cli("verify", folder)
    assert result.exit_code == 1 and re.search(message, str(result.exception)), result.output
    refused(lambda: any_env.open().publish(folder), AgentpkgError, message)
    # a client that skips its checks gains nothing: the server reads the manifest itself
    data = pack_files({p.name: p.read_bytes() for p in sorted(folder.iterdir())})
    refused(lambda: any_env.service.publish(data), VerificationError, message)
    assert any_env.open().search() == []


def test_a_claim_is_never_shown_supported_unless_a_measured_figure_supports_it():
    manifest = parse_manifest(tomli_w.dumps(_claiming(value=0.5)))
    measured = {"evaluations": [{"evaluator": "reach_pybullet", "status": "measured", "episodes": 50,
                                 "metrics": {"within_5mm": 0.0}}]}
    failed = {"evaluations": [{**measured["evaluations"][0], "status": "failed", "metrics": {}}]}
    assert [row["supported"] for row in compare_claims(manifest, None)] == [None]  # "?"
    assert [row["supported"] for row in compare_claims(manifest, failed)] == [False]
    assert [row["supported"] for row in compare_claims(manifest, measured)] == [False]
    # the one way -1.0 was "supported" by any figure at all: such a manifest no longer reads
    refused(lambda: parse_manifest(tomli_w.dumps(_claiming(value=-1.0))), ManifestError, "outside its range")


# ---- 3. the certification queue is bounded per token and in all ------------------------------------

def _publish_claiming(env, versions: list[str]) -> None:
    registry = env.open()
    for version in versions:
        registry.publish(env.agent("reach_test", version, evaluation=[CLAIM]))
    with env.service.sessions() as session:  # publishing queued one job each: pretend the worker ran them
        session.execute(update(CertifyJobRow).values(state="done"))
        session.commit()


def _ask(env, version: str, token: str) -> httpx.Response:
    return httpx.post(f"{env.url}{API}/agents/reach_test/versions/{version}/certify",
                      headers={"Authorization": f"Bearer {token}"})


def _queued(env) -> list[tuple[str, str]]:
    with env.service.sessions() as session:
        return [(r.version, r.requested_by) for r in session.scalars(
            select(CertifyJobRow).where(CertifyJobRow.state == "queued").order_by(CertifyJobRow.id))]


def _too_many(answer: httpx.Response) -> str:
    assert answer.status_code == 429, answer.text
    assert answer.headers["content-type"].startswith("application/json")
    assert re.fullmatch(r"[1-9][0-9]*", answer.headers["retry-after"])
    error = answer.json()["error"]
    assert error["code"] == "too_many_requests" and "Traceback" not in answer.text
    return error["message"]


def test_a_token_may_queue_only_so_many_certifications_and_asking_again_answers_the_queued_job(queue_env):
    _publish_claiming(queue_env, ["1.0.0", "1.1.0", "1.2.0"])
    first = queue_env.service.create_token(["admin"], "ci")
    one, two = _ask(queue_env, "1.0.0", first.token), _ask(queue_env, "1.1.0", first.token)
    assert (one.status_code, two.status_code) == (202, 202)
    message = _too_many(_ask(queue_env, "1.2.0", first.token))
    assert message == (f"token {first.id} has 2 certification jobs queued, the most one token may have "
                       "(certify_queue_per_token = 2); nothing was queued")
    again = _ask(queue_env, "1.0.0", first.token)  # idempotent, even at the limit
    assert again.status_code == 202 and again.json()["id"] == one.json()["id"]
    # the client turns it back into the same error, with the registry's Retry-After
    queue_env.use_token(first.token)
    with open_registry() as opened:
        error = refused(lambda: opened.backend.certify("reach_test", "1.2.0"), TooManyRequests,
                        r"certify_queue_per_token = 2\); nothing was queued")
    assert error.retry_after == certify.QUEUE_RETRY_AFTER_S
    result = queue_env.cli("certify", "reach_test@1.2.0")
    assert result.exit_code == 1 and "certify_queue_per_token" in str(result.exception)
    # another token has its own share
    other = queue_env.service.create_token(["admin"], "other").token
    assert _ask(queue_env, "1.2.0", other).status_code == 202
    assert _queued(queue_env) == [("1.0.0", f"token {first.id}"), ("1.1.0", f"token {first.id}"),
                                  ("1.2.0", f"token {queue_env.service.authenticate(other).token_id}")]


def test_the_whole_queue_is_bounded_across_tokens(queue_env):
    versions = ["1.0.0", "1.1.0", "1.2.0", "1.3.0", "1.4.0"]
    _publish_claiming(queue_env, versions)
    tokens = [queue_env.service.create_token(["admin"], f"t{i}").token for i in range(3)]
    for token, asked in ((tokens[0], versions[:2]), (tokens[1], versions[2:4])):
        assert [_ask(queue_env, v, token).status_code for v in asked] == [202, 202]
    message = _too_many(_ask(queue_env, "1.4.0", tokens[2]))
    assert message == ("the registry's certification queue is full (4 jobs queued, certify_queue_max = 4); "
                       "nothing was queued")
    assert _ask(queue_env, "1.3.0", tokens[2]).status_code == 202  # queued already: its job, not a refusal
    assert len(_queued(queue_env)) == 4


def test_many_requests_at_once_for_one_version_queue_one_job(queue_env):
    _publish_claiming(queue_env, ["1.0.0"])
    token = queue_env.admin_token
    start = threading.Barrier(12)
    answers: list[httpx.Response] = []

    def ask() -> None:
        start.wait()
        answers.append(_ask(queue_env, "1.0.0", token))

    threads = [threading.Thread(target=ask) for _ in range(12)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(a.status_code for a in answers) == [202] * 12, [a.text for a in answers if a.status_code != 202]
    assert len({a.json()["id"] for a in answers}) == 1
    assert len(_queued(queue_env)) == 1


def test_the_embedded_registry_obeys_the_same_queue_limits(tmp_path):
    folder = tmp_path / "registry"
    folder.mkdir()
    (folder / "registry.toml").write_text("certify_queue_per_token = 1\n")
    service = RegistryService(RegistryConfig.for_folder(folder))
    try:
        for version in ("1.0.0", "1.1.0"):
            agent = write_agent(tmp_path / version, manifest_dict(version=version, evaluation=[CLAIM]))
            service.publish(pack_files(load_package(agent).files))
        with service.sessions() as session:
            session.execute(update(CertifyJobRow).values(state="done"))
            session.commit()
        local = Principal(token_id=None, scopes=("admin",))
        job = certify.request(service, "reach_test", "1.0.0", local)
        assert certify.request(service, "reach_test", "1.0.0", local).id == job.id
        refused(lambda: certify.request(service, "reach_test", "1.1.0", local), TooManyRequests,
                r"^local has 1 certification job queued, the most one token may have \(certify_queue_per_token = 1\)")
    finally:
        service.close()


def test_a_job_left_running_is_queued_again_unless_its_version_was_queued_again_meanwhile(tmp_path):
    service = RegistryService(RegistryConfig.for_folder(tmp_path / "registry"))
    try:
        for version in ("1.0.0", "1.1.0"):
            agent = write_agent(tmp_path / version, manifest_dict(version=version, evaluation=[CLAIM]))
            service.publish(pack_files(load_package(agent).files))
        with service.sessions() as session:  # a worker died running both; 1.0.0 was asked for again since
            session.execute(update(CertifyJobRow).values(state="running", started_at=db.utcnow().replace(year=2020)))
            session.commit()
        again = certify.request(service, "reach_test", "1.0.0")
        assert certify.requeue_stale(service) == 2
        with service.sessions() as session:
            jobs = [(r.id, r.version, r.state) for r in session.scalars(select(CertifyJobRow).order_by(CertifyJobRow.id))]
        assert jobs == [(1, "1.0.0", "done"), (2, "1.1.0", "queued"), (again.id, "1.0.0", "queued")]
    finally:
        service.close()


def test_migration_0004_keeps_the_oldest_of_each_version_s_queued_jobs_and_then_only_one(database):
    _migrate(database, "0003")
    engine = sa.create_engine(db.engine_url(database))
    jobs = [("a", "1.0.0", "queued"), ("a", "1.0.0", "done"), ("a", "1.0.0", "queued"), ("b", "1.0.0", "queued"),
            ("a", "1.0.0", "queued"), ("a", "1.1.0", "running")]
    with engine.begin() as connection:  # what concurrent requests could leave before 0004
        connection.execute(CertifyJobRow.__table__.insert(), [
            {"name": n, "version": v, "state": state, "sha256": "0" * 64, "requested_by": "publish",
             "queued_at": db.utcnow()} for n, v, state in jobs])
    engine.dispose()
    engine, sessions = db.open_database(database)  # upgrades it to the head
    try:
        with sessions() as session:
            rows = [(r.id, r.name, r.version, r.state) for r in session.scalars(select(CertifyJobRow).order_by(
                CertifyJobRow.id))]
            assert [r[1:] for r in rows] == [("a", "1.0.0", "queued"), ("a", "1.0.0", "done"), ("b", "1.0.0", "queued"),
                                             ("a", "1.1.0", "running")]
            assert rows[0][0] == 1  # the oldest stays
            session.add(CertifyJobRow(name="a", version="1.0.0", sha256="0" * 64, state="queued"))
            with pytest.raises(sa.exc.IntegrityError):
                session.commit()
    finally:
        engine.dispose()


@pytest.mark.parametrize("text, problems", [
    ("certify_queue_per_token = 0\ncertify_queue_max = 'many'\n",
     ["certify_queue_per_token: Input should be greater than or equal to 1",
      "certify_queue_max: Input should be a valid integer"]),
    ("certify_queue_max = 10000000\n", ["certify_queue_max: Input should be less than or equal to 100000"]),
])
def test_the_queue_limits_are_strict_bounded_settings(tmp_path, text, problems):
    (tmp_path / "registry.toml").write_text(text)
    error = refused(lambda: RegistryConfig.for_folder(tmp_path), ConfigError, "invalid registry settings")
    assert error.problems == problems


def test_the_queue_limits_have_documented_defaults(tmp_path):
    config = RegistryConfig.for_folder(tmp_path)
    assert (config.certify_queue_per_token, config.certify_queue_max) == (16, 1000)


# ---- 4. the embedded registry bounds a search like the served one ---------------------------------

@pytest.mark.parametrize("filters, message", [
    ({"text": "a" * 201}, "search: the text is 201 characters, over the limit of 200"),
    ({"text": "reach\x00"}, "search: the text holds a control character (U+0000); search for printable text"),
    ({"limit": 0}, "search: limit 0 is not from 1 to 1000"),
    ({"limit": -1}, "search: limit -1 is not from 1 to 1000"),
    ({"limit": 10**6}, "search: limit 1000000 is not from 1 to 1000"),
    ({"robot": "r" * 129}, "search: robot 'r"),
    ({"robot": "ur5e;drop"}, "search: robot 'ur5e;drop' is not a robot name"),
], ids=["long-text", "control", "limit-0", "limit-negative", "limit-huge", "robot-long", "robot-odd"])
def test_an_embedded_search_outside_the_api_s_bounds_is_refused(embedded_env, filters, message):
    others = {k: v for k, v in filters.items() if k != "text"}
    refused(lambda: embedded_env.open().search(filters.get("text"), **others), AgentpkgError, "^" + re.escape(message))
