"""What the dashboard accepts from the network: who may connect, and which widget values.

Two checks sit in front of viser 1.1.1, which has neither (docs/dashboard-security.md).
:func:`start_server` also installs the connection guards (:class:`ServerGuards`): the
allow-list of message types and the frame limits (:mod:`.inbound`), the security headers
(:mod:`.headers`), one log line per failed request (:mod:`.wslog`) and the frame decoder's
guard (:mod:`.frames`: a malformed message closes its connection with one log line).

- :class:`OriginPolicy`, applied to every HTTP request and websocket handshake before viser
  sees it: a browser's request carries the ``Origin`` of the page that makes it, and only
  this dashboard's own origin (plus ``--allow-origin`` values) may connect. Any web page the
  user visits could otherwise open ``ws://127.0.0.1:8080`` from the user's browser and get
  the whole state and the controls. The ``Host`` header is checked too (a DNS-rebinding page
  sends its own host name). A refused request gets ``403`` before any state is sent, and is
  logged on stderr. The ``Host`` must be a host and an optional port, nothing else, and a
  repeated ``Host`` (or ``Upgrade``, ``Accept-Encoding``) header gets ``400``, a repeated
  ``Origin`` ``403``.
- :class:`UpdateGuard`, applied to every ``GuiUpdateMessage`` a client sends, before viser
  casts and stores the value: only ``value`` may be set, with the type the widget holds
  (a float slider takes a finite number, an int one an integral number, a checkbox a
  boolean, a dropdown one of its own options, a text box a bounded string, a vector its
  length of finite numbers) and whatever extra check the dashboard registered for the
  widget. A refused value never reaches viser's state, so no other client and no client
  that connects later sees it; the sender is told and its widget is set back.

viser has no hook for either, so this module is the one place that reaches into its private
parts (``ViserServer._websock_server``, the handler table, handle state); :func:`start_server`
refuses to serve if a hook cannot be installed, and the tests check both with real clients.
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import re
import socket
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any
from urllib.parse import urlsplit

import viser
from viser import _messages

from ..core.text import shorten
from .frames import MalformedFrames, closing_on_malformed
from .headers import add_security_headers
from .inbound import MAX_FRAME, MAX_QUEUE, CheckedConnection, RefusedMessages, known_types
from .wslog import FailedRequests, server_logger

#: The hosts that mean "this machine, loopback only".
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: Listening on these means every interface.
WILDCARD_HOSTS = ("", "0.0.0.0", "::")
#: Longest string a text widget accepts from a client (characters).
MAX_TEXT = 100_000
#: Distinct refused origins logged one by one; further ones are only counted.
_MAX_LOGGED = 64


def _shorten(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters with "…" (for messages and the log)."""
    return shorten(repr(value), limit)


def _netloc(host: str, port: int) -> str:
    host = host.lower()
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


#: A host name (letters, digits, ``-``, dots) or an IPv4 address.
_NAME = re.compile(r"\A[a-z0-9](?:[a-z0-9-]{0,61}[a-z0-9])?(?:\.[a-z0-9](?:[a-z0-9-]{0,61}"
                   r"[a-z0-9])?)*\.?\Z")
#: A ``Host`` header: a name or ``[IPv6]``, then an optional ``:port``, nothing else.
_HOST_HEADER = re.compile(r"\A(?P<name>[A-Za-z0-9.-]+|\[[0-9A-Fa-f:.]+\])(?::(?P<port>\d{1,5}))?"
                          r"\Z")


def _valid_hostname(name: str) -> bool:
    """A DNS name, an IPv4 address or an IPv6 address (without brackets)."""
    if ":" in name:
        with contextlib.suppress(ValueError):
            return ipaddress.IPv6Address(name) is not None
        return False
    return len(name) <= 253 and _NAME.match(name) is not None


def parse_origin(text: str) -> str:
    """Normalize an origin given by the user (``--allow-origin``): ``scheme://host:port``.

    Raises
    ------
    ValueError
        If ``text`` is not an ``http`` or ``https`` origin without path, query or user, with
        a host name or address (no wildcard such as ``*``) and a port from 1 to 65535.
    """
    parts = urlsplit(text.strip())
    try:
        port = parts.port
    except ValueError:
        port = -1
    if parts.scheme not in ("http", "https") or not parts.hostname or port == -1 or \
            parts.path not in ("", "/") or parts.query or parts.fragment or \
            parts.username is not None or "@" in parts.netloc:
        raise ValueError(f"{_shorten(text)} is not an origin; expected e.g. "
                         "http://myhost:8080 or https://proxy.example")
    if not _valid_hostname(parts.hostname):
        raise ValueError(f"{_shorten(text)} is not an origin: {_shorten(parts.hostname)} is "
                         "not a host name or address (there is no wildcard: give each "
                         "origin)")
    if port == 0:
        raise ValueError(f"{_shorten(text)} is not an origin: port 0 is no port a browser "
                         "can use (give 1-65535, or none for the scheme's default)")
    default = 443 if parts.scheme == "https" else 80
    return f"{parts.scheme}://{_netloc(parts.hostname, port if port is not None else default)}"


