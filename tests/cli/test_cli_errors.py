"""Every subcommand of the three command lines answers bad input with one line naming it, exit 2, no traceback."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from mobjaverse import __version__
from mobjaverse import cli as mcli

torch = pytest.importorskip("torch")
from mobjaverse_pipelines.__main__ import main as pipelines_main  # noqa: E402
from topocap_model import cli as tcli  # noqa: E402

torch.set_num_threads(1)
PROGS = {"mobjaverse": mcli.main, "pipelines": pipelines_main, "topocap": tcli.main}


def _call(prog: str, argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        rc = PROGS[prog](argv)
    except SystemExit as e:  # argparse's own errors, --help and --version
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def _assert_user_error(prog, argv, capsys, *words):
    rc, out, err = _call(prog, argv, capsys)
    assert rc == 2, (prog, argv, rc, out, err)
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith(("WARNING", "INFO"))]
    assert len(lines) == 1 and "Traceback" not in err and "error" in lines[0], (argv, err)
    for w in words:
        assert w in lines[0], (argv, w, lines[0])


def _subcommands(parser: argparse.ArgumentParser) -> list[str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices)


def _pipelines_parser() -> list[str]:
    from mobjaverse_pipelines.__main__ import build_parser

    return _subcommands(build_parser())


@pytest.fixture(scope="module")
def folders(tmp_path_factory, curated_small):
    root = tmp_path_factory.mktemp("bad")
    (root / "empty").mkdir()
    (root / "file.txt").write_text("x")
    from mobjaverse import synthetic
    from mobjaverse.writers.bvh import write_bvh

    (root / "src").mkdir()
    write_bvh(synthetic.make_clip(0, num_joints=4, num_frames=5), root / "src" / "a.bvh")
    from mobjaverse.synthetic.topologies import write_dataset

    data = root / "tc"
    write_dataset(
        data, clips_per_topology=2, frames=12, seen=((2, 3, 2, 0, 1), (0, 4, 0, 0, 1)), unseen=((4, 3, 1, 1, 1),)
    )
    cfg = root / "tiny.yaml"
    cfg.write_text("model:\n  preset: smoke\ntrain:\n  steps: 1\n  batch_size: 2\n  window: 8\n  warmup: 1\n")
    run = root / "run"
    assert tcli.main(["train", "cvae", "--data", str(data), "--config", str(cfg), "--out", str(run), "-q"]) == 0
    return {
        "root": root,
        "empty": root / "empty",
        "missing": root / "missing",
        "file": root / "file.txt",
        "curated": curated_small,
        "src": root / "src",
        "tc": data,
        "ckpt": run / "final.pt",
    }


def cases(f: dict) -> list[tuple[str, list[str], tuple[str, ...]]]:
    miss, empty, cur, tc, ck = (str(f[k]) for k in ("missing", "empty", "curated", "tc", "ckpt"))
    out, src = str(f["root"] / "out"), str(f["src"])
    return [
        ("mobjaverse", ["ingest", src, "--out", out, "--fps", "0"], ("--fps", "positive")),
        ("mobjaverse", ["ingest", src, "--out", out, "--fps", "-30"], ("--fps",)),
        ("mobjaverse", ["ingest", src, "--out", out, "--fps", "fast"], ("--fps",)),
        ("mobjaverse", ["ingest", src, "--out", out, "--workers", "0"], ("--workers",)),
        ("mobjaverse", ["ingest", miss, "--out", out], ("missing",)),
        ("mobjaverse", ["ingest", empty, "--out", out], ("empty",)),
        ("mobjaverse", ["ingest", src, "--out", out, "--blender-python", miss], ("--blender-python",)),
        ("mobjaverse", ["ingest", src, "--out", out, "--engine", "magic"], ("--engine",)),
        ("mobjaverse", ["info", miss], ("missing",)),
        ("mobjaverse", ["info", empty], ("empty", "clips")),
        ("mobjaverse", ["info", str(f["file"])], ("file.txt",)),
        ("mobjaverse", ["failures", miss, "--json"], ("missing",)),
        ("mobjaverse", ["failures", empty], ("empty",)),
        ("mobjaverse", ["publish", miss, "--out", out], ("missing",)),
        ("mobjaverse", ["publish", empty, "--out", out], ("empty",)),
        ("mobjaverse", ["publish", cur, "--out", out, "--split", "test"], ("test", "train")),
        ("mobjaverse", ["export", cur, "1000", "--out", out + ".glb"], ("1000", "out of range")),
        ("mobjaverse", ["export", cur, "no/such", "--out", out + ".glb"], ("no/such",)),
        ("mobjaverse", ["export", empty, "0", "--out", out + ".glb"], ("empty",)),
        ("mobjaverse", ["export", cur, "0", "--format", "obj", "--out", out], ("--format",)),
        ("mobjaverse", ["export", cur, "0", "--out", out + ".obj"], ("obj",)),
        ("mobjaverse", ["frobnicate"], ("frobnicate",)),
        ("pipelines", ["run", "--input", miss, "--output", out], ("missing",)),
        ("pipelines", ["run", "--input", empty, "--output", out], ("empty",)),
        ("pipelines", ["run", "--input", cur, "--output", out, "--config", miss], ("missing",)),
        ("pipelines", ["run", "--input", cur, "--output", out, "--workers", "0"], ("--workers",)),
        ("pipelines", ["run", "--input", cur, "--output", out, "--only", "nothing"], ("nothing",)),
        ("pipelines", ["report", miss], ("missing",)),
        ("pipelines", ["report", empty, "--json"], ("empty",)),
        ("topocap", ["train", "cvae", "--data", miss, "--config", "smoke"], ("missing",)),
        ("topocap", ["train", "cvae", "--data", empty, "--config", "smoke"], ("empty",)),
        ("topocap", ["train", "cvae", "--data", tc, "--config", "no-such-config"], ("no-such-config",)),
        ("topocap", ["train", "cvae", "--data", tc, "--config", "smoke", "--steps", "0"], ("--steps",)),
        ("topocap", ["train", "cvae", "--data", tc, "--config", "smoke", "--minutes", "-1"], ("--minutes",)),
        ("topocap", ["eval", "cvae", "--data", tc, "--checkpoint", miss], ("missing",)),
        ("topocap", ["eval", "cvae", "--data", empty, "--checkpoint", ck], ("empty",)),
        ("topocap", ["eval", "cvae", "--data", miss, "--checkpoint", ck], ("missing",)),
        ("topocap", ["eval", "cvae", "--data", tc, "--checkpoint", ck, "--split", "test"], ("test", "val_seen")),
        ("topocap", ["eval", "cvae", "--data", tc, "--checkpoint", ck, "--batch-size", "0"], ("--batch-size",)),
        (
            "topocap",
            ["retarget", "--checkpoint", ck, "--data", tc, "--source", "999", "--target", "0", "--out", out],
            ("999", "out of range"),
        ),
        (
            "topocap",
            ["retarget", "--checkpoint", ck, "--data", tc, "--source", "0", "--target", "x/y", "--out", out],
            ("x/y",),
        ),
        (
            "topocap",
            ["retarget", "--checkpoint", ck, "--data", empty, "--source", "0", "--target", "0", "--out", out],
            ("empty",),
        ),
        ("topocap", ["retarget", "--checkpoint", ck, "--source", "0", "--target", "0", "--out", out], ("--data",)),
    ]


def test_every_case_is_one_line_exit_2(folders, capsys):
    for prog, argv, words in cases(folders):
        _assert_user_error(prog, argv, capsys, *words)


def test_every_subcommand_refuses_an_unknown_option_and_takes_v_q(folders, capsys):
    """Walks the parsers, so a subcommand added later is covered too."""
    subs = {
        "mobjaverse": _subcommands(mcli.build_parser()),
        "topocap": _subcommands(tcli.build_parser()),
        "pipelines": _pipelines_parser(),
    }
    assert {"ingest", "info", "failures", "publish", "export"} <= set(subs["mobjaverse"])
    assert {"train", "eval", "retarget"} <= set(subs["topocap"])
    for prog, names in subs.items():
        for name in names:
            _assert_user_error(prog, [name, "--no-such-option"], capsys)
            for flag in ("-h", "-v", "-q", "--verbose", "--quiet"):
                rc, out, err = _call(prog, [name, flag, "--help"] if flag != "-h" else [name, "-h"], capsys)
                assert rc == 0 and "-v, --verbose" in out and "-q, --quiet" in out, (prog, name, flag, err)


def test_version_and_json(folders, capsys):
    import json

    for prog in PROGS:
        rc, out, _ = _call(prog, ["--version"], capsys)
        assert rc == 0 and out.strip().endswith(__version__)
    cur = str(folders["curated"])
    rc, out, _ = _call("mobjaverse", ["info", cur, "--json"], capsys)
    assert rc == 0 and json.loads(out)["clips"] > 0
    rc, out, _ = _call("mobjaverse", ["failures", cur, "--json", "-q"], capsys)
    assert rc == 0 and isinstance(json.loads(out), list)
    rc, out, _ = _call("pipelines", ["report", cur, "--json"], capsys)
    assert rc == 0 and json.loads(out)["clips"] > 0
    rc, out, _ = _call(
        "topocap",
        ["eval", "cvae", "--data", str(folders["tc"]), "--checkpoint", str(folders["ckpt"]), "--json", "-q"],
        capsys,
    )
    rows = json.loads(out)
    assert rc == 0 and {r["split"] for r in rows} == {"val_seen", "val_unseen"}
    rc, out, _ = _call("mobjaverse", ["-v", "info", cur, "-q"], capsys)  # top-level and subcommand flags together
    assert rc == 0 and "clips" in out


def test_shard_reader_on_a_missing_path(tmp_path):
    from mobjaverse.shards import ShardReader

    with pytest.raises(FileNotFoundError, match="nowhere"):
        ShardReader(tmp_path / "nowhere")
    assert len(ShardReader(Path(tmp_path))) == 0  # an existing folder without shards is an empty table


def test_a_folder_where_every_file_failed_still_has_info_and_failures(tmp_path, capsys):
    import json

    from mobjaverse.shards import ShardWriter

    with ShardWriter(tmp_path, "failures") as w:
        w.write(
            {
                "source_path": "a.fbx",
                "source_format": "fbx",
                "reason": "timeout",
                "message": "too slow",
                "sha256": None,
                "log_path": None,
            }
        )
    rc, out, _ = _call("mobjaverse", ["failures", str(tmp_path), "--json"], capsys)
    assert rc == 0 and json.loads(out)[0]["reason"] == "timeout"
    rc, out, _ = _call("mobjaverse", ["info", str(tmp_path), "--json"], capsys)
    assert rc == 0 and json.loads(out)["failures"] == {"timeout": 1} and json.loads(out)["clips"] == 0


def test_plugin_commands_get_v_and_q(monkeypatch, capsys):
    """A plugin's parser gets -v/-q, and one that defines its own --verbose keeps it and still gets -q."""

    class EP:
        def __init__(self, name, fn):
            self.name, self.load = name, lambda: fn

    def own(sub):
        p = sub.add_parser("own")
        p.add_argument("--verbose", action="store_true")
        p.set_defaults(func=lambda a: print("verbose" if a.verbose else "plain", "quiet" if a.quiet else "") or 0)

    def bare(sub):
        sub.add_parser("bare").set_defaults(func=lambda a: print("bare", a.verbose, a.quiet) or 0)

    import importlib.metadata as md

    monkeypatch.setattr(md, "entry_points", lambda group: [EP("own", own), EP("bare", bare)])
    assert mcli.main(["own", "--verbose", "-q"]) == 0 and capsys.readouterr().out.split() == ["verbose", "quiet"]
    assert mcli.main(["bare", "-vv", "-q"]) == 0 and capsys.readouterr().out.split() == ["bare", "2", "True"]


