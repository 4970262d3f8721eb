"""A composite on every registry backend (embedded and HTTP, SQLite and PostgreSQL): published over
the real wire, installed with its pin, found by kind and by its exposed ports' types, and shown by
the web pages (its own page: exposed ports, dependencies, versions; the diff of two versions)."""
from __future__ import annotations

import json
import shutil

import httpx
import tomli_w

from agentpkg.client import store
from agentpkg.client.settings import get_settings
from tests.composites import agentpkg, publish_stack, skill
from tests.factory import write_high_agent


def test_a_composite_round_trips_through_every_registry_backend(registry_env, tmp_path):
    assert agentpkg("publish", write_high_agent(tmp_path / "high_test")).exit_code == 0
    published = publish_stack(tmp_path, skill())
    assert published.exit_code == 0, published.output
    installed = agentpkg("install", "grid_skill", "--json")
    assert installed.exit_code == 0, installed.output
    [closure] = json.loads(installed.output)
    assert closure["kind"] == "stack" and [d["name"] for d in closure["dependencies"]] == ["high_test"]
    assert {(a.name, a.kind) for a in store.list_installed()} == {("grid_skill", "stack"), ("high_test", "agent")}
    by_kind = json.loads(agentpkg("search", "--kind", "stack", "--json").output)
    by_port = json.loads(agentpkg("search", "--observation", "occupancy_grid", "--json").output)
    assert [h["name"] for h in by_kind] == ["grid_skill"]
    assert {h["name"] for h in by_port} == {"grid_skill", "high_test"}  # its exposed input is a facet too
    breaking = skill(version="2.0.0", expose=[{"name": "grid", "to": ["high.occupancy"]},
                                              {"name": "action", "from": "high.action"}])
    assert publish_stack(tmp_path, breaking).exit_code == 0
    if registry_env.url is None:
        return
    page = httpx.get(f"{registry_env.url}/agents/grid_skill/1.0.0")
    assert page.status_code == 200, page.text
    for text in ("stack (a composite)", "Exposed ports", "occupancy_grid", "high.occupancy", "Dependencies",
                 'href="/agents/high_test/1.0.0"', "high_test@^1", "agentpkg install grid_skill@1.0.0"):
        assert text in page.text, text
    index = httpx.get(f"{registry_env.url}/?q=grid_skill")
    assert index.status_code == 200 and 'href="/agents/grid_skill"' in index.text
    assert "stack (a composite)" in index.text and "-level</span>" not in index.text.split("grid_skill")[1][:400]
    diff = httpx.get(f"{registry_env.url}/agents/grid_skill/diff/1.0.0...2.0.0")
    assert diff.status_code == 200, diff.text
    assert "exposed input &#39;occupancy&#39; was removed" in diff.text or "exposed input 'occupancy' was removed" \
        in diff.text
    assert httpx.get(f"{registry_env.url}/agents/grid_skill/1.0.0/files/x.png").status_code == 404


def test_a_signed_composite_installs_under_require_signed_only_when_what_it_pins_is_signed(registry_env, tmp_path):
    made = json.loads(agentpkg("key", "generate", "--json").output)
    assert agentpkg("key", "register").exit_code == 0
    assert agentpkg("key", "trust", made["public_key"], "--prefix", "grid_*").exit_code == 0
    assert agentpkg("publish", write_high_agent(tmp_path / "high_test")).exit_code == 0  # unsigned
    path = tmp_path / "skill.toml"
    path.write_text(tomli_w.dumps(skill()))
    signed = agentpkg("publish", "--sign", path)
    assert signed.exit_code == 0 and f"signed with key {made['key_id']}" in signed.output
    store_dir = get_settings().store_dir
    shutil.rmtree(store_dir, ignore_errors=True)
    refused = agentpkg("install", "grid_skill", "--require-signed")
    assert refused.exit_code == 1
    assert "high_test 1.0.0, needed by grid_skill 1.0.0 (node high):" in refused.output
    assert "is not signed by a key trusted for 'high_test'" in refused.output
    assert store.list_installed() == []  # the composite, signed and installed first, was removed again
    assert agentpkg("key", "trust", made["public_key"], "--prefix", "high_*").exit_code == 0
    assert agentpkg("publish", "--sign", tmp_path / "high_test").exit_code == 0  # signs the published bytes
    installed = agentpkg("install", "grid_skill", "--require-signed", "--json")
    assert installed.exit_code == 0, installed.output
    assert json.loads(installed.output)[0]["signer"] == made["key_id"]
