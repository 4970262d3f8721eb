"""Turning package data into HTML: the Jinja2 environment and the card's markdown, made inert.

Everything a package says is someone else's text. Templates autoescape every value (Jinja2
`autoescape=True`), and the card (`README.md`) goes through two independent layers:

1. markdown-it with raw HTML **off** (`<script>`, `<img onerror=...>` stay literal text) and its
   link validation (no `javascript:`, `vbscript:`, `file:` or `data:` URLs); images render only
   when they name an image file of the package itself (served by the files route), otherwise their
   alt text is shown, so a card cannot make the browser fetch from anywhere else;
2. nh3 (ammonia) sanitises the result against an allow-list of tags and attributes, keeps only
   `http`, `https` and relative URLs, and gives every link `rel="nofollow noopener"`.

Either layer alone would stop a script; both run, so a bug in one is not a hole.
"""
from __future__ import annotations

from pathlib import Path

import nh3
from jinja2 import Environment, FileSystemLoader
from markdown_it import MarkdownIt

TEMPLATES = Path(__file__).parent / "templates"
IMAGE_TYPES = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
# what each image kind's bytes start with: a file named .png that is not a PNG is not served
MAGIC = {"image/png": (b"\x89PNG\r\n\x1a\n",), "image/gif": (b"GIF87a", b"GIF89a"), "image/jpeg": (b"\xff\xd8\xff",)}
CARD_MAX_CHARS = 200_000  # a card longer than this is cut (the whole file stays in the archive)
CARD_TAGS = {"p", "h1", "h2", "h3", "h4", "h5", "h6", "ul", "ol", "li", "a", "em", "strong", "code", "pre",
             "blockquote", "hr", "br", "table", "thead", "tbody", "tr", "th", "td", "img", "del"}
CARD_ATTRIBUTES = {"a": {"href", "title"}, "img": {"src", "alt", "title"}, "ol": {"start"}}


def environment() -> Environment:
    env = Environment(loader=FileSystemLoader(TEMPLATES), autoescape=True, trim_blocks=True, lstrip_blocks=True)
    env.filters["size"] = human_size
    env.filters["number"] = number
    return env


def human_size(size: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:,} {unit}" if unit == "bytes" else f"{size:.1f} {unit}"
        size /= 1024
    return str(size)


def number(value) -> str:
    """A port bound or metric, short: 6.283185 -> 6.283, 40.0 -> 40."""
    if isinstance(value, tuple) and len(value) == 2:  # a range: (low, high)
        return f"{number(value[0])} … {number(value[1])}"
    if isinstance(value, list):
        shown = ", ".join(number(v) for v in value[:8])
        return f"[{shown}{', …' if len(value) > 8 else ''}]"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def is_image(data: bytes, kind: str) -> bool:
    return data.startswith(MAGIC[kind])


def card_html(markdown: str, image_url) -> str:
    """The card as safe HTML; `image_url(src)` is the URL of a package image, or None for any other."""
    parser = MarkdownIt("commonmark", {"html": False}).enable(["table", "strikethrough"])
    default_image = parser.renderer.rules["image"]

    def image(renderer, tokens, idx, options, env):
        token = tokens[idx]
        url = image_url(token.attrGet("src") or "")
        if url is None:  # not a file of this package: no request leaves for it, the words stay
            return renderer.renderInline(token.children or [], options, env)
        token.attrSet("src", url)
        return default_image(tokens, idx, options, env)

    parser.add_render_rule("image", image)
    rendered = parser.render(markdown[:CARD_MAX_CHARS])
    return nh3.clean(rendered, tags=CARD_TAGS, attributes=CARD_ATTRIBUTES, url_schemes={"http", "https"},
                     link_rel="nofollow noopener", strip_comments=True)


def swagger_folder() -> Path | None:
    """Swagger UI's assets as the `swagger-ui-bundle` package ships them; None where it is missing
    (then /docs says so, and /openapi.json is still there)."""
    try:
        from swagger_ui_bundle import swagger_ui_path
    except ImportError:
        return None
    return Path(str(swagger_ui_path))
