"""The quick-start extractor: the README's bash blocks under ``## Quick start``, as the commands a shell runs."""

from __future__ import annotations

import pytest

from tests.conftest import REPO
from tests.journeys.readme import commands, quick_start, strip_comment

DOC = """# Title

## Two commands

```bash
make demo   # not in the quick start
```

## Quick start

Some words.

```bash
# a comment line
.venv/bin/mobjaverse ingest ../shared/assets --out data   # trailing comment
.venv/bin/mobjaverse info data#not-a-comment

.venv/bin/python -m mobjaverse_pipelines run --input data \\
    --output curated
```

```python
print("not shell")
```

~~~bash
$ .venv/bin/mobjaverse export curated 0 --out 'a # b.glb'  # the quoted hash stays
## not a heading: inside a block
~~~

### A sub-heading stays in the section

```sh
.venv/bin/mobjaverse browse curated --out site
```

## Next section

```bash
.venv/bin/mobjaverse never
```
"""


def test_blocks_comments_continuations_and_prompts():
    assert quick_start(DOC) == [
        ".venv/bin/mobjaverse ingest ../shared/assets --out data",
        ".venv/bin/mobjaverse info data#not-a-comment",
        ".venv/bin/python -m mobjaverse_pipelines run --input data --output curated",
        ".venv/bin/mobjaverse export curated 0 --out 'a # b.glb'",
        ".venv/bin/mobjaverse browse curated --out site",
    ]


def test_comment_rules():
    assert strip_comment("echo a # b") == "echo a"
    assert strip_comment('echo "a # b" # c') == 'echo "a # b"'
    assert strip_comment("echo a\\ #b") == "echo a\\ #b"  # an escaped space keeps the hash in the word
    assert strip_comment("# whole line") == ""
    assert commands("  # indented comment\n\n") == []


def test_a_readme_without_the_heading_is_an_error():
    with pytest.raises(ValueError, match="Quick start"):
        quick_start("# Title\n\n## Usage\n\n```bash\nls\n```\n")


def test_the_readme_has_a_quick_start():
    cmds = quick_start((REPO / "README.md").read_text())
    assert any(c.split()[0].endswith("mobjaverse") and " ingest " in f" {c} " for c in cmds), cmds
