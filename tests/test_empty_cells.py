"""scripts/empty_cells.py: both rules on the same environments, resumable, the counts consistent."""
import csv
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "tiny.toml"


def run(out: Path, *extra):
    argv = [sys.executable, "scripts/empty_cells.py", "--config", str(TINY), "--robots", "4,6", "--fields", "2",
            "--envs", "2", "--lpac-envs", "0", "--steps", "12", "--controllers", "clairvoyant,ccvt,dcvt",
            "--workers", "2", "--out", str(out), *extra]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def test_every_controller_under_both_rules_and_a_rerun_runs_nothing(tmp_path):
    out = tmp_path / "ec"
    first = run(out)
    rows = list(csv.DictReader(open(out / "empty_cells.csv")))
    assert {(r["robots"], r["controller"], r["rule"]) for r in rows} == {
        (n, c, rule) for n in ("4", "6") for c in ("clairvoyant", "ccvt", "dcvt")
        for rule in ("stay", "geometric_centroid")}
    for r in rows:
        assert 0.0 <= float(r["empty_share_all"]) <= 1.0 and r["envs"] == "2"
    # C-CVT starts on the team's few observations: some cells are empty at first.
    ccvt = [r for r in rows if r["controller"] == "ccvt" and r["rule"] == "stay"]
    assert all(float(r["empty_share_0_50"]) > 0 for r in ccvt)
    assert (out / "empty_cells.png").stat().st_size > 0
    files = {f: f.stat().st_mtime_ns for f in (out / "results").glob("*.npz")}
    assert len(files) == 2 * 3 * 2 * 2
    again = run(out)
    assert {f: f.stat().st_mtime_ns for f in (out / "results").glob("*.npz")} == files
    assert again.stdout.splitlines()[-1] == first.stdout.splitlines()[-1]


def test_a_bad_option_is_one_line_before_anything_runs(tmp_path):
    done = subprocess.run([sys.executable, "scripts/empty_cells.py", "--controllers", "ccvt,nope",
                           "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "unknown ['nope']" in done.stderr and not (tmp_path / "x").exists()
