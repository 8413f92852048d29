"""Result and shard files are whole or absent: an interrupted write leaves nothing a reader globs."""
import numpy as np
import pytest

from world_sim import atomic_file


def _writers():
    from scripts.evaluate import write_result as evaluate_result
    from scripts.generate_dataset import write_shard
    from scripts.sweep import JobKey, write_result as sweep_result
    key = JobKey(config_sha256="ab" * 32, seed=7, controller="ccvt")
    return {
        "evaluate": lambda folder, arrays: evaluate_result(folder / "env00007_ccvt.npz", "{}", arrays),
        "generate_dataset": lambda folder, arrays: write_shard(folder / "shard_00007.npz", "{}", arrays),
        "sweep": lambda folder, arrays: sweep_result(key.path(folder), key, arrays),
    }


@pytest.mark.parametrize("writer", ["evaluate", "generate_dataset", "sweep"])
def test_an_interrupted_write_leaves_no_file_and_a_whole_write_reads_back(writer, tmp_path, monkeypatch):
    """Ctrl-C inside np.savez (as the sweep's SIGINT handler can land there) leaves no file at all, so
    train.py's ``shard_*.npz`` and the sweep's ``*.npz`` never see half an episode."""
    write = _writers()[writer]
    arrays = {"costs": np.arange(12.0).reshape(3, 4), "lam": np.full((3, 4), 0.25)}
    real_savez = np.savez

    def interrupted_savez(f, **kw):
        f.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic_file.np, "savez", interrupted_savez)
    with pytest.raises(KeyboardInterrupt):
        write(tmp_path, arrays)
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []

    monkeypatch.setattr(atomic_file.np, "savez", real_savez)
    write(tmp_path, arrays)
    [written] = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert written.suffix == ".npz" and not written.name.startswith(".")
    with np.load(written) as z:
        assert np.array_equal(z["costs"], arrays["costs"]) and np.array_equal(z["lam"], arrays["lam"])


def test_a_killed_write_is_hidden_from_every_reader(tmp_path, monkeypatch):
    """A SIGKILL between write and rename cannot be cleaned up: its partial file must not match the
    patterns the readers glob."""
    monkeypatch.setattr(atomic_file.os, "replace", lambda src, dst: None)     # the process died here
    atomic_file.write_npz_atomic(tmp_path / "shard_00003.npz", x=np.zeros(3))
    [left] = list(tmp_path.iterdir())
    assert not list(tmp_path.glob("shard_*.npz")) and not list(tmp_path.rglob("*.npz"))
    assert left.name.startswith(".shard_00003.npz.") and left.name.endswith(".partial")
