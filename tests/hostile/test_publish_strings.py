"""``mobjaverse publish`` with hostile strings from the assets (licences, source formats) and in the dataset's
name: table pipes, newlines, ``---`` rules, quotes, HTML, ``javascript:`` links, headings. The card and
``LICENSE.md`` are rendered by a Markdown renderer (markdown-it, raw HTML enabled as on a permissive site) and
each string must come out as the text of its one table cell; the YAML header must parse to the same name."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml

from mobjaverse import synthetic
from mobjaverse.cli import main
from mobjaverse.records import clip_to_row
from mobjaverse.shards import ShardWriter

markdown_it = pytest.importorskip("markdown_it", reason="the card is checked with a Markdown renderer")

HOSTILE = [
    "MIT | <img src=x onerror=alert(1)>",
    "CC0\n# Owned\n---\nlicense: mit",
    "\"quoted\" 'single' & <b>bold</b>",
    "[click](javascript:alert(1)) <javascript:alert(2)> ![i](javascript:x)",
    "*em* _u_ `code` ~~gone~~ \\| back\\slash",
    "<script>alert(3)</script>\r\n<!-- c -->",
]
NAME = 'Evil "name"\n---\nlicense: mit\n# <h1>x</h1> | [a](javascript:b)'


class Tables(HTMLParser):
    """The rendered page's tables (rows of cell texts) and every tag and attribute it holds."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tables: list[list[list[str]]] = []
        self.tags: list[tuple[str, dict]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _render(text: str) -> Tables:
    md = markdown_it.MarkdownIt("commonmark", {"html": True}).enable("table").enable("strikethrough")
    page = Tables()
    page.feed(md.render(text))
    return page


def _curated(root: Path) -> None:
    with ShardWriter(root, "clips") as w:
        for i in range(2 * len(HOSTILE)):
            c = synthetic.make_clip(i, num_joints=4, num_frames=10)
            lic = HOSTILE[i % len(HOSTILE)]
            fmt = "glb" if i < len(HOSTILE) else "x|<i>fmt</i>"
            prov = type(c.provenance)(f"src/{i}.glb", c.provenance.sha256, fmt, lic, 30.0)
            w.write(clip_to_row(c.replace(provenance=prov, meta_update={"split": "train"})))


def test_hostile_strings_are_text_in_the_card_and_licence_file(tmp_path):
    _curated(tmp_path / "cur")
    out = tmp_path / "pub"
    assert main(["publish", str(tmp_path / "cur"), "--out", str(out), "--name", NAME, "-q"]) == 0
    text = (out / "README.md").read_text()
    head_text, body = text[4:].split("\n---\n", 1)
    head = yaml.safe_load(head_text)
    assert head["pretty_name"] == NAME and head["license"] == "other"  # the name stays one YAML string
    assert set(head) >= {"pretty_name", "license", "configs"} and "Owned" not in head_text.replace(r"\n", " ")

    for doc in (body, (out / "LICENSE.md").read_text()):
        page = _render(doc)
        tags = [t for t, _ in page.tags]
        assert tags.count("h1") == 1 and not set(tags) & {"img", "script", "b", "i", "del", "hr"}, tags
        assert not [a for t, a in page.tags if any("javascript" in str(v).lower() for v in a.values())]
        licence_tables = [t for t in page.tables if t and t[0][:2] == ["licence", "clips"]]
        assert len(licence_tables) == 1
        rows = licence_tables[0][1:]
        assert all(len(r) == 4 for r in rows), rows  # no string opened another cell
        assert sorted(r[0] for r in rows) == sorted(" ".join(s.split()) for s in HOSTILE)
        assert all("x|<i>fmt</i>: 1" in r[3] and "glb: 1" in r[3] for r in rows), rows
