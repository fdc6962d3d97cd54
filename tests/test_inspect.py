"""``python -m c2f inspect`` (a per-scene summary of labels files; exit code 2 for a bad one) and
the ``--drop-outliers`` option of the commands that read labels."""

import csv

import numpy as np
import pytest
from conftest import run_cli as run

CORRUPT_FILE = "cambridge_GreatCourt_train.csv"
SCENES = {
    "7scenes": ["chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"],
    "cambridge": ["GreatCourt", "KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch", "Street"],
}
AUTHORS_FILES = [
    f"{data}_{scene}_{split}.csv" for data, scenes in SCENES.items() for scene in scenes for split in ("train", "test")
]


def summary_line(stdout, scene):
    """The whitespace-separated fields of the line of ``scene`` in a printed table; in inspect's:
    name, train, val, test, the bounding box as ``x × y × z``, raw norm range, w < 0 count."""
    (line,) = [line for line in stdout.splitlines() if line.split()[:1] == [scene]]
    return line.split()


def test_inspect_has_help_and_is_listed():
    assert "inspect" in run("--help").stdout
    assert "usage:" in run("inspect", "--help").stdout


@pytest.mark.parametrize("name", AUTHORS_FILES)
def test_inspect_passes_the_authors_files_except_the_corrupt_one(reference_dir, name):
    path = reference_dir / "labels" / name
    result = run("inspect", str(path))
    scene = name.split("_")[1]
    assert "Traceback" not in result.stderr
    assert summary_line(result.stdout, scene)[0] == scene
    if name != CORRUPT_FILE:
        assert result.returncode == 0, result.stderr
        assert "no pose outliers" in result.stdout and result.stderr == ""
        return
    assert result.returncode == 2
    # the outlier row is printed before the one-line error
    assert "1 pose outlier(s):" in result.stdout and "GreatCourt/seq5/frame00297.png" in result.stdout
    (error,) = result.stderr.strip().splitlines()
    assert error.startswith(f"c2f: error: {path}, line ") and "3.4e+09 m from the median position" in error


def test_inspect_numbers_match_an_independent_count(reference_dir):
    path = reference_dir / "labels" / "cambridge_Street_train.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    positions = np.array([[float(row[c]) for c in ("t1", "t2", "t3")] for row in rows])
    norms = np.linalg.norm([[float(row[c]) for c in ("q1", "q2", "q3", "q4")] for row in rows], axis=1)
    fields = summary_line(run("inspect", str(path)).stdout, "Street")
    counts = [sum(row["split"] == split for row in rows) for split in ("train", "val", "test")]
    assert [int(v) for v in fields[1:4]] == counts == [3015, 0, 0]
    extent = np.ptp(positions, axis=0)
    assert [float(v) for v in fields[4:9:2]] == pytest.approx(extent, rel=1e-3)
    assert fields[9] == f"{norms.min():.3f}..{norms.max():.3f}" == "0.945..1.107"  # the README's range
    assert int(fields[10]) == sum(float(row["q1"]) < 0 for row in rows) == 0


def test_inspect_counts_splits_and_negative_w_of_a_mixed_table(tmp_path):
    path = tmp_path / "mixed.csv"
    path.write_text(
        "scene,split,seq,img_path,t1,t2,t3,q1,q2,q3,q4\n"
        "b,train,s,b/1.png,0,0,0,1,0,0,0\n"
        "a,val,s,a/1.png,1,2,3,-2,0,0,0\n"
        "a,test,s,a/2.png,4,0,3,0.6,0.8,0,0\n"
        "a,test,s,a/3.png,2,5,3,-0.6,0,0.8,0\n"
    )
    result = run("inspect", str(path))
    assert result.returncode == 0, result.stderr
    assert summary_line(result.stdout, "a") == ["a", "0", "1", "2", "3", "×", "5", "×", "0", "1.000..2.000", "2"]
    assert summary_line(result.stdout, "b") == ["b", "1", "0", "0", "0", "×", "0", "×", "0", "1.000..1.000", "0"]


def test_inspect_of_a_malformed_file_names_the_line(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text(
        "scene,split,seq,img_path,t1,t2,t3,q1,q2,q3,q4\n"
        "a,train,s,a/1.png,0,0,0,1,0,0,0\n"
        "a,train,s,a/2.png,0,zero,0,1,0,0,0\n"
    )
    result = run("inspect", str(path))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    (error,) = result.stderr.strip().splitlines()
    assert error == f"c2f: error: {path}, line 3, field 't2': 'zero' is not a number"


def test_inspect_of_several_files_reports_every_bad_one(tmp_path, reference_dir):
    good = reference_dir / "labels" / "7scenes_heads_test.csv"
    corrupt = reference_dir / "labels" / CORRUPT_FILE
    result = run("inspect", str(good), str(corrupt), str(tmp_path / "missing.csv"))
    assert result.returncode == 2
    assert summary_line(result.stdout, "heads")[1:4] == ["0", "0", "1000"]
    (error,) = result.stderr.strip().splitlines()
    assert error.startswith("c2f: error: 2 of 3 labels files are bad: ")
    assert f"{corrupt}, line " in error and "missing.csv: labels file not found" in error


def test_cluster_refuses_the_corrupt_file_unless_told_to_drop_the_row(reference_dir, tmp_path):
    labels = reference_dir / "labels" / CORRUPT_FILE
    args = ["cluster", str(labels), "--kx", "1", "--kq", "1", "--out", str(tmp_path / "centroids.json")]
    refused = run(*args)
    assert refused.returncode == 2 and "3.4e+09 m from the median position" in refused.stderr
    assert not (tmp_path / "centroids.json").exists()
    result = run(*args, "--drop-outliers")
    assert result.returncode == 0, result.stderr
    assert "dropped 1 row(s) far outside their scene" in result.stdout
    assert "GreatCourt/seq5/frame00297.png, 3.4e+09 m" in result.stdout
    fields = summary_line(result.stdout, "GreatCourt")  # scene, rows, median m, median deg
    assert int(fields[1]) == 1531 and float(fields[2]) < 100  # the centroid is in the scene, not 2000 km off
