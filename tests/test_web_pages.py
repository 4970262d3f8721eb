"""The registry's web pages: in a real headless Chromium (Selenium), and over plain HTTP.

One real uvicorn server (`tests.registry_fixtures`) serves a registry with: an agent with four
versions (one yanked, one a breaking major), a card full of hostile markup, a high-level agent,
an agent with a training curve and an episode GIF, a signed agent with a certified claim.

The browser tests need Debian's `chromium` and `chromium-driver` (`.ci/run` installs them); they
are skipped, saying why, only where `/usr/bin/chromium` is missing. Chromium runs headless with a
fresh profile and no background networking; the console log must hold no errors on any page.
Screenshots of the main pages at phone and laptop widths go to `out/web/`.
"""
from __future__ import annotations

import io
import json
import re
import shutil
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import httpx
import pytest
import tomli_w
from PIL import Image, ImageDraw

from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.manifests.signatures import (
    CERTIFICATE_KIND,
    canonical_payload,
    generate_keypair,
    key_id,
    package_payload,
    sign,
)
from agentpkg.registry_server.certify import registry_key
from agentpkg.registry_server.db import CertificateRow
from tests.factory import high_manifest_dict, high_onnx, manifest_dict, mlp_onnx
from tests.registry_fixtures import _backend_config, _make_env

ROOT = Path(__file__).resolve().parent.parent
SHOTS = ROOT / "out" / "web"
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
HOSTILE_CARD = """# evil_card

<script>window.pwned = 1</script>

<img src="x" onerror="window.pwned = 2">

[click me](javascript:window.pwned=3) and [also](JaVaScRiPt:window.pwned=4)
<a href="javascript:window.pwned=5">raw link</a>

![tracker](http://example.invalid/pixel.png)

[a fine link](https://example.org/docs)
"""
TRAINING = {"algorithm": "PPO", "library": "stable-baselines3", "library_version": "2.9.2", "steps": 4030464,
            "wall_time_s": 258.8, "hardware": "2 vCPU, no GPU", "seed": 0}
WIDTHS = {"phone": (390, 844), "laptop": (1366, 900)}


def _gif() -> bytes:
    """An "episode": a dot that moves to a goal, 12 frames."""
    frames = []
    for i in range(12):
        frame = Image.new("RGB", (240, 160), "white")
        draw = ImageDraw.Draw(frame)
        draw.ellipse((190, 30, 210, 50), outline="green", width=3)
        x, y = 30 + i * 14, 120 - i * 7
        draw.ellipse((x - 8, y - 8, x + 8, y + 8), fill="navy")
        frames.append(frame)
    out = io.BytesIO()
    frames[0].save(out, "GIF", save_all=True, append_images=frames[1:], duration=120, loop=0)
    return out.getvalue()


def _archive(manifest: dict, card: str = "# reach_test\n\nA tiny agent.\n", onnx: bytes | None = None,
             extra: dict[str, bytes] | None = None) -> bytes:
    files = {"agent.toml": tomli_w.dumps(manifest).encode(), "policy.onnx": onnx or mlp_onnx(5, 2),
             "README.md": card.encode(), **(extra or {})}
    return pack_files(files)


FILLERS = 20  # with the 6 agents below, the index has two pages


