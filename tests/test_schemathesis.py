"""The served registry keeps the promises of its own OpenAPI document (schemathesis 4).

For every operation in `/openapi.json`, schemathesis generates valid and invalid requests from the
declared parameters and bodies and sends them to the real uvicorn server (`http_env`, seeded with
agents so reads hit real rows) with an admin token, so authenticated endpoints are exercised past
their 401. Every answer must be declared (status, content type, JSON shape): no 5xx, no schema
violation, valid data accepted, invalid data refused.

Bounded and deterministic for CI: `MAX_EXAMPLES` per operation, derandomized, no example database,
no deadline. Two places where the schema cannot say everything are told to the checks:

- `POST /agents` takes `application/octet-stream`; whether bytes are a verifiable agent archive is
  beyond a schema, so schema-valid bytes may get 413 or 422;
- `GET /resolve?requirement=`: the spec's grammar (`^1.2`, `>=1,<2`) is checked by the service, so a
  schema-valid string may get 422.
"""
from __future__ import annotations

import tempfile

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from agentpkg.registry_server.api import create_app
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService

MAX_EXAMPLES = 40
ACCEPTED = ["2xx", "3xx", "401", "403", "404", "409", "429"]


def _rendered_openapi() -> dict:
    """The app's OpenAPI document, rendered once at collection (the test checks it is the served one)."""
    with tempfile.TemporaryDirectory() as folder:
        service = RegistryService(RegistryConfig.for_folder(folder))
        try:
            return create_app(service).openapi()
        finally:
            service.close()


def _only(method: str, path: str, accepted: list[str]) -> dict:
    return {"include-method": method, "include-path": f"/api/v1{path}",
            "checks": {"positive_data_acceptance": {"expected-statuses": ACCEPTED + accepted}}}


OPENAPI = _rendered_openapi()
CONFIG = schemathesis.Config.from_dict({
    "generation": {"deterministic": True, "max-examples": MAX_EXAMPLES, "database": "none"},
    "operations": [_only("POST", "/agents", ["413", "422"]), _only("GET", "/resolve", ["422"])],
})
SCHEMA = schemathesis.openapi.from_dict(OPENAPI, config=CONFIG)
CURRENT: dict = {}  # the running test's server: its admin token and that token's id


@SCHEMA.auth(refresh_interval=None)
class AdminToken:
    def get(self, case, ctx):
        return CURRENT.get("token")

    def set(self, case, token, ctx):
        if token:
            case.headers = {**(case.headers or {}), "Authorization": f"Bearer {token}"}


@SCHEMA.hook
def map_path_parameters(ctx, path_parameters):
    # revoking the very token the run uses would leave the rest of the operation at 401
    if path_parameters and path_parameters.get("token_id") == CURRENT.get("token_id"):
        path_parameters["token_id"] = CURRENT["token_id"] + 1000
    return path_parameters


@pytest.fixture
def seeded(http_env):
    """A served registry with a few agents, versions and tokens for the generated requests to hit."""
    registry = http_env.open()
    registry.publish(http_env.agent("a", "0.0.0"))
    registry.publish(http_env.agent("reach_test", "1.0.0"))
    registry.publish(http_env.agent("reach_test", "1.1.0", readme="another"))
    registry.yank("reach_test", "1.0.0", "seeded")
    for scope in ("publish:a", "yank:reach_*"):
        http_env.token(scope)
    CURRENT["token"] = http_env.token("admin")
    CURRENT["token_id"] = http_env.service.list_tokens()[-1].id
    yield http_env
    CURRENT.clear()


def test_the_served_openapi_is_the_one_tested(http_env):
    served = httpx.get(http_env.url + "/openapi.json").json()
    assert served == OPENAPI
    publish = served["paths"]["/api/v1/agents"]["post"]
    assert set(publish["responses"]) >= {"200", "201", "400", "401", "403", "409", "413", "422", "500", "503"}
    assert "application/octet-stream" in publish["requestBody"]["content"]
    name = served["paths"]["/api/v1/agents/{name}"]["get"]["parameters"][0]["schema"]
    assert name["pattern"].startswith("^[a-z]") and name["maxLength"] == 64
    error = served["components"]["schemas"]["ErrorResponse"]
    assert error["properties"]["error"]["$ref"].endswith("/ErrorBody")


@SCHEMA.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
def test_the_api_keeps_its_openapi_promises(case, seeded):
    case.call_and_validate(base_url=seeded.url)
