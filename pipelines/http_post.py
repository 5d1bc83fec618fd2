"""The one JSON POST the service clients share (the VLM judge, the texture-binding service).

Each client keeps its own retry policy; what they share is the request itself: JSON body, optional bearer
key, a deadline for the whole exchange, no redirects, and a reply read with a size bound, so a hostile or
broken service can neither make us buffer without limit, nor hold a request past its deadline, nor send the
key to another host.
"""

from __future__ import annotations

import http.client
import io
import socket
import ssl
import threading
import time
import urllib.error
import urllib.parse
import urllib.request


class ReplyTooLarge(ValueError):
    """A service replied with more bytes than the client accepts."""


def json_headers(api_key: str | None) -> dict[str, str]:
    """``Content-Type: application/json``, plus ``Authorization: Bearer`` when there is a key."""
    headers = {"Content-Type": "application/json"}
    if api_key:
        headers["Authorization"] = f"Bearer {api_key}"
    return headers


def post(url: str, data: bytes, headers: dict[str, str], timeout_s: float, max_bytes: int) -> bytes:
    """POST ``data`` and return the reply body.

    ``timeout_s`` is a deadline for the whole exchange (connect, send, status line, headers and body): a
    server that sends a byte at a time, or one header line at a time, is cut at the deadline with
    ``TimeoutError``. Redirects are never followed (a 3xx is an ``HTTPError``), so the ``Authorization``
    header goes only to ``url``'s host. A status of 300 or more raises ``urllib.error.HTTPError`` (its body
    cut at 4 KB), a body past ``max_bytes`` :class:`ReplyTooLarge`; connection errors pass through, all for
    the caller's retry policy. The proxies of the environment (``$https_proxy``, ``$http_proxy``,
    ``$no_proxy``) are used as urllib uses them.
    """
    parts = urllib.parse.urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"{url!r} is not an http(s) URL")
    deadline = time.monotonic() + timeout_s
    path = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
    proxy = urllib.request.getproxies().get(parts.scheme)
    if proxy and urllib.request.proxy_bypass(parts.hostname):
        proxy = None
    via = urllib.parse.urlsplit(proxy if "://" in proxy else f"http://{proxy}") if proxy else None
    host, port = (via.hostname, via.port or 80) if via else (parts.hostname, parts.port)
    if parts.scheme == "https":
        conn: http.client.HTTPConnection = http.client.HTTPSConnection(
            host, port, timeout=timeout_s, context=ssl.create_default_context()
        )
        if via:  # the proxy ($https_proxy) carries a tunnel: the key travels inside TLS to the service only
            conn.set_tunnel(parts.hostname, parts.port or 443)
    else:
        conn = http.client.HTTPConnection(host, port, timeout=timeout_s)
        if via:  # an $http_proxy is sent the absolute URL
            path = url
    expired = threading.Event()

    def cut() -> None:  # wakes a read blocked on a server that trickles bytes
        expired.set()
        sock = conn.sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    timer = threading.Timer(timeout_s, cut)
    timer.daemon = True
    timer.start()
    try:
        try:
            conn.request("POST", path, body=data, headers=headers)
            resp = conn.getresponse()
            if resp.status >= 300:
                detail = resp.read(4096)
                raise urllib.error.HTTPError(url, resp.status, resp.reason, resp.headers, io.BytesIO(detail))
            chunks: list[bytes] = []
            got = 0
            while got <= max_bytes:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no complete reply from {url} within {timeout_s} s")
                if conn.sock is not None:
                    conn.sock.settimeout(left)
                chunk = resp.read1(min(65536, max_bytes + 1 - got))
                if not chunk:
                    if resp.length:  # the server closed before the length it announced
                        raise ConnectionError(f"reply from {url} ended {resp.length} bytes short of its length")
                    break
                chunks.append(chunk)
                got += len(chunk)
        except (OSError, http.client.HTTPException) as e:
            if expired.is_set() and not isinstance(e, urllib.error.HTTPError):
                raise TimeoutError(f"no complete reply from {url} within {timeout_s} s") from None
            if isinstance(e, http.client.HTTPException):
                raise ConnectionError(f"bad reply from {url}: {type(e).__name__}: {e}") from None
            raise
    finally:
        timer.cancel()
        conn.close()
    if got > max_bytes:
        raise ReplyTooLarge(f"reply larger than {max_bytes} bytes")
    return b"".join(chunks)