def _populate(service) -> None:
    publish = service.publish
    for i in range(FILLERS):  # published first: the oldest, so on the second page
        publish(_archive(manifest_dict(name=f"filler_{i:02d}", description="A filler for paging.")))
    publish(_archive(manifest_dict(tags=["reach", "ppo"])))
    publish(_archive(manifest_dict(version="1.0.1")))
    service.yank("reach_test", "1.0.1", "goal frame was wrong <b>bold</b>")
    publish(_archive(manifest_dict(version="1.1.0", description="A tiny reach agent, retrained.")))
    # 2.0.0: 20 Hz and the goal in millimetres, a breaking change on a new major line
    new_ports = manifest_dict()["ports"]
    new_ports[1] = {**new_ports[1], "unit": "mm", "range": [[200, -500, 0], [900, 500, 600]]}
    publish(_archive(manifest_dict(version="2.0.0", rate={"hz": 20.0, "tolerance": 0.05}, ports=new_ports)))
    publish(_archive(manifest_dict(name="evil_card", description="Its card is hostile."), card=HOSTILE_CARD))
    publish(_archive(high_manifest_dict(tags=["grid"]), card="# high_test\n", onnx=high_onnx()))
    pictured = manifest_dict(name="pictured", files=["README.md", "training_curve.png", "episode.gif", "fake.png"],
                             description="Has a training curve and an episode GIF.", training=TRAINING,
                             evaluation=[{"metric": "success_rate", "value": 0.96, "episodes": 100, "where": "sim"}])
    curve = (ROOT / "agents" / "low_reach_ur5e" / "training_curve.png").read_bytes()  # a real one
    publish(_archive(pictured, card="# pictured\n\nReaches a goal. Its curve:\n\n![the curve](training_curve.png)\n",
                     extra={"training_curve.png": curve, "episode.gif": _gif(),
                            "fake.png": b"<html><script>window.pwned=6</script></html>"}))
    _certified(service)
    publish(_archive(manifest_dict(name="tampered", description="Its archive is changed on disk by a test.")))


def _certified(service) -> None:
    """A signed agent whose claim the registry measured (the certificate stored as certify stores one)."""
    claims = [{"metric": "within_5mm", "value": 0.9, "episodes": 50, "where": "pybullet", "evaluator": "reach_pybullet"},
              {"metric": "return", "value": 12.5, "episodes": 10, "where": "sim"}]
    result = service.publish(_archive(manifest_dict(name="certified_reach", evaluation=claims)))
    private, public = generate_keypair()
    service.register_key(public, "release key")
    service.add_signature("certified_reach", "1.0.0", key_id(public),
                          sign(private, package_payload("certified_reach", "1.0.0", result.sha256)))
    key = registry_key(service)
    fields = {"name": "certified_reach", "version": "1.0.0", "sha256": result.sha256, "job": 1,
              "status": "measured", "reason": None, "agentpkg_version": "test", "issued_at": "2026-12-15T12:00:00+00:00",
              "key_id": key.key_id,
              "evaluations": [{"evaluator": "reach_pybullet", "revision": 1, "status": "measured", "reason": None,
                               "robot": "toy", "episodes": 50, "seed": 7, "metrics": {"within_5mm": 0.5}}]}
    with service.sessions() as session:
        session.add(CertificateRow(name="certified_reach", version="1.0.0", sha256=result.sha256,
                                   status="measured", body=json.dumps(fields), key_id=key.key_id,
                                   signature=key.sign(canonical_payload(CERTIFICATE_KIND, fields))))
        session.commit()


@pytest.fixture(scope="module", params=["http-sqlite", "http-postgres"])
def registry(request, tmp_path_factory):
    with pytest.MonkeyPatch.context() as monkeypatch:
        env, server = _make_env(request.param, tmp_path_factory.mktemp("web"), monkeypatch,
                                **_backend_config(request, {}))
        _populate(env.service)
        yield env
        server.__exit__(None, None, None)
        env.service.close()


@pytest.fixture(scope="module")
def site(registry) -> str:
    return registry.url


def get(site: str, path: str, html: bool = True) -> httpx.Response:
    return httpx.get(site + path, headers={"Accept": "text/html"} if html else {})


# ---- plain HTTP: escaping, headers, 404s, images ---------------------------------------------

def test_every_answer_carries_the_security_headers(site):
    for path in ("/", "/agents/reach_test", "/agents/reach_test/diff/1.1.0...2.0.0", "/static/site/style.css",
                 "/agents/pictured/1.0.0/files/training_curve.png", "/api/v1/health", "/nowhere"):
        headers = get(site, path).headers
        policy = headers["content-security-policy"]
        assert "default-src 'self'" in policy and "script-src 'self'" in policy and "unsafe-inline" not in policy, path
        assert "frame-ancestors 'none'" in policy, path
        assert headers["x-frame-options"] == "DENY" and headers["x-content-type-options"] == "nosniff", path
        assert headers["referrer-policy"] == "same-origin", path


