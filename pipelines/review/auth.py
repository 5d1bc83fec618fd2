"""Who may review: a name on 127.0.0.1, a shared token or per-reviewer passwords on any other address.

Passwords are stored as scrypt hashes, one ``name:scrypt$n$r$p$salt$hash`` line per reviewer; make a
line with ``python -m mobjaverse_pipelines.review.auth NAME`` (asks for the password).
"""

from __future__ import annotations

import getpass
import hashlib
import hmac
import ipaddress
import re
import secrets
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: matched whole (fullmatch): ``$`` would also accept a trailing newline, a second reviewer named like the first
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._@-]{0,39}")
_N, _R, _P = 2**14, 8, 1


def valid_name(name: object) -> bool:
    return isinstance(name, str) and NAME_RE.fullmatch(name) is not None


def hash_password(password: str, salt: bytes | None = None) -> str:
    salt = salt or secrets.token_bytes(16)
    h = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=_N, r=_R, p=_P, dklen=32)
    return f"scrypt${_N}${_R}${_P}${salt.hex()}${h.hex()}"


def verify_password(password: str, stored: str) -> bool:
    try:
        kind, n, r, p, salt, h = stored.split("$")
        if kind != "scrypt":
            return False
        got = hashlib.scrypt(
            password.encode("utf-8"), salt=bytes.fromhex(salt), n=int(n), r=int(r), p=int(p), dklen=len(h) // 2
        )
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got.hex(), h)


def load_passwords(path: str | Path) -> dict[str, str]:
    """``name -> hash`` from a password file; ValueError naming the file and line on a bad line."""
    path = Path(path)
    out: dict[str, str] = {}
    for k, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, stored = line.partition(":")
        if not sep or not valid_name(name) or not stored.startswith("scrypt$"):
            raise ValueError(
                f"{path}:{k}: expected 'name:scrypt$...' (make one with python -m mobjaverse_pipelines.review.auth)"
            )
        out[name] = stored
    if not out:
        raise ValueError(f"{path}: no reviewer in the password file")
    return out


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class Auth:
    """How sign-in is checked. ``mode``: ``name`` (loopback only), ``token`` or ``passwords``."""

    mode: str = "name"
    token: str | None = None
    passwords: dict[str, str] = field(default_factory=dict)

    @classmethod
    def make(cls, token: str | None = None, passwords: str | Path | None = None) -> Auth:
        if token and passwords:
            raise ValueError("give a token or a password file, not both")
        if passwords:
            return cls("passwords", passwords=load_passwords(passwords))
        if token:
            if len(token) < 16:
                raise ValueError("the review token must have at least 16 characters")
            return cls("token", token=token)
        return cls()

    def check_bind(self, host: str) -> None:
        """Refuse a non-loopback address without a token or passwords."""
        if not is_loopback(host) and self.mode == "name":
            raise ValueError(
                f"binding {host} exposes the review app beyond this machine: give --token-file or "
                f"--passwords (or bind 127.0.0.1)"
            )

    def check(self, name: str, secret: str | None) -> bool:
        if not valid_name(name):
            return False
        if self.mode == "name":
            return True
        secret = secret if isinstance(secret, str) else ""
        if self.mode == "token":
            return hmac.compare_digest(secret.encode("utf-8"), (self.token or "").encode("utf-8"))
        stored = self.passwords.get(name)
        if stored is None:
            verify_password(secret, hash_password("x"))  # same work for unknown names
            return False
        return verify_password(secret, stored)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not valid_name(args[0]):
        sys.stderr.write("usage: python -m mobjaverse_pipelines.review.auth NAME   (prints a password-file line)\n")
        return 2
    pw = getpass.getpass(f"password for {args[0]}: ")
    if len(pw) < 8:
        sys.stderr.write("a password needs at least 8 characters\n")
        return 2
    sys.stdout.write(f"{args[0]}:{hash_password(pw)}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