@dataclass
class OriginPolicy:
    """Which ``Origin`` and ``Host`` headers the dashboard accepts.

    Parameters
    ----------
    host
        The address the server listens on.
    allow
        Extra origins (``--allow-origin``), e.g. ``https://proxy.example``.
    log
        Where refusals are written (one line each; stderr by default).

    Attributes
    ----------
    port
        The port the server listens on; None until it is known, and then every request is
        refused (the policy fails closed).
    refused
        Requests refused so far.
    """

    host: str
    allow: Iterable[str] = ()
    log: Callable[[str], None] = field(default=lambda line: print(line, file=sys.stderr))
    port: int | None = None
    refused: int = 0
    _extra: tuple[str, ...] = field(init=False, default=())
    _logged: set[str] = field(init=False, default_factory=set)
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self._extra = tuple(dict.fromkeys(parse_origin(o) for o in self.allow))

    def hostnames(self) -> tuple[str, ...]:
        """Names under which a browser reaches this server as itself."""
        host = self.host.lower().strip("[]")
        if host == "localhost":
            return LOOPBACK_HOSTS
        if host in LOOPBACK_HOSTS:
            return (host, "localhost")
        if host not in WILDCARD_HOSTS:
            return (host,)
        names = [*LOOPBACK_HOSTS, socket.gethostname().lower(), socket.getfqdn().lower()]
        with contextlib.suppress(OSError):
            names += socket.gethostbyname_ex(socket.gethostname())[2]
        return tuple(dict.fromkeys(names))

    def origins(self) -> tuple[str, ...]:
        """Every accepted ``Origin``: this server's own, then the ``--allow-origin`` ones."""
        if self.port is None:
            return self._extra
        own = tuple(f"http://{_netloc(h, self.port)}" for h in self.hostnames())
        return own + self._extra

    def hosts(self) -> tuple[str, ...]:
        """Every accepted ``Host`` header: ``host:port``, or ``host`` for a default port."""
        out: list[str] = []
        for origin in self.origins():
            parts = urlsplit(origin)
            out.append(parts.netloc)
            if parts.port == (443 if parts.scheme == "https" else 80):
                out.append(parts.netloc.rsplit(":", 1)[0])
        return tuple(out)

    def refusal(self, origin: str | None, host: str | None) -> str | None:
        """Why a request with these headers is refused, or None if it is accepted.

        A request without ``Origin`` does not come from a web page (browsers send it on
        every websocket handshake and every cross-origin request) and is accepted if its
        ``Host`` is.
        """
        if self.port is None:
            return "the server is still starting"
        if host is not None and (_normal_host(host) or "") not in self.hosts():
            return f"Host {_shorten(host)} is not this dashboard's"
        if origin is not None:
            try:
                normal = parse_origin(origin)
            except ValueError:
                return f"Origin {_shorten(origin)} is not an origin"
            if normal not in self.origins():
                return f"Origin {_shorten(origin)} is not this dashboard's"
        return None

    def note_repeated(self, header: str, what: str) -> None:
        """Count a request refused for a repeated ``header`` and log it (rate-limited)."""
        self._count_and_log(f"repeated {header}", f"refused a {what}: more than one {header} "
                            "header")

    def _count_and_log(self, key: str, line: str) -> None:
        with self._lock:
            self.refused += 1
            first = key not in self._logged and len(self._logged) < _MAX_LOGGED
            if first:
                self._logged.add(key)
            count = self.refused
        if first or count % 100 == 0:
            self.log(f"clmpc dashboard: {line}; {count} refused so far")

    def check(self, origin: str | None, host: str | None, what: str) -> bool:
        """Apply :meth:`refusal`; log a refusal (rate-limited) and return False for it."""
        reason = self.refusal(origin, host)
        if reason is None:
            return True
        self._count_and_log(f"{origin}|{host}", f"refused a {what}: {reason} (accepted: "
                            f"{', '.join(self.origins())}; add others with --allow-origin)")
        return False


def _normal_host(host: str) -> str | None:
    """``Host`` header in lower case, as ``host:port`` or ``host`` (no port given); None if
    it is not a host and an optional port (``evil@127.0.0.1:8080``, ``127.0.0.1:8080/x``)."""
    match = _HOST_HEADER.match(host.strip())
    if match is None:
        return None
    name, port = match.group("name").lower(), match.group("port")
    if port is None:
        return name
    return _netloc(name.strip("[]"), int(port))


