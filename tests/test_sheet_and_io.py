"""Sample sheets, chunking and atomic artifact writes."""

import itertools

import h5py
import numpy as np
import pytest

from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, ArtifactError, write_artifact
from physmotion.io.sheet import read_sheet, sanitize
from physmotion.workflow.chunking import chunk_bounds

HEADER = "subject\tsequence\taction\tfile\tsplit\n"


def _sheet(tmp_path, body, header=HEADER):
    (tmp_path / "a.bvh").write_text("x")
    p = tmp_path / "samples.tsv"
    p.write_text(header + body)
    return p


def test_sheet_reads_and_sanitises(tmp_path):
    p = _sheet(tmp_path, "S 1\twalk-01\twalking\ta.bvh\ttrain\n")
    df = read_sheet(p, tmp_path)
    assert df.loc[0, "subject"] == "S_1" and df.loc[0, "sequence"] == "walk_01"
    assert df.loc[0, "path"] == str(tmp_path / "a.bvh")


def test_sheet_row_pointing_nowhere_names_line_and_file(tmp_path):
    p = _sheet(tmp_path, "s1\tw1\twalking\ta.bvh\ttrain\ns1\tw2\twalking\tmissing.bvh\ttrain\n")
    with pytest.raises(InputError, match=r"line 3: file 'missing\.bvh' not found"):
        read_sheet(p, tmp_path)


def test_sheet_missing_column(tmp_path):
    p = _sheet(tmp_path, "s1\tw1\ta.bvh\ttrain\n", header="subject\tsequence\tfile\tsplit\n")
    with pytest.raises(InputError, match=r"missing column.*action"):
        read_sheet(p, tmp_path)


def test_sheet_bad_split_and_mixed_subject(tmp_path):
    p = _sheet(tmp_path, "s1\tw1\twalking\ta.bvh\tholdout\n")
    with pytest.raises(InputError, match="split 'holdout' must be one of train, val, test"):
        read_sheet(p, tmp_path)
    p = _sheet(tmp_path, "s1\tw1\twalking\ta.bvh\ttest\ns2\tw2\twalking\ta.bvh\tval\n")
    assert list(read_sheet(p, tmp_path)["split"]) == ["test", "val"]
    p = _sheet(tmp_path, "s1\tw1\twalking\ta.bvh\ttest\ns1\tw2\twalking\ta.bvh\tval\n")
    with pytest.raises(InputError, match="more than one split"):
        read_sheet(p, tmp_path)
    p = _sheet(tmp_path, "s1\tw1\twalking\ta.bvh\ttrain\ns1\tw2\twalking\ta.bvh\tval\n")
    with pytest.raises(InputError, match="more than one split"):
        read_sheet(p, tmp_path)


def test_sheet_missing_file(tmp_path):
    with pytest.raises(InputError, match="sample sheet not found"):
        read_sheet(tmp_path / "nope.tsv", tmp_path)


def test_sanitize():
    assert sanitize("Walking 1.bvh") == "Walking_1_bvh"


@pytest.mark.parametrize("n,size", [(100, 2000), (2000, 2000), (2001, 2000), (4500, 2000), (7, 3)])
def test_chunks_are_even_and_cover_everything(n, size):
    bounds = chunk_bounds(n, size)
    lengths = [b - a for a, b in bounds]
    assert bounds[0][0] == 0 and bounds[-1][1] == n
    assert all(b0[1] == b1[0] for b0, b1 in itertools.pairwise(bounds))
    assert max(lengths) <= size and max(lengths) - min(lengths) <= 1
    assert len(bounds) == -(-n // size)  # the fewest chunks


def test_artifact_round_trip_with_units(tmp_path):
    p = tmp_path / "x.h5"
    joints = np.random.default_rng(0).normal(size=(5, 24, 3))
    write_artifact(p, "ingest", 50.0, {"joints": (joints, "m")}, config={"a": 1}, inputs=["in"])
    art = Artifact(p)
    assert art.attrs["stage"] == "ingest" and art.attrs["frames"] == 5 and art.fps == 50.0
    assert art.units("joints") == "m" and art.config == {"a": 1}
    np.testing.assert_allclose(art.read("joints"), joints, rtol=1e-6)
    with pytest.raises(ArtifactError, match="no dataset 'root_pos'"):
        art.read("root_pos")


def test_interrupted_write_leaves_no_artifact(tmp_path):
    p = tmp_path / "out" / "ingest.h5"

    class Boom:
        def __array__(self, *a, **k):
            raise RuntimeError("interrupted")

    good = (np.zeros((3, 24, 3)), "m")
    with pytest.raises(RuntimeError, match="interrupted"):
        write_artifact(p, "ingest", 50.0, {"joints": good, "root_pos": (Boom(), "m")})
    assert not p.exists()
    assert list(p.parent.iterdir()) == []  # no temporary file left behind either


def test_corrupt_artifact_is_named(tmp_path):
    p = tmp_path / "bad.h5"
    p.write_bytes(b"not hdf5")
    with pytest.raises(ArtifactError, match=r"bad\.h5: not a readable HDF5"):
        Artifact(p)
    with h5py.File(tmp_path / "ok.h5", "w"):
        pass
    assert Artifact(tmp_path / "ok.h5").names() == []