class Elements(HTMLParser):
    """Every element of an HTML fragment as (tag, attributes)."""

    def __init__(self, html: str):
        super().__init__()
        self.found: list[tuple[str, dict]] = []
        self.feed(html)

    def handle_starttag(self, tag, attrs):
        self.found.append((tag, dict(attrs)))


def test_package_text_is_escaped_and_the_hostile_card_is_inert_in_the_html(site):
    page = get(site, "/agents/evil_card").text
    card = page.split('<article class="card">', 1)[1].split("</article>", 1)[0]
    elements = Elements(card).found
    assert {tag for tag, _ in elements} <= {"h1", "p", "a"}, elements  # no script, no img (the tracker)
    assert not [a for _, attrs in elements for a in attrs if a.startswith("on")]
    links = [attrs for tag, attrs in elements if tag == "a"]
    assert links == [{"href": "https://example.org/docs", "rel": "nofollow noopener"}]
    assert "&lt;script&gt;window.pwned = 1&lt;/script&gt;" in card  # shown as text
    yanked = get(site, "/agents/reach_test").text
    assert "goal frame was wrong &lt;b&gt;bold&lt;/b&gt;" in yanked and "<b>bold</b>" not in yanked


def test_bad_paths_and_unknown_agents_get_an_html_404_that_says_what_was_wrong(site):
    cases = {"/agents/no_such_agent": "no agent named &#39;no_such_agent&#39;",
             "/agents/reach_tset": "did you mean",
             "/agents/Not-A-Name": "is not an agent name",
             "/agents/reach_test/9.9.9": "reach_test has no version 9.9.9",
             "/agents/reach_test/1.x": "is not a version",
             "/agents/reach_test/diff/1.0.0-2.0.0": "is not OLD...NEW",
             "/agents/pictured/1.0.0/files/agent.toml": "has no image &#39;agent.toml&#39;",
             "/agents/pictured/1.0.0/files/other.png": "has no image",
             "/agents/pictured/1.0.0/files/fake.png": "is not a PNG image",
             "/no/such/page": "There is no page at /no/such/page"}
    for path, message in cases.items():
        answer = get(site, path)
        assert answer.status_code == 404, path
        assert answer.headers["content-type"].startswith("text/html"), path
        assert message.lower() in answer.text.lower(), (path, answer.text[-800:])
    api = get(site, "/no/such/page", html=False)
    assert api.status_code == 404 and api.json()["error"]["code"] == "not_found"  # clients still get JSON


def test_a_bad_search_form_is_a_400_page_that_names_the_problem(site):
    for query, message in {"?level=medium": "level is high or low", "?goal=position4d": "goal is a port type",
                           "?page=0": "page is a number", "?page=%C2%B2": "page is a number", "?tag=%3Cscript%3E": "a tag is letters",
                           "?q=a%00b": "must be printable"}.items():
        answer = get(site, "/" + query)
        assert answer.status_code == 400, query
        assert message in answer.text and "<script>" not in answer.text, query


def test_the_index_pages_newest_first_and_keeps_the_filters_across_pages(site):
    first = get(site, "/").text
    names = re.findall(r'<h2><a href="/agents/(\w+)">', first)
    assert len(names) == 20 and names[:7] == ["tampered", "certified_reach", "pictured", "high_test", "evil_card",
                                             "reach_test", "filler_19"]
    assert "26 agents, page 1 of 2" in first and 'rel="next" href="' in first
    second = get(site, "/?page=2").text
    assert re.findall(r'<h2><a href="/agents/(\w+)">', second) == [f"filler_{i:02d}" for i in (5, 4, 3, 2, 1, 0)]
    assert 'rel="prev"' in second and 'rel="next"' not in second
    assert "page 2 of 2" in get(site, "/?page=99").text  # past the end: the last page
    filtered = get(site, "/?level=low&robot=toy").text
    assert "25 agents match, page 1 of 2" in filtered  # all but high_test
    following = re.search(r'rel="next" href="([^"]+)"', filtered).group(1).replace("&amp;", "&")
    assert "robot=toy" in following and "level=low" in following and "page=2" in following
    assert "25 agents match, page 2 of 2" in get(site, "/" + following).text