#: Headers a request may carry at most once (a repeated Origin gets 403, the others 400).
_SINGLE = ("Host", "Origin", "Upgrade", "Accept-Encoding")


def _guarded_process_request(policy: OriginPolicy, inner: Callable[..., Any] | None,
                             access: AccessHook | None = None) -> Callable[..., Any]:
    def process_request(connection: Any, request: Any) -> Any:
        headers = request.headers
        upgrade = headers.get_all("Upgrade")
        websocket = bool(upgrade) and upgrade[0].strip().lower() == "websocket"
        path = request.path.split("?", 1)[0]  # a query may hold a classroom token: not logged
        what = "websocket connection" if websocket else f"HTTP request for {path[:80]}"
        repeated = [name for name in _SINGLE if len(headers.get_all(name)) > 1]
        if repeated:  # viser and this check read these with headers.get(), which raises
            policy.note_repeated(repeated[0], what)
            status = HTTPStatus.FORBIDDEN if repeated[0] == "Origin" else \
                HTTPStatus.BAD_REQUEST
            return connection.respond(status, f"{status.value} {status.phrase}: more than "
                                      f"one {repeated[0]} header\n")
        if not policy.check(headers.get("Origin"), headers.get("Host"), what):
            return connection.respond(HTTPStatus.FORBIDDEN,
                                      "403 Forbidden: this origin may not use the dashboard\n")
        if access is not None:  # classroom tokens (.tokens), after the origin check
            response = access(connection, request, websocket)
            if response is not None:
                return response
        return inner(connection, request) if inner is not None else None

    return process_request


_SERVE_LOCK = threading.Lock()
#: A further check of each request (``access(connection, request, websocket)``): None lets
#: it through, a response refuses it (the classroom's tokens, :mod:`.tokens`).
AccessHook = Callable[[Any, Any, bool], Any]


@dataclass
class ServerGuards:
    """The connection-level guards of one server, each counting (and logging) what it refused.

    Attributes
    ----------
    frames
        Connections closed for a message viser cannot read (:mod:`.frames`).
    messages
        Messages of a type the dashboard does not take (:mod:`.inbound`).
    requests
        Connections that sent no complete HTTP request (:mod:`.wslog`).
    access
        A further check of every request after the origin check (:data:`AccessHook`; the
        classroom's tokens), or None.
    allowed
        The message types clients may send (default :data:`~.inbound.ALLOWED`).
    """

    frames: MalformedFrames = field(default_factory=MalformedFrames)
    messages: RefusedMessages = field(default_factory=RefusedMessages)
    requests: FailedRequests = field(default_factory=FailedRequests)
    access: AccessHook | None = None
    allowed: frozenset[str] | None = None


@contextlib.contextmanager
def _origin_checked_serve(policy: OriginPolicy, guards: ServerGuards) -> Iterator[list[bool]]:
    """While active, viser's ``websockets.asyncio.server.serve`` calls get the guards.

    viser starts its websockets server on its own thread inside ``ViserServer()``, passing
    its static-file handler as ``process_request``; the wrapper puts the policy in front of
    it, adds the security headers to every response (:mod:`.headers`), bounds the frames
    (:data:`~.inbound.MAX_FRAME`, :data:`~.inbound.MAX_QUEUE`), logs failed requests in one
    line (:mod:`.wslog`), and wraps viser's connection handler so that only the allowed
    message types reach viser (:mod:`.inbound`) and a malformed message closes its connection
    with one log line (:mod:`.frames`). Yields a list that is non-empty once the wrapper was
    used.
    """
    import websockets.asyncio.server as ws_server

    used: list[bool] = []
    original = ws_server.serve
    known = known_types()

    def checked(handler: Any) -> Any:
        async def with_checked_connection(connection: Any) -> None:
            await handler(CheckedConnection(connection, guards.messages, known,
                                            guards.allowed))

        return with_checked_connection

    def serve(handler: Any, *args: Any, **kwargs: Any) -> Any:
        kwargs["process_request"] = _guarded_process_request(
            policy, kwargs.get("process_request"), guards.access)
        kwargs["process_response"] = add_security_headers
        kwargs["max_size"] = MAX_FRAME
        kwargs["max_queue"] = MAX_QUEUE
        kwargs["logger"] = server_logger(guards.requests)
        used.append(True)
        return original(closing_on_malformed(checked(handler), guards.frames), *args, **kwargs)

    with _SERVE_LOCK:
        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield used
        finally:
            ws_server.serve = original  # type: ignore[misc]


