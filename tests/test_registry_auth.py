"""Tokens and scopes on a served registry: 401 without a valid token, 403 outside its scopes."""
from __future__ import annotations

import json
import os
import stat

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import Forbidden, Unauthorized


def test_publishing_without_a_token_is_unauthorized(http_env):
    http_env.use_token(None)
    with pytest.raises(Unauthorized) as caught:
        open_registry().publish(http_env.agent())
    assert caught.value.message == "publishing needs a token, and none was given"
    assert "agentpkg login URL" in caught.value.hint and caught.value.status == 401
    result = http_env.cli("yank", "reach_test@1.0.0", "--reason", "x")
    assert str(result.exception).startswith("yanking needs a token, and none was given")


def test_unknown_and_revoked_tokens_are_unauthorized(http_env):
    http_env.use_token("apk_not-a-real-token")
    with pytest.raises(Unauthorized) as caught:
        open_registry().publish(http_env.agent())
    # nothing of the presented token is echoed, not even its first characters
    assert caught.value.message == "the token is not known to this registry"
    assert "apk_not" not in str(caught.value)
    token = http_env.token("publish:*")
    http_env.service.revoke_token(http_env.service.list_tokens()[-1].id)
    http_env.use_token(token)
    with pytest.raises(Unauthorized) as caught:
        open_registry().publish(http_env.agent())
    assert caught.value.message == "the token is revoked" and token[:8] not in str(caught.value)


def test_scopes_limit_names_and_actions(http_env):
    http_env.use_token(http_env.token("publish:low_reach_*"))
    registry = open_registry()
    assert registry.publish(http_env.agent("low_reach_ur5e")).created
    with pytest.raises(Forbidden) as caught:
        registry.publish(http_env.agent("high_stacking"))
    assert caught.value.message.endswith("may not publish 'high_stacking' (its scopes: publish:low_reach_*)")
    assert "publish:high_stacking" in caught.value.hint and caught.value.status == 403
    with pytest.raises(Forbidden) as caught:
        registry.yank("low_reach_ur5e", "1.0.0", "bad")
    assert "may not yank 'low_reach_ur5e'" in caught.value.message
    with pytest.raises(Forbidden) as caught:
        registry.backend.create_token(["admin"])
    assert "may not create tokens: that needs the admin scope" in caught.value.message
    # reading needs no token at all
    http_env.use_token(None)
    assert open_registry().install("low_reach_ur5e").version == "1.0.0"


def test_login_checks_and_saves_the_token_owner_only(http_env, isolated_home):
    token = http_env.token("publish:reach_*", "yank:reach_*")
    http_env.use_token(None)
    result = http_env.cli("login", http_env.url, "--token", token, "--json")
    assert result.exit_code == 0, result.output
    saved = json.loads(result.output)
    assert saved["scopes"] == ["publish:reach_*", "yank:reach_*"]
    credentials = isolated_home / "credentials.json"
    assert stat.S_IMODE(os.stat(credentials).st_mode) == 0o600
    assert json.loads(credentials.read_text())["tokens"][http_env.url] == token
    assert open_registry().publish(http_env.agent()).created  # the saved token is used

    result = http_env.cli("login", http_env.url, "--token", "apk_wrong")
    assert "is not known to this registry" in str(result.exception)
    result = http_env.cli("login", "registry.lab:8000", "--token", token)
    assert "login: 'registry.lab:8000' is not an http(s):// URL" in str(result.exception)
