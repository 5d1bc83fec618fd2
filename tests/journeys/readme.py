"""The README's quick start as commands: the fenced ``bash`` blocks under its ``## Quick start`` heading."""

from __future__ import annotations

import re

HEADING = "Quick start"
_FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)")


def section(markdown: str, heading: str = HEADING) -> str:
    """The text under the level-2 ``heading`` up to the next heading of level 1 or 2 (ValueError when absent)."""
    lines = markdown.splitlines()
    start = None
    fence = ""
    for i, line in enumerate(lines):
        m = _FENCE.match(line)
        if m and not fence:
            fence = m.group(2)
            continue
        if fence:  # a heading-like line inside a code block is code
            if m and m.group(2)[0] == fence[0] and len(m.group(2)) >= len(fence) and not m.group(3):
                fence = ""
            continue
        if re.match(r"^#{1,2}\s", line):
            if start is not None:
                return "\n".join(lines[start:i])
            if re.match(rf"^##\s+{re.escape(heading)}\s*#*\s*$", line):
                start = i + 1
    if start is None:
        raise ValueError(f"no '## {heading}' heading")
    return "\n".join(lines[start:])


def bash_blocks(text: str) -> list[str]:
    """The bodies of the fenced code blocks of ``text`` whose info string is ``bash``, ``sh`` or ``shell``."""
    blocks: list[str] = []
    body: list[str] | None = None
    fence = ""
    lang = ""
    for line in text.splitlines():
        m = _FENCE.match(line)
        if body is None:
            if m:
                fence, lang, body = m.group(2), m.group(3).lower(), []
            continue
        if m and m.group(2)[0] == fence[0] and len(m.group(2)) >= len(fence) and not m.group(3):
            if lang in ("bash", "sh", "shell", "console"):
                blocks.append("\n".join(body))
            body = None
            continue
        body.append(line)
    return blocks


def strip_comment(line: str) -> str:
    """``line`` without a shell comment: a ``#`` that starts a word outside quotes, and what follows it."""
    quote = None
    escaped = False
    word_start = True  # at the start of the line or after unquoted, unescaped white space
    for i, ch in enumerate(line):
        if escaped:
            escaped, word_start = False, False
        elif ch == "\\" and quote != "'":
            escaped, word_start = True, False
        elif quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote, word_start = ch, False
        elif ch == "#" and word_start:
            return line[:i].rstrip()
        else:
            word_start = ch.isspace()
    return line.rstrip()


def commands(block: str) -> list[str]:
    """The commands of one bash block: comment lines and trailing comments dropped, ``\\`` continuations joined, a
    ``$ `` prompt removed."""
    out: list[str] = []
    pending = ""
    for raw in block.splitlines():
        line = strip_comment(raw).strip()
        if line.startswith("$ "):
            line = line[2:]
        if pending:
            line = pending + " " + line
            pending = ""
        if line.endswith("\\"):
            pending = line[:-1].rstrip()
            continue
        if line:
            out.append(line)
    if pending:
        out.append(pending)
    return out


def quick_start(markdown: str) -> list[str]:
    """Every command of the quick start's bash blocks, in order."""
    return [c for block in bash_blocks(section(markdown)) for c in commands(block)]