def start_server(policy: OriginPolicy, *, host: str, port: int, label: str,
                 frames: MalformedFrames | None = None,
                 guards: ServerGuards | None = None) -> viser.ViserServer:
    """A :class:`viser.ViserServer` that applies ``policy`` to every request and the
    connection guards (``guards``; ``frames`` replaces its malformed-frame counter).

    Raises
    ------
    RuntimeError
        If the policy cannot be installed (another viser version): nothing is served.
    """
    guards = guards or ServerGuards()
    if frames is not None:
        guards.frames = frames
    with _origin_checked_serve(policy, guards) as used:
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    policy.port = server.get_port()
    if not used:
        server.stop()
        raise RuntimeError(f"cannot install the origin check into viser {viser.__version__}; "
                           "refusing to serve without it")
    return server


# ---------------------------------------------------------------------- widget values
#: An extra check of a widget's incoming value: the reason to refuse it, or None.
ValueCheck = Callable[[Any], str | None]
#: Told about a refused value: ``on_refused(client_id, handle, reason)``.
RefusalCallback = Callable[[int, Any, str], None]


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def type_refusal(current: Any, value: Any, options: tuple[str, ...] | None = None) -> str | None:
    """Why ``value`` cannot replace a widget value ``current`` (same type rules), or None."""
    if isinstance(current, bool):
        ok = isinstance(value, bool)
        want = "true or false"
    elif isinstance(current, int):
        ok = _is_number(value) and float(value).is_integer()
        want = "an integer"
    elif isinstance(current, float):
        ok = _is_number(value)
        want = "a finite number"
    elif isinstance(current, str):
        ok = isinstance(value, str) and len(value) <= MAX_TEXT
        want = f"a string of at most {MAX_TEXT} characters"
        if ok and options is not None and value not in options:
            return f"{_shorten(value)} is not one of the options"
    elif isinstance(current, tuple):
        ok = isinstance(value, list | tuple) and len(value) == len(current) and all(
            type_refusal(c, v) is None for c, v in zip(current, value, strict=True))
        want = f"a list of {len(current)} values like {current!r}"
    else:
        return f"this widget takes no value from a browser ({type(current).__name__})"
    if ok:
        return None
    return f"expected {want}, got {_shorten(value)}"


class UpdateGuard:
    """Checks every ``GuiUpdateMessage`` before viser applies it (module docstring).

    Parameters
    ----------
    server
        The viser server whose incoming GUI updates are guarded.
    on_refused
        Told about each refused value (on viser's event loop: keep it short).
    """

    def __init__(self, server: viser.ViserServer, on_refused: RefusalCallback) -> None:
        self._server = server
        #: Told about each refused value (replaceable: the classroom tells only the sender).
        self.on_refused = on_refused
        self._checks: dict[str, ValueCheck] = {}
        self.refused = 0
        #: Checked before everything else: ``gate(client_id, handle)`` gives the reason a
        #: client may not change this widget at all, or None (the classroom's roles).
        self.gate: Callable[[int, Any], str | None] | None = None
        ws = server._websock_server
        original = server.gui._handle_gui_updates
        handlers = ws._incoming_handlers.get(_messages.GuiUpdateMessage, [])
        if original not in handlers:
            raise RuntimeError(f"cannot guard the GUI updates of viser {viser.__version__}")
        self._original = original

        async def guarded(client_id: int, message: _messages.GuiUpdateMessage) -> None:
            if self._admit(client_id, message):
                await original(client_id, message)

        handlers[handlers.index(original)] = guarded

    def expect(self, handle: Any, check: ValueCheck) -> None:
        """Also apply ``check`` to the values sent to ``handle``."""
        self._checks[handle._impl.uuid] = check

    def _admit(self, client_id: int, message: _messages.GuiUpdateMessage) -> bool:
        handle = self._server.gui._gui_input_handle_from_uuid.get(message.uuid)
        if handle is None:
            return True  # viser ignores it
        updates = message.updates
        gate = self.gate
        gated = gate(client_id, handle) if gate is not None else None
        if gated is not None:
            reason: str | None = gated
        elif not isinstance(updates, dict) or set(updates) != {"value"}:
            reason = "only the value of a widget may be set"
        elif isinstance(handle, viser.GuiButtonGroupHandle):
            reason = None if updates["value"] in handle.options else \
                f"not one of the buttons {', '.join(handle.options)}"
        elif handle._impl.is_button:
            reason = None if updates["value"] is True else "a button takes only a press"
        else:
            options = getattr(handle, "options", None)
            reason = type_refusal(handle.value, updates["value"],
                                  tuple(options) if options is not None else None)
            check = self._checks.get(message.uuid)
            if reason is None and check is not None:
                reason = check(updates["value"])
        if reason is None:
            return True
        self.refused += 1
        if not handle._impl.is_button:  # put the value in use back in the sender's widget
            self._server._websock_server.queue_message(
                _messages.GuiUpdateMessage(message.uuid, {"value": handle.value}))
        self.on_refused(client_id, handle, reason)
        return False
