"""The one JSON POST the service clients share (the VLM judge, the texture-binding service).

Each client keeps its own retry policy; what they share is the request itself: JSON body, optional bearer
key, a timeout, and a reply read with a size bound so a hostile or broken service cannot make us buffer
without limit.
"""

from __future__ import annotations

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
    """POST ``data`` and return the reply body; :class:`ReplyTooLarge` past ``max_bytes``; urllib's errors
    (``HTTPError``, ``URLError``, timeouts) pass through for the caller's retry policy."""
    req = urllib.request.Request(url, data=data, headers=headers, method="POST")
    with urllib.request.urlopen(req, timeout=timeout_s) as resp:
        payload = resp.read(max_bytes + 1)
    if len(payload) > max_bytes:
        raise ReplyTooLarge(f"reply larger than {max_bytes} bytes")
    return payload
