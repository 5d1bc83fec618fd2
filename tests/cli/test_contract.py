"""The command-line contract, through the commands (subprocess): bad values are refused before any work with one
``PROG: error:`` line and exit 2; no command is silent about an empty result; a run where every input failed is
not a success. docs/cli.md describes the contract."""

from __future__ import annotations

import pytest

from mobjaverse import __version__
from tests.interface_helpers import run_python


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from mobjaverse.synthetic.defects import make_dataset

    root = tmp_path_factory.mktemp("contract")
    make_dataset(root / "data", num_clips=3, num_joints=6, num_frames=12, seed=3)
    return root / "data"


def _mj(*args: str):
    return run_python(["-m", "mobjaverse.cli", *args])


def _one_line(r, prefix: str, *words: str) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert lines[0].startswith(f"{prefix}: error: "), lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    "option, value",
    [("--size", "0"), ("--views", "0"), ("--frames", "-1")],
)
def test_render_refuses_bad_values_before_rendering(dataset, tmp_path, option, value):
    r = _mj("render", str(dataset), "--out", str(tmp_path / "r"), option, value)
    _one_line(r, "mobjaverse render", option)
    assert not (tmp_path / "r").exists()  # nothing was tried


def test_render_refuses_unknown_clips_before_rendering(dataset, tmp_path):
    r = _mj("render", str(dataset), "--out", str(tmp_path / "r"), "--clips", "nosuch/0000")
    _one_line(r, "mobjaverse", "--clips", "nosuch/0000")
    assert not (tmp_path / "r").exists()


def test_render_and_review_errors_are_one_line_in_the_shared_style(tmp_path):
    _one_line(_mj("render", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r")), "mobjaverse", "nowhere")
    r = _mj("review", str(tmp_path / "nowhere"))
    line = _one_line(r, "mobjaverse", "nowhere")
    assert "ERROR" not in line


def test_version_after_a_subcommand():
    for words in (["info"], ["render"], ["curate"], ["sources", "objaverse-xl"]):
        r = _mj(*words, "--version")
        assert r.returncode == 0 and r.stdout.strip().endswith(__version__), (words, r.stdout, r.stderr)
    r = run_python(["-m", "mobjaverse_pipelines", "run", "--version"])
    assert r.returncode == 0 and r.stdout.strip().endswith(__version__), r.stderr


def test_an_unknown_option_is_named_before_the_missing_command():
    line = _one_line(_mj("--bogus"), "mobjaverse", "--bogus")
    assert "required" not in line
    _one_line(run_python(["-m", "mobjaverse_pipelines", "--bogus"]), "python -m mobjaverse_pipelines", "--bogus")
    _one_line(_mj(), "mobjaverse", "command")  # nothing at all: the command is what is missing


def test_failures_says_when_there_are_none(dataset):
    r = _mj("failures", str(dataset))
    assert r.returncode == 0 and r.stdout.strip() == f"no failures in {dataset}", (r.stdout, r.stderr)
    r = _mj("failures", str(dataset), "--json")
    assert r.returncode == 0 and r.stdout.strip() == "[]"


def test_ingest_where_every_input_failed_is_not_a_success(tmp_path):
    from mobjaverse import synthetic
    from mobjaverse.writers.bvh import write_bvh

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.bvh").write_text("not a bvh\n")
    (bad / "b.glb").write_bytes(b"nope")
    r = _mj("ingest", str(bad), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 1, (r.returncode, r.stderr[-3000:])
    errors = [ln for ln in r.stderr.splitlines() if ": error: " in ln]
    assert len(errors) == 1 and "every input failed" in errors[0] and "mobjaverse failures" in errors[0], r.stderr
    assert "failures" in r.stdout and "parse_error" in r.stdout  # the table is still printed
    write_bvh(synthetic.make_clip(0, num_joints=4, num_frames=6), bad / "good.bvh")
    r = _mj("ingest", str(bad), "--out", str(tmp_path / "o2"), "-q")
    assert r.returncode == 0, r.stderr[-3000:]  # some failed, some landed: the batch succeeded


def test_ingest_help_says_which_reader_takes_collada():
    r = _mj("ingest", "--help")
    text = " ".join(r.stdout.split())
    auto = text[text.index("auto:") : text.index("blender:")]
    assert r.returncode == 0 and "Collada" in auto.split("Blender for")[0], auto
    assert "DAE" not in auto.split("Blender for")[1], auto
