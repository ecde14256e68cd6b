"""The one way text from a file reaches the page: markdown without raw HTML, or plain text.

viser 1.1.1 renders markdown with raw HTML and no sanitiser (its ``rehypeRawDom``), so a
lesson step that says ``<iframe srcdoc="<script>…">`` would run script in the dashboard's
origin. Every text that comes from a file (a preset or lesson file, a sweep's manifest and
results) goes through this module before it is put into a markdown element:

- :func:`markdown` keeps the text's markdown (emphasis, lists, headings, http(s) and relative
  links) but no HTML: ``&``, ``<`` and ``>`` become entities everywhere, so they read as
  themselves; a code span becomes a ``<code>`` element this module writes around
  :func:`plain` text, so ``a < b`` in backticks also reads as written. A link or image whose URL
  has any scheme but ``http`` or ``https`` (``javascript:``, ``data:``, ``vbscript:`` …) loses
  its link: its brackets are escaped, so it reads as the literal text ``[text](url)``. An
  image keeps its picture only with an ``http(s)://`` URL: viser reads any other image path
  from the server's disk (``![x](/home/me/photo.png)`` would put that file in the page),
  so a relative or absolute path reads as text too.
- :func:`plain` shows a text exactly as it is, nothing in it read as markdown or HTML (a
  title, a sweep table's cell or column name, a swept key): every ASCII punctuation mark is
  backslash-escaped and line breaks become spaces.

(Texts shown in an HTML element are escaped with :func:`html.escape` where they are built;
notifications and dropdown options are text in viser's page, never markup.)
"""

from __future__ import annotations

import html
import re

#: ASCII punctuation: what a backslash can escape in CommonMark.
_PUNCT = re.compile(r"([!-/:-@\[-`{-~])")
#: A code span on one line: a run of backticks, text, the same run.
_CODE = re.compile(r"(?<!`)(`+)(?!`)(.+?)(?<!`)\1(?!`)")
#: ``](destination`` of an inline link or image (after ``&<>`` are entities).
_INLINE_LINK = re.compile(r"\]\(\s*([^\s)]*)")
#: A link reference definition ``[label]: destination`` at the start of a line.
_REFERENCE = re.compile(r"^( {0,3})\[([^\]\n]*)\]:[ \t]*(\S*)", re.M)
_SCHEME = re.compile(r"\A([A-Za-z][A-Za-z0-9+.\-]*):")
_SAFE_SCHEMES = ("http", "https")
#: viser's own image pattern (``_parse_markdown`` in viser/_gui_handles.py): it reads a
#: matching image path that is not ``http…`` or ``data:`` from the server's disk.
_VISER_IMAGE = re.compile(r"\!\[([^]]*)\]\(([^]]*)\)")


def safe_url(url: str) -> bool:
    """True for a relative URL or an ``http``/``https`` one (after markdown's backslash
    escapes and entity references are undone, and control characters dropped)."""
    text = html.unescape(re.sub(r"\\(.)", r"\1", url))
    text = "".join(ch for ch in text if ch.isprintable() and not ch.isspace())
    match = _SCHEME.match(text)
    return match is None or match.group(1).lower() in _SAFE_SCHEMES


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _neutralise_links(text: str) -> str:
    """Escape the brackets of every link or image whose URL is not :func:`safe_url`."""
    def inline(match: re.Match[str]) -> str:
        return match.group(0) if safe_url(match.group(1)) else "\\]\\(" + match.group(0)[2:]

    def reference(match: re.Match[str]) -> str:
        if safe_url(match.group(3)):
            return match.group(0)
        return f"{match.group(1)}\\[{match.group(2)}\\]:{match.group(0).split(':', 1)[1]}"

    return _REFERENCE.sub(reference, _INLINE_LINK.sub(inline, text))


def _neutralise_images(text: str) -> str:
    """Escape every image viser would look at whose URL is not ``http(s)://``."""
    def image(match: re.Match[str]) -> str:
        url = match.group(2).strip()
        if url.lower().startswith(("http://", "https://")) and safe_url(url):
            return match.group(0)
        return f"!\\[{match.group(1)}\\]\\({match.group(2)})"

    return _VISER_IMAGE.sub(image, text)


def markdown(text: str) -> str:
    """``text`` (markdown from a file) with no raw HTML and no unsafe link (module docstring)."""
    parts: list[str] = []
    for line in str(text).split("\n"):
        pieces: list[str] = []
        last = 0
        for match in _CODE.finditer(line):
            pieces.append(_neutralise_links(_escape(line[last:match.start()])))
            pieces.append(code(match.group(2).strip()))
            last = match.end()
        pieces.append(_neutralise_links(_escape(line[last:])))
        parts.append("".join(pieces))
    return _neutralise_images("\n".join(parts))


def code(text: object) -> str:
    """``text`` as inline code: a ``<code>`` element around :func:`plain` text."""
    return f"<code>{plain(text)}</code>"


def plain(text: object) -> str:
    """``str(text)`` shown literally in markdown: nothing in it is markup (module docstring)."""
    flat = " ".join(str(text).splitlines())
    return _PUNCT.sub(r"\\\1", flat)
