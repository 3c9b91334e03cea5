"""Text that a model, a results file or a page user wrote, made safe for viser's HTML and markdown.

viser renders markdown with raw HTML enabled, so an answer holding `<iframe srcdoc=...>` would
run script in every page that shows it, and `![](http://...)` would make the browser fetch a
URL of the author's choosing. Model text keeps its markdown emphasis, lists and tables; tags,
entities and link or image syntax come out as the characters they are.
"""
from __future__ import annotations

import html

_MARKDOWN_LINK_CHARS = str.maketrans({"[": "&#91;", "]": "&#93;"})


def as_html(text: object) -> str:
    """Plain text inside HTML (tags and entities shown, not interpreted)."""
    return html.escape(str(text), quote=True)


def as_markdown(text: object) -> str:
    """Markdown whose HTML, links and images are shown as text."""
    return as_html(text).translate(_MARKDOWN_LINK_CHARS)
