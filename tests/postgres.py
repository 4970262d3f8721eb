"""A throwaway PostgreSQL server for the tests: one cluster per test session, one database per test.

The cluster is made with the server's own tools (`initdb`, `pg_ctl -w`) in a fresh folder under
/tmp and removed at the end of the session. It listens on no TCP port at all, only on a Unix socket
in a 0700 folder of its own, so only its owner (and root) can connect; inside, `trust` auth for the
one user `agentpkg`. Durability is switched off (`fsync`, `synchronous_commit`, `full_page_writes`):
the data is thrown away anyway, and a test's database is made in milliseconds that way.

PostgreSQL refuses to run as root. Run as root (CI containers), the cluster runs as the
unprivileged `nobody` through `runuser` and its folder is chowned to it; as any other user it runs
as that user. Without the server's binaries (`initdb` on PATH, in /usr/lib/postgresql/*/bin, or in
AGENTPKG_TEST_PG_BIN) `find_bin_dir` returns None and the fixtures skip the postgres params,
saying why; `.ci/run` installs Debian's `postgresql` so they run there.

Each test's database is a copy (`CREATE DATABASE ... TEMPLATE`, file copy) of a template migrated
once to the newest schema by the registry's own `open_database`; it is dropped after the test.

`Cluster(bin_dir, password=...)` makes a cluster that asks for that password (scram-sha-256)
instead of trusting its socket's users, for the tests of a registry given the wrong one.
"""
from __future__ import annotations

import glob
import itertools
import os
import pwd
import shutil
import subprocess
import tempfile
from pathlib import Path

USER = "agentpkg"  # the database role the tests connect as
TEMPLATE = "registry_template"
RUN_AS_WHEN_ROOT = "nobody"
SKIP_REASON = ("PostgreSQL's server binaries (initdb, pg_ctl) are not installed: `apt-get install postgresql` "
               "(or set AGENTPKG_TEST_PG_BIN) to run the registry tests on PostgreSQL too")


def find_bin_dir() -> Path | None:
    """The folder holding `initdb` and `pg_ctl`, or None."""
    given = os.environ.get("AGENTPKG_TEST_PG_BIN")
    candidates = [given] if given else []
    on_path = shutil.which("initdb")
    if on_path:
        candidates.append(str(Path(on_path).parent))
    # Debian keeps them off PATH, one folder per major version: the newest first
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name)
                         if Path(p).parent.name.isdigit() else 0, reverse=True)
    for folder in candidates:
        if (Path(folder) / "initdb").is_file() and (Path(folder) / "pg_ctl").is_file():
            return Path(folder)
    return None


class Cluster:
    """A running throwaway cluster; `new_database()` gives a fresh database's SQLAlchemy URL."""

    def __init__(self, bin_dir: Path, password: str | None = None):
        self.bin_dir = bin_dir
        self.password = password
        self.root = Path(tempfile.mkdtemp(prefix="agentpkg-pg-"))
        self.data = self.root / "data"
        self.sockets = self.root / "sock"
        self.log = self.root / "server.log"
        self.run_as = RUN_AS_WHEN_ROOT if os.geteuid() == 0 else None
        self._names = itertools.count(1)
        self._admin = None

    # The server -------------------------------------------------------------------------------
    def start(self) -> "Cluster":
        self.sockets.mkdir(mode=0o700)
        if self.run_as is not None:
            user = pwd.getpwnam(self.run_as)
            for path in (self.root, self.sockets):
                os.chown(path, user.pw_uid, user.pw_gid)
        auth = ["-A", "trust"]
        if self.password is not None:
            password_file = self.root / "password"
            password_file.write_text(self.password + "\n")
            if self.run_as is not None:
                os.chown(password_file, user.pw_uid, user.pw_gid)
            auth = ["-A", "scram-sha-256", f"--pwfile={password_file}"]
        self._pg("initdb", "-D", self.data, "-U", USER, *auth, "-E", "UTF8", "--no-sync", "--no-instructions")
        options = (f"-c listen_addresses='' -c unix_socket_directories='{self.sockets}' -c fsync=off "
                   "-c synchronous_commit=off -c full_page_writes=off -c max_connections=300")
        try:
            self._pg("pg_ctl", "-D", self.data, "-l", self.log, "-w", "-t", "60", "-o", options, "start")
        except subprocess.CalledProcessError as error:
            raise RuntimeError(f"PostgreSQL did not start: {self.server_log()[-2000:]}") from error
        import psycopg

        self._admin = psycopg.connect(host=str(self.sockets), user=USER, password=self.password, dbname="postgres",
                                      autocommit=True)
        self._admin.execute(f"CREATE DATABASE {TEMPLATE}")
        from agentpkg.registry_server.db import open_database

        engine, _sessions = open_database(self.url(TEMPLATE))  # the real migrations, once
        engine.dispose()
        return self

    def stop(self) -> None:
        if self._admin is not None:
            self._admin.close()
        if self.data.exists():
            self._pg("pg_ctl", "-D", self.data, "-m", "immediate", "-w", "stop", check=False)
        shutil.rmtree(self.root, ignore_errors=True)

    def server_log(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def _pg(self, tool: str, *args, check: bool = True) -> None:
        command = [str(self.bin_dir / tool), *map(str, args)]
        if self.run_as is not None:
            command = ["runuser", "-u", self.run_as, "--", *command]
        subprocess.run(command, check=check, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, cwd="/", timeout=120)

    # Databases --------------------------------------------------------------------------------
    def url(self, database: str, driver: str = "postgresql+psycopg", password: str | None = None) -> str:
        """The database's URL, with the cluster's password (or `password`, to give a wrong one)."""
        given = password if password is not None else self.password
        return f"{driver}://{USER}{':' + given if given is not None else ''}@/{database}?host={self.sockets}"

    def new_database(self, template: str | None = TEMPLATE) -> str:
        """A fresh database (a copy of the migrated template; `template=None`: empty); its URL."""
        name = f"test_{os.getpid()}_{next(self._names)}"
        copy = f" TEMPLATE {template} STRATEGY FILE_COPY" if template else ""
        self._admin.execute(f"CREATE DATABASE {name}{copy}")
        return self.url(name)

    def drop_database(self, url: str) -> None:
        name = url.rsplit("/", 1)[1].split("?", 1)[0]
        self._admin.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")  # ends connections left open
