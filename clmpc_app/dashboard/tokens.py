"""Classroom access tokens: who may load a page or open a websocket (``clmpc serve --classroom``).

Each server of a class (the teacher's, the students', each private run) accepts one secret.
A link carries it as ``?token=…``; the first request with it gets ``303 See Other`` to the
bare address with the token in a cookie (``HttpOnly``, ``SameSite=Strict``, ``Path=/``), so
the token leaves the address bar and the browser history. Every later request, and the
websocket handshake, must carry the cookie: anything else gets ``403`` before viser sees the
request (it runs after the Origin check of :mod:`.guard`, which stays).

Tokens are compared with :func:`hmac.compare_digest` (constant time) and are never written to
the log: a refusal names the path without its query. :func:`load_or_create` keeps a pair in
a file (created ``0600``) so that a restarted class keeps its links.
"""

from __future__ import annotations

import hmac
import json
import os
import secrets
import stat
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from http.cookies import CookieError, SimpleCookie
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

#: Bytes of randomness of a token (``secrets.token_urlsafe``: 43 characters).
TOKEN_BYTES = 32
#: The query parameter a link carries its token in.
QUERY = "token"
#: A token as :func:`secrets.token_urlsafe` writes it (and nothing longer is compared).
_MAX_TOKEN = 200
#: Refusals logged one by one; after that every 100th.
_MAX_LOGGED = 20


def new_token() -> str:
    """A fresh random secret (:data:`TOKEN_BYTES` bytes, URL-safe)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def same(a: str | None, b: str) -> bool:
    """``a == b`` in constant time (False for None or an over-long ``a``)."""
    if a is None or len(a) > _MAX_TOKEN:
        return False
    return hmac.compare_digest(a.encode("utf-8", "replace"), b.encode("utf-8"))


@dataclass(frozen=True)
class ClassTokens:
    """The teacher's and the students' secrets of one class."""

    teacher: str
    student: str


class TokenFileError(ValueError):
    """A ``--token-file`` that cannot be used (one line for the user)."""


def load_or_create(path: Path | None) -> ClassTokens:
    """The class's tokens: new ones, or those kept in ``path`` (created ``0600`` if missing).

    Raises
    ------
    TokenFileError
        If ``path`` exists but is not a regular file of this user that only this user can
        read, or does not hold two tokens.
    """
    if path is None:
        return ClassTokens(new_token(), new_token())
    path = Path(path).expanduser()
    try:
        info = path.lstat()
    except FileNotFoundError:
        tokens = ClassTokens(new_token(), new_token())
        text = json.dumps({"teacher": tokens.teacher, "student": tokens.student}) + "\n"
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except OSError as exc:
            raise TokenFileError(f"cannot create {path}: {exc.strerror or exc}") from None
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        return tokens
    except OSError as exc:
        raise TokenFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise TokenFileError(f"{path} is not a regular file")
    if info.st_mode & 0o077:
        raise TokenFileError(f"{path} may be read by others (mode {stat.S_IMODE(info.st_mode):o});"
                             f" run chmod 600 {path}")
    if hasattr(os, "getuid") and info.st_uid != os.getuid():
        raise TokenFileError(f"{path} belongs to another user")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        teacher, student = data["teacher"], data["student"]
    except (OSError, ValueError, KeyError, TypeError):
        raise TokenFileError(f"{path} does not hold a class's tokens (a JSON object with "
                             "'teacher' and 'student'); remove it to make new ones") from None
    for name, value in (("teacher", teacher), ("student", student)):
        if not isinstance(value, str) or not 16 <= len(value) <= _MAX_TOKEN or \
                not all(c.isalnum() or c in "-_" for c in value):
            raise TokenFileError(f"{path}: the {name} token is not a token of at least 16 "
                                 "URL-safe characters")
    if same(teacher, student):
        raise TokenFileError(f"{path}: the teacher and the student token are the same")
    return ClassTokens(teacher, student)


def cookies(headers: Any) -> dict[str, str]:
    """The cookies of a request's ``Cookie`` headers (a broken one is skipped)."""
    out: dict[str, str] = {}
    for line in headers.get_all("Cookie"):
        jar: SimpleCookie = SimpleCookie()
        try:
            jar.load(line)
        except CookieError:
            continue
        for name, morsel in jar.items():
            out.setdefault(name, morsel.value)
    return out


@dataclass
class AccessCheck:
    """The token check of one server (``process_request`` order: after the Origin check).

    Parameters
    ----------
    token
        The secret this server accepts.
    cookie
        The cookie it is kept in (one name per server: cookies are shared between the ports
        of a host).
    what
        Whose server this is, for the log ("teacher", "student", "private run 3").
    log
        Where refusals are written (one line each, rate-limited; never the token).

    Attributes
    ----------
    refused
        Requests refused so far.
    """

    token: str
    cookie: str
    what: str
    log: Callable[[str], None] = field(default=lambda line: print(line, file=sys.stderr))
    refused: int = 0
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def set_cookie(self) -> str:
        """The ``Set-Cookie`` value that hands the token to the browser."""
        return f"{self.cookie}={self.token}; HttpOnly; SameSite=Strict; Path=/"

    def admits(self, headers: Any) -> bool:
        """True if the request's cookie carries the token."""
        return same(cookies(headers).get(self.cookie), self.token)

    def __call__(self, connection: Any, request: Any, websocket: bool) -> Any:
        """None to let the request through, else the response (303 with the cookie, 403)."""
        parts = urlsplit(request.path)
        query = parse_qs(parts.query, keep_blank_values=True).get(QUERY)
        if query is not None and not websocket:
            if len(query) == 1 and same(query[0], self.token):
                response = connection.respond(HTTPStatus.SEE_OTHER, "303 See Other\n")
                response.headers["Location"] = parts.path or "/"
                response.headers["Set-Cookie"] = self.set_cookie()
                response.headers["Cache-Control"] = "no-store"
                return response
            return self._refuse(connection, parts.path, websocket, "a wrong token in its link")
        if self.admits(request.headers):
            return None
        return self._refuse(connection, parts.path, websocket, "no valid token")

    def _refuse(self, connection: Any, path: str, websocket: bool, why: str) -> Any:
        with self._lock:
            self.refused += 1
            count = self.refused
        if count <= _MAX_LOGGED or count % 100 == 0:
            what = "websocket connection" if websocket else f"HTTP request for {path[:80]}"
            self.log(f"clmpc classroom: refused a {what} to the {self.what} page: {why}; "
                     f"{count} refused so far")
        return connection.respond(HTTPStatus.FORBIDDEN,
                                  "403 Forbidden: open the link you were given\n")


def link(base_url: str, token: str) -> str:
    """``base_url`` with ``?token=…`` (the link printed for the teacher or the students)."""
    return f"{base_url.rstrip('/')}/?{QUERY}={token}"
