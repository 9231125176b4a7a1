"""The page: the template with the script, the style and the data inlined."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from ..files import atomic_write_text

#: No request of any kind leaves the page: scripts and styles are inline, images are drawn.
CSP = (
    "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
    "img-src data: blob:; base-uri 'none'; form-action 'none'"
)


def _static(name: str) -> str:
    return resources.files("fieldplan.viewer").joinpath("static", name).read_text("utf-8")


def _script_safe(text: str) -> str:
    """Text that cannot end the ``<script>`` element it sits in."""
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def build_html(data: dict[str, Any]) -> str:
    """The whole page for the document of :func:`~fieldplan.viewer.data.view_data`."""
    title = f"fieldplan view: {data['meta']['name']}"
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False)
    page = _static("page.html")
    for key, value in (
        ("{{CSP}}", CSP),
        ("{{TITLE}}", _html_escape(title)),
        ("{{STYLE}}", _static("viewer.css").replace("</", "<\\/")),
        ("{{DATA}}", _script_safe(payload)),
        ("{{SCRIPT}}", _script_safe(_static("viewer.js"))),
    ):
        page = page.replace(key, value, 1)
    return page


def _html_escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")


def write_view(path: str | Path, data: dict[str, Any]) -> int:
    """Write the page to ``path`` atomically; returns its size in bytes."""
    html = build_html(data)
    atomic_write_text(path, html)
    return len(html.encode("utf-8"))
