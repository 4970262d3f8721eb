"""`agentpkg serve [--host] [--port] [--data DIR] [--database URL] [--workers N]`: the registry as a REST service (uvicorn)."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import decimal_number, whole_number

# registry_server's defaults, for the help text; not imported from there because the server's
# modules load uvicorn and FastAPI (tests/test_cli_startup.py checks that they agree)
DEFAULT_MAX_UPLOAD = 64 * 1024 * 1024
MAX_WORKERS = 64


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on"),
    port: int = typer.Option(8000, "--port", parser=whole_number(0, 65535), help="port to listen on"),
    data: Path | None = typer.Option(None, "--data", help="registry folder (default: the embedded registry's)"),
    database_url: str | None = typer.Option(None, "--database", "--database-url",
                                            help="database URL, e.g. postgresql://USER:PASSWORD@HOST/DB "
                                                 "(default: SQLite in DATA/registry.db)"),
    blobs: Path | None = typer.Option(None, "--blobs", help="blob folder (default: DATA/blobs); share it between workers"),
    max_upload_mb: float | None = typer.Option(None, "--max-upload-mb", parser=decimal_number(1 / 1024, 4096),
                                               help=f"largest accepted upload (default {DEFAULT_MAX_UPLOAD // 2**20}, "
                                                    "or max_upload_bytes in DATA/registry.toml)"),
    workers: int = typer.Option(1, "--workers", parser=whole_number(1, MAX_WORKERS),
                                help="worker processes (more than 1 needs PostgreSQL; see docs/deploy.md)"),
) -> None:
    """Serve a registry folder over HTTP (API under /api/v1, docs at /docs)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (uvicorn, FastAPI) would make every one of them slow to start
    from agentpkg.client.settings import get_settings
    from agentpkg.registry_server.config import RegistryConfig
    from agentpkg.registry_server.serve import Started
    from agentpkg.registry_server.serve import serve as run_server

    settings = get_settings()
    if data is None:
        data = settings.home / "registry" if settings.registry_is_remote else Path(settings.registry)
    config = RegistryConfig.for_folder(data, database_url=database_url, blob_dir=blobs,
                                       max_upload_bytes=int(max_upload_mb * 2**20) if max_upload_mb else None)

    def announce(started: Started) -> None:
        # plain prints, flushed: whoever started the server (a script, a test) reads these lines
        print(f"registry data: {config.data_dir} (database {config.url.split('@')[-1]}, blobs {config.blobs})")
        if started.collected:
            print(f"collected {len(started.collected)} orphaned blob(s) / temp file(s)")
        if started.admin_token_file:
            print(f"created the first admin token: {started.admin_token_file} (mode 0600)")
        plural = f" with {workers} worker processes" if workers > 1 else ""
        print(f"serving on http://{host}:{port}{plural}  (API /api/v1, docs /docs)", flush=True)

    run_server(config, host, port, announce, workers=workers)
