"""The agentpkg registry service: storage and the REST API.

- `config`   where a registry keeps its data (`RegistryConfig`: database URL, blob folder, limits);
- `db`       the metadata tables (SQLAlchemy; SQLite by default, PostgreSQL for teams), upgraded
             on open by the Alembic revisions in `migrations/`;
- `blobs`    the content-addressed archive store (`blobs/<sha256>`, written atomically);
- `auth`     tokens (random, stored as sha256 hashes) and their scopes;
- `service`  `RegistryService`: publish, resolve, download, search, yank, tokens, gc. Everything
             the registry guarantees is enforced here, once, for both ways in;
- `verification` an upload's verification (`check_upload`), which the server runs in helper
             processes beside each worker, and the admission bound past which a publish is `503`;
- `api`      the FastAPI app over the service (`create_app`), errors mapped in one place;
- `routes`   the API's routes, one `APIRouter` per resource (agents, publish, archives, tokens,
             keys, signatures, certification, the registry itself);
- `schemas`  the API's HTTP-only vocabulary: bounded path and query parameters and the declared
             error answers; the bodies and answers are `manifests.api_schema`, shared with the client;
- `middleware` the last-resort JSON error (500 / 503, quiet hang-ups) and the JSON body limit;
- `certify`  behaviour certificates: the queue, the limited worker process that re-runs a package's
             claimed evaluations (`python -m agentpkg.runtime.certify_eval`, never imported), signing;
- `keys`     the registry's own ed25519 key, which signs certificates;
- `web`      the server-rendered pages (`/`, `/agents/{name}`, versions, diffs, `/docs` served
             offline) over the same service;
- `serve`    running the app under uvicorn (`agentpkg serve`); `asgi` is the factory its
             `--workers N` processes import.

Imports `manifests` only; the client imports this package for the embedded registry.
"""
