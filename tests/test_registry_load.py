"""Under load on a busy machine: 32 clients through `agentpkg serve --workers 4`, both cores taken.

Busy loops take every core (`tests/load.cpu_stress`) while 32 clients publish new versions, publish
the same bytes again and install versions cold for half a minute (`tests/load.run_load`), over
PostgreSQL. Nothing may be lost: no connection dropped, no 5xx but the 503s a full worker answers
(which the clients retry, honouring Retry-After), no error reaching a client, every install byte
for byte what was published, and no worker killed by the supervisor for missing its health ping.

Nothing here is timed: the duration is how long the clients keep working, and how much they get
done depends on the machine. The clients are patient (many tries over minutes) because how many
503s the load brings is the machine's business; the test asserts that every one was answered as a
503 and retried, and that each request then succeeded.
"""
from __future__ import annotations

from agentpkg.client.retry import RetryPolicy
from tests import load
from tests.registry_fixtures import free_port

CLIENTS = 32
SECONDS = 30
WORKERS = 4
PATIENT = RetryPolicy(attempts=100, total_s=240.0)


def test_32_clients_publishing_and_installing_on_busy_cores_lose_nothing(postgres_cluster, tmp_path):
    database = postgres_cluster.new_database(template=None)
    try:
        with load.serve_workers(tmp_path / "server", database, WORKERS, free_port()) as served:
            with load.cpu_stress():
                tally = load.run_load(served.url, served.admin_token, CLIENTS, SECONDS, tmp_path / "clients",
                                      retry=PATIENT)
            deaths = served.deaths()
            log = served.log.read_text(errors="replace")
    finally:
        postgres_cluster.drop_database(database)
    print(tally.summary())
    assert tally.errors == [], tally.errors[:10]
    assert tally.dropped == 0 and tally.retried["unavailable"] == 0, tally.notices[:10]
    assert tally.unexpected_5xx == 0 and tally.gave_up_busy == 0
    assert tally.mismatches == [], tally.mismatches[:10]
    assert deaths == 0, log[-3000:]
    assert tally.published > 0 and tally.republished > 0 and tally.installs > 0, tally.summary()
