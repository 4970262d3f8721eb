"""The REST API's routes (`/api/v1`), one `APIRouter` per resource; `registry_server.api` includes them.

- `deps`           what routes share: the service of the app, the calling token (`principal`, `required`);
- `registry`       `/health`, `/limits`, `/gc`: the registry itself;
- `agents`         `/agents` (search), `/agents/{name}`, its versions, yank and unyank;
- `publish`        `POST /agents`: the upload, streamed, admitted and verified;
- `archives`       `/resolve` (install's one round trip) and a version's archive;
- `tokens`         `/whoami`, `/tokens`;
- `keys`           publishers' signing keys (`/keys`);
- `signatures`     signing a published version;
- `certification`  the registry's key, certification requests and certificates.

A route only translates: HTTP parameters in (their bounds are `registry_server.schemas`), the
service's answer out as the wire's model (`manifests.api_schema`). Errors are raised, never
answered here: the app's exception handlers map them in one place (`registry_server.api`).
Nothing here imports its siblings but `deps`.
"""