def test_an_archive_changed_on_disk_is_a_500_page_that_says_so_not_a_traceback(registry):
    sha256 = registry.service.version("tampered", "1.0.0").sha256
    registry.service.blobs.path(sha256).write_bytes(b"not the archive any more")
    for path in ("/agents/tampered", "/agents/tampered/1.0.0/files/README.md"):
        answer = get(registry.url, path)
        assert answer.status_code in (404, 500) and answer.headers["content-type"].startswith("text/html"), path
    answer = get(registry.url, "/agents/tampered")
    assert answer.status_code == 500 and "does not match its digest: it was changed" in answer.text
    assert "Traceback" not in answer.text


def test_a_long_versions_table_shows_the_highest_and_links_to_all(site, monkeypatch):
    from agentpkg.registry_server.web import views

    monkeypatch.setattr(views, "VERSIONS_SHOWN", 2)  # reach_test has 4 versions
    page = get(site, "/agents/reach_test/1.0.0").text
    rows = re.findall(r'<th scope="row"><a href="/agents/reach_test/([\d.]+)">', page)
    assert rows == ["2.0.0", "1.1.0", "1.0.0"]  # the two highest, and the page's own
    assert "4 versions, highest first; 3 shown" in page and '<a href="?versions=all">Show all 4 versions' in page
    every = get(site, "/agents/reach_test/1.0.0?versions=all").text
    assert re.findall(r'<th scope="row"><a href="/agents/reach_test/([\d.]+)">', every) == ["2.0.0", "1.1.0", "1.0.1", "1.0.0"]
    assert 'href="/agents/reach_test/diff/1.0.1...1.1.0">diff from 1.0.1' in every


def test_package_images_are_served_with_their_type_and_nosniff_and_nothing_else_is(site):
    curve = get(site, "/agents/pictured/1.0.0/files/training_curve.png")
    assert curve.status_code == 200 and curve.headers["content-type"] == "image/png"
    assert curve.content.startswith(b"\x89PNG") and curve.headers["x-content-type-options"] == "nosniff"
    gif = get(site, "/agents/pictured/1.0.0/files/episode.gif")
    assert gif.headers["content-type"] == "image/gif" and gif.content.startswith(b"GIF89a")
    assert get(site, "/agents/pictured/1.0.0/files/README.md").status_code == 404  # not an image
    assert get(site, "/agents/pictured/1.0.0/files/../../../etc/passwd").status_code == 404


def test_the_web_routes_are_not_in_the_openapi_document(site):
    paths = get(site, "/openapi.json", html=False).json()["paths"]
    assert paths and all(path.startswith("/api/v1/") for path in paths)
    docs = get(site, "/docs").text
    assert "/static/swagger/swagger-ui-bundle.js" in docs and "http" not in docs.replace('http-equiv', '')


def test_the_diff_page_shows_the_changes_and_the_verdict(site):
    page = get(site, "/agents/reach_test/diff/1.1.0...2.0.0").text
    assert "breaking, allowed: 2.0.0 starts a new compatibility line (2.x)" in page
    assert "rate changed: 40 Hz -&gt; 20 Hz" in page and "unit differs" in page
    same = get(site, "/agents/reach_test/diff/1.0.0...1.1.0").text
    assert "compatible: no interface change breaks a stack wired for 1.0.0" in same


def test_the_agent_page_shows_claimed_vs_certified_and_the_signer(site):
    page = get(site, "/agents/certified_reach").text
    assert "Certificate: measured" in page and "✗ not supported" in page
    assert "<td>0.9</td>" in page and "<td>0.5</td>" in page  # claimed beside certified
    assert "release key" in page and "Not signed." not in page
    assert "sha256 <code" in page and "agentpkg install certified_reach@1.0.0" in page


# ---- in a real browser ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists() or not Path(CHROMEDRIVER).exists():
        pytest.skip(f"no Chromium here ({CHROMIUM} and {CHROMEDRIVER}: apt-get install chromium chromium-driver); "
                    "CI installs it, so these run there")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="agentpkg-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


