"""The shipped LPAC models by name (robot_node/model_files.py): each file is the one its SHA-256 in the
code and in the model card names, a variant name or a path selects one, and a corrupted shipped file
stops with one line before anything runs."""
import subprocess
import sys
from pathlib import Path

import pytest

from robot_node import model_files
from robot_node.model_files import DEFAULT_VARIANT, MODEL_VARIANTS, ModelFileError, resolve_model, sha256_file
from robot_node.registry import DEFAULT_MODEL

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(MODEL_VARIANTS))
def test_each_shipped_file_is_the_one_its_recorded_sha256_names(name):
    variant = MODEL_VARIANTS[name]
    assert sha256_file(variant.path) == variant.sha256
    card = (REPO / "robot_node" / "models" / "README.md").read_text()
    assert f"`{variant.file}`" in card and variant.sha256 in card, "the model card records each shipped file's SHA-256"
    assert not variant.config or (REPO / variant.config).is_file()


def test_a_name_a_path_or_nothing_selects_the_model(tmp_path):
    assert resolve_model(None) == resolve_model("") == resolve_model(DEFAULT_VARIANT) == DEFAULT_MODEL
    copy = tmp_path / "mine.pt"
    copy.write_bytes(DEFAULT_MODEL.read_bytes()[:100])     # a path is the user's file: not checked here
    assert resolve_model(str(copy)) == copy
    with pytest.raises(ModelFileError, match="does not exist, and no shipped variant"):
        resolve_model(str(tmp_path / "missing.pt"))


def test_a_corrupted_shipped_file_is_refused(tmp_path, monkeypatch):
    variant = MODEL_VARIANTS[DEFAULT_VARIANT]
    (tmp_path / variant.file).write_bytes(b"version https://git-lfs.github.com/spec/v1\n")   # an LFS pointer
    monkeypatch.setattr(model_files, "MODELS_DIR", tmp_path)
    with pytest.raises(ModelFileError, match="not the shipped"):
        resolve_model(DEFAULT_VARIANT)
    (tmp_path / variant.file).unlink()
    with pytest.raises(ModelFileError, match="is missing"):
        resolve_model(None)


def test_the_evaluator_takes_a_variant_name_and_refuses_an_unknown_one_in_one_line(tmp_path):
    run = subprocess.run([sys.executable, "scripts/evaluate.py", "--envs", "1", "--controllers", "lpac",
                          "--model", "no_such_variant", "--out", str(tmp_path / "out")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode != 0 and "--model: LPAC model file 'no_such_variant' does not exist" in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_the_launcher_gives_every_robot_node_the_variants_file(tmp_path):
    """The launcher resolves --model once; each robot node's model_path is the variant's file (the node
    itself takes a variant name too: robot_node/node.py resolves model_path the same way)."""
    from scripts.swarm.spec import LaunchError, LaunchSpec, resolve
    r = resolve(LaunchSpec(2, 3, "lpac", "fair", str(tmp_path / "run"), model=DEFAULT_VARIANT))
    robots = [p for p in r.processes if p.name.startswith("robot_")]
    assert len(robots) == 2 and {p.params["model_path"] for p in robots} == {str(DEFAULT_MODEL.resolve())}
    with pytest.raises(LaunchError, match="--model: LPAC model file 'no_such_variant' does not exist"):
        resolve(LaunchSpec(2, 3, "lpac", "fair", str(tmp_path / "run"), model="no_such_variant"))
    assert not (tmp_path / "run").exists()
