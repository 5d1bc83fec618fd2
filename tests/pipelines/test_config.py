"""The stage list has one source, the registry: the default pipeline's order and options come from it and the
stages' own defaults, the YAML holds only overrides, make's targets match, and unknown names are clear errors."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mobjaverse_pipelines import DEFAULT_CONFIG, Pipeline
from mobjaverse_pipelines.config import load_yaml, resolve, stage_defaults, to_yaml
from mobjaverse_pipelines.stages import DEFAULT_STAGES, REGISTRY
from mobjaverse_pipelines.tasks import stage_class

REPO = Path(__file__).resolve().parents[2]


def test_default_pipeline_is_the_registry_with_each_stages_defaults():
    p = Pipeline.default()
    assert p.names == list(REGISTRY) == list(DEFAULT_STAGES)
    for sc in p.stages:
        fields = {f.name: f for f in dataclasses.fields(stage_class(sc.key)) if f.init}
        assert set(sc.params) == set(fields), sc.key  # every option recorded, defaults filled in
        assert sc.params == stage_class(sc.key)().params(), sc.key
    # the shipped YAML names no stage list and only values that differ from the stages' defaults
    raw = load_yaml(DEFAULT_CONFIG)
    assert "stages" not in raw and "skip" not in raw
    for key, given in raw["options"].items():
        defaults = stage_defaults(key)
        same = {k: v for k, v in given.items() if defaults[k] == v}
        assert not same, f"{DEFAULT_CONFIG.name} repeats {key}'s defaults {same}"
    shipped = Pipeline.from_yaml(DEFAULT_CONFIG)
    assert shipped.names == p.names
    for a, b in zip(shipped.stages, p.stages, strict=True):
        assert a.params == {**b.params, **raw["options"].get(a.key, {})}


def test_a_stage_registered_later_is_not_in_the_default(monkeypatch):
    monkeypatch.setitem(REGISTRY, "crash_on", "tests.pipelines.crash_stage:CrashOn")
    assert Pipeline.default().names == list(DEFAULT_STAGES) and "crash_on" not in DEFAULT_STAGES
    p = Pipeline.from_dict({"stages": ["validate_tree", "crash_on"]})
    assert p.names == ["validate_tree", "crash_on"]


def test_make_targets_are_the_registry():
    # --no-print-directory: under an outer `make -C DIR` the inner make would print "Entering directory" lines
    r = subprocess.run(
        [
            "make",
            "-s",
            "--no-print-directory",
            "-f",
            "pipelines/make.mk",
            "--eval",
            "print-stages: ; @echo $(PIPELINE_STAGES)",
            "print-stages",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    if r.returncode != 0 and "No such file" in r.stderr:
        pytest.skip("make is not installed")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == list(DEFAULT_STAGES)


def test_config_command_prints_a_config_that_reads_back_the_same(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "mobjaverse_pipelines", "config", "--config", str(DEFAULT_CONFIG)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    full = yaml.safe_load(r.stdout)
    assert [s["stage"] for s in full["stages"]] == list(DEFAULT_STAGES)
    assert resolve(full) == resolve(load_yaml(DEFAULT_CONFIG))
    assert to_yaml(resolve(full)) == to_yaml(resolve(load_yaml(DEFAULT_CONFIG)))


def test_overrides_skip_and_explicit_lists():
    p = Pipeline.from_dict({"skip": ["vlm_filter", "render"], "options": {"split": {"seed": 3}}, "rows_per_task": 8})
    assert p.names == [k for k in DEFAULT_STAGES if k not in ("vlm_filter", "render")] and p.rows_per_task == 8
    assert dict((s.key, s.params) for s in p.stages)["split"]["seed"] == 3
    q = Pipeline.from_dict(
        {"stages": ["validate_tree", {"stage": "split", "seed": 2}], "options": {"validate_tree": {"max_joints": 64}}}
    )
    assert q.names == ["validate_tree", "split"]
    assert q.stages[0].params["max_joints"] == 64 and q.stages[1].params["seed"] == 2


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        ({"stages": ["validate_tree", "no_such_stage"]}, r"stages\[1\]: unknown stage 'no_such_stage'; known: \["),
        ({"options": {"renderr": {"size": 2}}}, r"options: unknown stage 'renderr'"),
        ({"skip": ["stat"]}, r"skip: unknown stage 'stat'"),
        ({"options": {"render": {"vidoe": "gif"}}}, r"stage render: unknown option\(s\) \['vidoe'\]; known: \["),
        ({"stages": [{"stage": "validate_tree", "max_jionts": 3}]}, r"unknown option\(s\) \['max_jionts'\]"),
        ({"stagse": []}, r"unknown top-level key\(s\) \['stagse'\]"),
        ({"stages": ["split"], "options": {"dedupe": {"tolerance": 1}}}, r"options: 'dedupe' is not a stage of this"),
        ({"stages": [{"stage": "split", "seed": 1}], "options": {"split": {"seed": 2}}}, r"both in 'stages' and in"),
        ({"stages": ["split", "split"]}, r"a stage appears twice"),
        ({"stages": []}, r"non-empty list"),
        ({"stages": ["split"], "skip": ["split"]}, r"every stage is skipped"),
        ({"rows_per_task": 0}, r"rows_per_task must be a positive integer"),
        ({"options": {"prune_zero_weight_leaves": {"no_skin": "maybe"}}}, r"no_skin"),
    ],
)
def test_config_errors_name_the_file_and_the_reason(tmp_path, cfg, message):
    f = tmp_path / "mine.yaml"
    f.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match=f"^{f}: .*{message}"):
        Pipeline.from_yaml(f)


def test_cli_refuses_a_bad_config_in_one_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("options:\n  standardise: {bboxx: mesh}\n")
    from mobjaverse.synthetic.defects import make_dataset

    make_dataset(tmp_path / "in", num_clips=2, num_joints=4, num_frames=8, seed=0)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "mobjaverse_pipelines",
            "run",
            "--config",
            str(f),
            "--input",
            str(tmp_path / "in"),
            "--output",
            str(tmp_path / "out"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert f"{f}: stage standardise: unknown option(s) ['bboxx']" in r.stderr and not (tmp_path / "out").exists()
    f.write_text("stages: [validate_tree\n")
    r = subprocess.run(
        [sys.executable, "-m", "mobjaverse_pipelines", "config", "--config", str(f)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and f"{f}: not valid YAML" in r.stderr