# -- the bad-value walk: generated from the parsers, so that an option added later is covered ------------------
#: values tried on every option with a type; each one the option's type refuses must be refused by the command
BAD_VALUES = ("not-a-number", "0", "-1", "nan", "inf", "1e999", "")


def _parsers() -> dict[str, argparse.ArgumentParser]:
    from mobjaverse_pipelines.__main__ import build_parser as pipelines_parser

    return {"mobjaverse": mcli.build_parser(), "pipelines": pipelines_parser(), "topocap": tcli.build_parser()}


def _commands(parser: argparse.ArgumentParser, path=()):
    """``(subcommand words, its parser)`` for every leaf command of ``parser``, nested subcommands included."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield list(path), parser
        return
    for name, p in sorted(subs[0].choices.items()):
        yield from _commands(p, (*path, name))


def _refused(action: argparse.Action, value: str) -> bool:
    try:
        action.type(value)
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return True
    return False


def _valued_options(parser: argparse.ArgumentParser):
    for a in parser._actions:
        if a.option_strings and a.nargs != 0 and (a.type is not None or a.choices is not None):
            yield a


def test_every_option_refuses_a_bad_value(capsys):
    """Every option of every subcommand that has a type or choices, walked from the parsers: each value its type
    refuses (and a value outside its choices) is one ``PROG CMD: error:`` line naming the option, exit 2."""
    tried = 0
    for prog, parser in _parsers().items():
        if getattr(parser, "unavailable_commands", None):
            pytest.fail(f"plugin commands unavailable in the test environment: {parser.unavailable_commands}")
        for words, sub in _commands(parser):
            for action in _valued_options(sub):
                flag = max(action.option_strings, key=len)
                bad = [v for v in BAD_VALUES if action.type is not None and _refused(action, v)]
                if action.choices is not None:
                    bad.append("no-such-choice")
                if not bad and action.type in (Path, str):  # any text names a path: checked when it is used
                    continue
                assert bad, (prog, words, flag, "no value tried is refused: give the option a checking type")
                for value in bad:
                    rc, out, err = _call(prog, [*words, f"{flag}={value}"], capsys)
                    lines = [ln for ln in err.splitlines() if ln.strip()]
                    assert rc == 2, (prog, words, flag, value, rc, err)
                    assert len(lines) == 1 and "Traceback" not in err, (prog, words, flag, value, err)
                    assert lines[0].startswith(f"{sub.prog}: error: ") and flag in lines[0], (lines[0], flag)
                    tried += 1
    assert tried > 100  # the walk reached the options (ingest, render, review, curate, train, ...)


def test_numeric_options_say_their_range():
    """A bare ``int`` or ``float`` takes 0, negatives, nan and inf: every numeric option of ``mobjaverse`` and
    ``python -m mobjaverse_pipelines`` declares what it accepts (cliutil's checking types)."""
    bare = []
    for prog, parser in _parsers().items():
        if prog == "topocap":  # its options belong to topocap_model's own command line
            continue
        for words, sub in _commands(parser):
            bare += [
                (prog, *words, max(a.option_strings, key=len)) for a in _valued_options(sub) if a.type in (int, float)
            ]
    assert not bare, bare


def test_every_subcommand_answers_version(capsys):
    for prog, parser in _parsers().items():
        for words, _ in _commands(parser):
            if not words:
                continue
            rc, out, err = _call(prog, [*words, "--version"], capsys)
            assert rc == 0 and out.strip().endswith(__version__), (prog, words, out, err)


def test_a_plugin_whose_extra_is_missing_is_listed_and_names_it(monkeypatch, capsys):
    """A plugin whose registration needs a missing optional module: listed by --help, and every call of it
    (--help included) answers one line naming the extra, exit 2; the other commands are untouched."""

    class EP:
        def __init__(self, name, fn):
            self.name, self.load = name, lambda: fn

    def needs_starlette(sub):
        sub.add_parser("web")  # half made when the import fails: replaced by the listing
        raise ModuleNotFoundError("No module named 'starlette'", name="starlette")

    def needs_nothing_known(sub):
        raise ModuleNotFoundError("No module named 'nowhere'", name="nowhere")

    import importlib.metadata as md

    monkeypatch.setattr(md, "entry_points", lambda group: [EP("web", needs_starlette), EP("odd", needs_nothing_known)])
    rc, out, _ = _call("mobjaverse", ["--help"], capsys)
    assert rc == 0 and "web" in out and "mobjaverse[review]" in out and out.count("    web ") == 1, out
    for argv in (["web"], ["web", "--help"], ["-v", "web", "DATA", "--port", "1"]):
        rc, out, err = _call("mobjaverse", argv, capsys)
        want = "web: the optional module 'starlette' is not installed: pip install 'mobjaverse[review]'"
        assert rc == 2 and err.strip() == f"mobjaverse: error: {want}", (argv, err)
    _assert_user_error("mobjaverse", ["odd"], capsys, "odd")  # an unknown import failure: left out
    rc, out, _ = _call("mobjaverse", ["info", "--help"], capsys)
    assert rc == 0
