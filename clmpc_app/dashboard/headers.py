"""Security headers on every HTTP response: a Content-Security-Policy and X-Frame-Options.

``frame-ancestors 'self'`` and ``X-Frame-Options: SAMEORIGIN`` keep another site from showing
the dashboard in a frame (clickjacking: a page that lays its own buttons over the
dashboard's). The rest of the policy fits viser 1.1.1's page and nothing more:

- scripts: the one inline bootstrap script of viser's ``index.html`` and the application
  module it unpacks and inserts, each allowed by its SHA-256 (computed here from the page
  viser serves), plus ``'wasm-unsafe-eval'`` for the WebAssembly it instantiates (its zstd
  decoder) and ``'unsafe-eval'`` for the emscripten glue it bundles, which builds its
  functions with ``Function()`` (without it the page throws at load). No other inline
  script runs, so markup that slipped into a text (``<iframe srcdoc="<script>…">``, an
  ``onerror`` attribute) cannot run script either;
- styles: ``'self' 'unsafe-inline'`` (Mantine writes style attributes and a ``<style>``);
- images, fonts: ``'self' data: blob:``; workers: ``'self' blob:``; connections: ``'self'``
  (the websocket to this server), ``data:`` and ``blob:`` (the page fetches its own embedded
  WebAssembly and textures from ``data:`` URLs);
- everything else: ``'self'`` only, no outside origin, no plugins (``object-src 'none'``),
  ``base-uri 'none'``, ``form-action 'none'``.

If the page cannot be read (another viser build), the policy falls back to
``script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval'``: the frame
protection and the other directives stay.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import html
import re
from pathlib import Path
from typing import Any

import viser

#: Where viser serves its page from.
INDEX = Path(viser.__file__).parent / "client" / "build" / "index.html"
_SCRIPT = re.compile(r"<script([^>]*)>(.*?)</script>", re.S)
_DATA = re.compile(r'data-(\w+)="([^"]*)"')
#: The alphabet of the bootstrap's base-88 payload (``de()`` in viser's index.html).
_B88 = ("!#$%()*+,-./0123456789:;=?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_"
        "abcdefghijklmnopqrstuvwxyz{|}~")


def _sha256(text: str) -> str:
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return f"'sha256-{base64.b64encode(digest).decode()}'"


def _base88(text: str) -> bytes:
    """Decode the bootstrap's payload exactly as its ``de()`` does."""
    value_of = {c: i for i, c in enumerate(_B88)}
    whole, rest = divmod(len(text), 5)
    out = bytearray()
    for i in range(0, whole * 5, 5):
        v = 0
        for ch in text[i:i + 5]:
            v = v * 88 + value_of[ch]
        out += (v & 0xFFFFFFFF).to_bytes(4, "big")
    if rest:
        v = 0
        for ch in text[whole * 5:]:
            v = v * 88 + value_of[ch]
        out += (v % (256 ** (rest - 1))).to_bytes(rest - 1, "big")
    return bytes(out)


def script_hashes(page: str) -> tuple[str, ...]:
    """CSP hash sources of the page's inline scripts and of the module its bootstrap inserts.

    Raises
    ------
    ValueError
        If the page does not have the expected shape.
    """
    import zstandard

    hashes: list[str] = []
    for attrs, body in _SCRIPT.findall(page):
        hashes.append(_sha256(body))
        data = {k: html.unescape(v) for k, v in _DATA.findall(attrs)}
        if "p" in data:
            size = int(data.get("ss", 0)) + int(data.get("cs", 0))
            unpacked = zstandard.ZstdDecompressor().decompress(_base88(data["p"]),
                                                               max_output_size=size)
            code = unpacked[int(data.get("ss", 0)):]
            if code:
                hashes.append(_sha256(code.decode("utf-8", errors="replace")))
    if not hashes:
        raise ValueError("no inline script in viser's page")
    return tuple(hashes)


@functools.lru_cache(maxsize=1)
def content_security_policy() -> str:
    """The dashboard's Content-Security-Policy (module docstring)."""
    try:
        scripts = " ".join(script_hashes(INDEX.read_text(encoding="utf-8")))
    except (OSError, ValueError, ImportError, UnicodeDecodeError):
        scripts = "'unsafe-inline'"
    return "; ".join((
        "default-src 'self'",
        f"script-src 'self' {scripts} 'unsafe-eval' 'wasm-unsafe-eval'",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        "font-src 'self' data:",
        "worker-src 'self' blob:",
        "connect-src 'self' data: blob:",
        "object-src 'none'",
        "base-uri 'none'",
        "form-action 'none'",
        "frame-ancestors 'self'",
    ))


def security_headers() -> dict[str, str]:
    """The headers sent with every HTTP response of the dashboard."""
    return {"Content-Security-Policy": content_security_policy(),
            "X-Frame-Options": "SAMEORIGIN",
            "X-Content-Type-Options": "nosniff",
            "Referrer-Policy": "no-referrer"}


def add_security_headers(connection: Any, request: Any, response: Any) -> None:
    """websockets' ``process_response``: set :func:`security_headers` on ``response``."""
    for name, value in security_headers().items():
        response.headers[name] = value
