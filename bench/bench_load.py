"""Registry under load: 64 clients publishing and installing through 4 workers, every core busy vs quiet.

The server is a real `agentpkg serve --workers 4 --database postgresql://...` process over a
throwaway PostgreSQL cluster (`tests/postgres.py`; skipped, saying why, without PostgreSQL's
binaries). 64 client threads publish new versions, publish the same bytes again and install
versions cold (`tests/load.run_load`, with the client's default retry policy: what a user gets).
Rounds of the load alternate quiet, stressed, stressed, quiet (ABBA): stressed means one busy-loop
process per core (`tests/load.cpu_stress`) beside the server and the clients. Printed: requests
done, dropped (connections lost, retried or not), unexpected 5xx, 503s retried and given up,
workers the supervisor killed, and the stressed throughput as a ratio of the quiet one.

`python -m bench load` runs it for the default `SECONDS` of stressed load (and as many quiet);
`python -m bench.bench_load --seconds 60` for another duration.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

from bench.common import Result
from tests import load, postgres
from tests.registry_fixtures import free_port

CLIENTS = 64
WORKERS = 4
SECONDS = 150  # of stressed load, in two rounds; as many of quiet load


def run(seconds: float = SECONDS) -> list[Result]:
    bin_dir = postgres.find_bin_dir()
    if bin_dir is None:
        print(f"skipped: {postgres.SKIP_REASON}", flush=True)
        return []
    root = Path(tempfile.mkdtemp(prefix="bench_load_"))
    cluster = postgres.Cluster(bin_dir).start()
    try:
        return _run(root, cluster, seconds)
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


def _run(root: Path, cluster: postgres.Cluster, seconds: float) -> list[Result]:
    database = cluster.new_database(template=None)
    found = {"quiet": load.Tally(), "stressed": load.Tally()}
    with load.serve_workers(root / "server", database, WORKERS, free_port()) as served:
        for index, kind in enumerate(("quiet", "stressed", "stressed", "quiet")):
            workdir = root / f"clients{index}"
            if kind == "stressed":
                with load.cpu_stress():
                    tally = load.run_load(served.url, served.admin_token, CLIENTS, seconds / 2, workdir,
                                          seed=index, prefix=f"load{index}")
            else:
                tally = load.run_load(served.url, served.admin_token, CLIENTS, seconds / 2, workdir, seed=index,
                                      prefix=f"load{index}")
            shutil.rmtree(workdir, ignore_errors=True)
            print(f"round {index + 1} ({kind}): {tally.summary()}", flush=True)
            found[kind].add(tally)
        deaths = served.deaths()
    quiet, stressed = found["quiet"], found["stressed"]
    cores = os.cpu_count()
    for kind, tally in found.items():
        for error in tally.errors[:5]:
            print(f"  {kind} error: {error}", flush=True)
    print(f"workers killed by the supervisor: {deaths}; {cores} cores, {cores} busy loops when stressed", flush=True)
    note = (f"{stressed.requests} requests, {stressed.dropped} dropped, {stressed.unexpected_5xx} unexpected 5xx, "
            f"{stressed.retried['busy']} 503s retried, {stressed.gave_up_busy} given up, {len(stressed.errors)} "
            f"errors, {len(stressed.mismatches)} mismatches, {deaths} workers killed")
    ok = stressed.dropped + stressed.unexpected_5xx + len(stressed.errors) + len(stressed.mismatches) + deaths == 0
    return [
        Result(f"{CLIENTS} clients, {WORKERS} workers, cores busy: requests/s", stressed.per_second, "req/s",
               quiet.per_second, "quiet cores", stressed.per_second / quiet.per_second if quiet.per_second else 0.0,
               goal="0 dropped, 0 unexpected 5xx" + ("" if ok else " (MISSED)"), note=note),
        Result(f"{CLIENTS} clients, {WORKERS} workers, quiet cores: requests/s", quiet.per_second, "req/s",
               quiet.per_second, "quiet cores", 1.0,
               note=f"{quiet.requests} requests, {quiet.dropped} dropped, {quiet.unexpected_5xx} unexpected 5xx, "
                    f"{quiet.retried['busy']} 503s retried, {len(quiet.errors)} errors"),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=SECONDS, help="stressed load in all (as much quiet)")
    for result in run(parser.parse_args().seconds):
        print(result.line(), flush=True)


if __name__ == "__main__":
    main()