def visit(driver, url: str, missing: bool = False) -> None:
    """Loads `url`; the console must show no error (for a 404 page: only the page's own 404)."""
    driver.get(url)
    errors = console_errors(driver)
    if missing:
        assert len(errors) == 1 and errors[0].startswith(f"{url} - ") and "404" in errors[0], errors
    else:
        assert not errors, f"{url}: console errors: {errors}"


def navigating(driver, action) -> None:
    """Does `action` (a click, a submit) and waits until the next page has replaced this one."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    old = driver.find_element(By.TAG_NAME, "html")
    action()
    WebDriverWait(driver, 20).until(lambda _: gone(old))
    WebDriverWait(driver, 20).until(lambda d: d.execute_script("return document.readyState") == "complete")


def gone(element) -> bool:
    """Whether `element` left the document: selenium's `staleness_of`, plus the answer chromedriver
    gives instead of a stale reference when the node goes while it is being asked about ("unknown
    error: ... Node with given id does not belong to the document"), which `staleness_of` raises."""
    from selenium.common.exceptions import StaleElementReferenceException, WebDriverException

    try:
        element.is_enabled()
    except StaleElementReferenceException:
        return True
    except WebDriverException as error:
        if "does not belong to the document" in str(error):
            return True
        raise
    return False


def console_errors(driver) -> list[str]:
    return [entry["message"] for entry in driver.get_log("browser") if entry["level"] in ("SEVERE", "ERROR")]


def shoot(driver, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    for width_name, (width, height) in WIDTHS.items():
        driver.set_window_size(width, height)
        # the whole page, not only the first screen
        full = driver.execute_script("return document.documentElement.scrollHeight")
        driver.set_window_size(width, min(max(full, height), 4000))
        driver.save_screenshot(str(SHOTS / f"{name}-{width_name}.png"))
    driver.set_window_size(*WIDTHS["laptop"])


def test_the_main_pages_load_in_chromium_without_console_errors(site, browser):
    from selenium.webdriver.common.by import By

    for path, name in (("/", "index"), ("/agents/pictured", "agent"), ("/agents/certified_reach", "agent-certified"),
                       ("/agents/reach_test/diff/1.1.0...2.0.0", "diff"), ("/agents/reach_test/1.0.1", None),
                       ("/agents/evil_card", None), ("/agents/no_such_agent", "missing")):
        visit(browser, site + path, missing=name == "missing")
        assert browser.find_element(By.TAG_NAME, "main").is_displayed()
        if name and name != "missing":
            shoot(browser, name)
    visit(browser, site + "/agents/pictured")
    images = browser.find_elements(By.CSS_SELECTOR, "figure img")
    assert len(images) == 2 and all(browser.execute_script("return arguments[0].naturalWidth", i) > 0 for i in images)
    assert all(i.get_attribute("alt") for i in browser.find_elements(By.TAG_NAME, "img"))


def test_the_pages_work_from_the_keyboard_with_labels_and_visible_focus(site, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    visit(browser, site + "/")
    for control in browser.find_elements(By.CSS_SELECTOR, "input, select"):
        labels = browser.find_elements(By.CSS_SELECTOR, f"label[for='{control.get_attribute('id')}']")
        assert labels and labels[0].text, control.get_attribute("name")
    assert browser.find_elements(By.CSS_SELECTOR, "header, nav, main, footer")
    browser.find_element(By.TAG_NAME, "body").send_keys(Keys.TAB)
    focused = browser.switch_to.active_element
    assert focused.text == "Skip to content" and focused.is_displayed()
    outline = browser.execute_script("return getComputedStyle(document.activeElement).outlineStyle")
    assert outline not in ("", "none"), outline
    focused.send_keys(Keys.ENTER)
    assert browser.execute_script("return document.activeElement.id") == "main"
    # the search box is reached by the keyboard and submits with Enter
    box = browser.find_element(By.ID, "q")
    navigating(browser, lambda: box.send_keys("hostile", Keys.ENTER))
    assert [h.text for h in browser.find_elements(By.CSS_SELECTOR, ".hit h2 a")] == ["evil_card"]


def test_search_and_filters_work_in_the_browser(site, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    visit(browser, site + "/")
    box = browser.find_element(By.ID, "q")
    box.send_keys("retrained")
    navigating(browser, box.submit)
    hits = [h.text for h in browser.find_elements(By.CSS_SELECTOR, ".hit h2 a")]
    assert hits == ["reach_test"], hits
    visit(browser, site + "/")
    Select(browser.find_element(By.ID, "level")).select_by_value("high")
    navigating(browser, browser.find_element(By.CSS_SELECTOR, "form.search button[type=submit]").click)
    assert [h.text for h in browser.find_elements(By.CSS_SELECTOR, ".hit h2 a")] == ["high_test"]
    assert "level=high" in browser.current_url and not console_errors(browser)
    visit(browser, site + "/")
    browser.find_element(By.ID, "tag").send_keys("ppo")
    navigating(browser, browser.find_element(By.CSS_SELECTOR, "form.search button[type=submit]").click)
    # reach_test 1.0.0 is the highest release tagged ppo
    assert [h.text for h in browser.find_elements(By.CSS_SELECTOR, ".hit h2 a")] == ["reach_test"]
    assert browser.find_element(By.CSS_SELECTOR, ".hit .version").text == "1.0.0"


def test_a_hostile_card_stays_inert_in_the_browser(site, browser):
    from selenium.webdriver.common.by import By

    visit(browser, site + "/agents/evil_card")
    card = browser.find_element(By.CSS_SELECTOR, "article.card")
    assert card.find_elements(By.TAG_NAME, "script") == [] and card.find_elements(By.TAG_NAME, "img") == []
    hrefs = [a.get_attribute("href") or "" for a in browser.find_elements(By.CSS_SELECTOR, "a")]
    assert not [h for h in hrefs if h.lower().startswith("javascript")], hrefs
    for link in card.find_elements(By.TAG_NAME, "a"):
        assert link.get_attribute("rel") == "nofollow noopener"
    assert "<script>window.pwned = 1</script>" in card.text  # shown as text
    assert browser.execute_script("return typeof window.pwned") == "undefined"
    visit(browser, site + "/agents/pictured/1.0.0/files/fake.png", missing=True)  # HTML as a "PNG": refused
    assert "is not a PNG image" in browser.find_element(By.TAG_NAME, "main").text
    assert browser.execute_script("return typeof window.pwned") == "undefined"


def test_yanked_versions_are_marked_and_the_diff_shows_the_verdict(site, browser):
    from selenium.webdriver.common.by import By

    visit(browser, site + "/agents/reach_test/1.0.1")
    assert "Yanked: goal frame was wrong <b>bold</b>" in browser.find_element(By.CSS_SELECTOR, ".yanked").text
    row = [r for r in browser.find_elements(By.CSS_SELECTOR, "table.versions tbody tr")
           if r.find_element(By.TAG_NAME, "th").text == "1.0.1"][0]
    assert "yanked" in row.text
    navigating(browser, row.find_element(By.LINK_TEXT, "diff from 1.0.0").click)
    assert "compatible" in browser.find_element(By.CSS_SELECTOR, ".verdict").text
    visit(browser, site + "/agents/reach_test")
    navigating(browser, browser.find_element(By.LINK_TEXT, "diff from 1.1.0").click)
    verdict = browser.find_element(By.CSS_SELECTOR, ".verdict").text
    assert "breaking, allowed" in verdict and "2.x" in verdict
    assert "rate changed: 40 Hz -> 20 Hz" in browser.find_element(By.CSS_SELECTOR, "ul.breaking").text
    assert not console_errors(browser)


def test_the_api_docs_render_swagger_ui_from_the_app_itself(site, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as seen
    from selenium.webdriver.support.ui import WebDriverWait

    visit(browser, site + "/docs")
    WebDriverWait(browser, 20).until(seen.presence_of_element_located((By.CSS_SELECTOR, ".opblock-summary-path")))
    paths = [e.text for e in browser.find_elements(By.CSS_SELECTOR, ".opblock-summary-path")]
    assert "/api/v1/health" in " ".join(paths).replace("\u200b", "")
    loaded = browser.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
    assert loaded and all(url.startswith(site) for url in loaded), loaded  # nothing left the app
    assert not console_errors(browser)
    shoot(browser, "docs")
