"""The graph file: a generated graph round-trips; damaged files give FileFormatError."""

import json
import zipfile

import numpy as np
import pytest

from opd_core.errors import FileFormatError
from opd_core.graph import GRAPH_ARRAYS, ParticleGraph
from test_generator_common import generate, torus


@pytest.fixture(scope="module")
def graph():
    v, f = torus()
    return generate(v, f, num_candidate_centers=200)


@pytest.fixture()
def saved(graph, tmp_path):
    return graph.save(tmp_path / "g.npz")


def test_round_trip_is_exact(graph, saved):
    back = ParticleGraph.load(saved)
    for name in GRAPH_ARRAYS + ("normal",):
        a, b = getattr(graph, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert np.any(graph.normal != 0.0)  # the torus's surface cells carry their face normals
    assert back.meta == json.loads(json.dumps(graph.meta))
    assert back.meta["settings"]["num_candidate_centers"] == 200
    assert back.meta["version"] and "coverage" in back.meta["stats"]


def test_file_holds_the_documented_arrays(saved):
    with np.load(saved, allow_pickle=False) as data:
        assert set(data.files) == set(GRAPH_ARRAYS) | {"meta", "normal"}
        assert data["normal"].shape == data["x"].shape and data["normal"].dtype == np.float64
        n = data["x"].shape[0]
        assert data["x"].shape == (n, 3) and data["q"].shape == (n, 4) and data["radii"].shape == (n, 3)
        assert data["m"].shape == (n,) and data["nbr_ptr"].shape == (n + 1,) and data["body"].shape == (n,)
        assert data["x"].dtype == np.float64 and data["nbr_idx"].dtype.kind == "i"
        json.loads(str(data["meta"][()]))


def test_truncated_file(saved):
    raw = saved.read_bytes()
    for cut in (len(raw) // 2, 100, 0):
        saved.write_bytes(raw[:cut])
        with pytest.raises(FileFormatError, match="g.npz"):
            ParticleGraph.load(saved)


def test_not_an_npz(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_text("hello")
    with pytest.raises(FileFormatError):
        ParticleGraph.load(p)
    with pytest.raises(FileFormatError, match="does not exist"):
        ParticleGraph.load(tmp_path / "none.npz")


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update(changes)
    for k in [k for k, v in changes.items() if v is None]:
        del arrays[k]
    np.savez(path, **arrays)


def test_inconsistent_contents(graph, saved):
    n = graph.particle_count
    bad_cases = {
        "missing array": {"body": None},
        "asymmetric": {"nbr_idx": np.roll(graph.nbr_idx, 1)},
        "nan centre": {"x": np.where(np.arange(n)[:, None] == 4, np.nan, graph.x)},
        "short q": {"q": graph.q[:-1]},
        "unnormalised q": {"q": graph.q * 1.1},
        "negative radius": {"radii": -graph.radii},
        "float indices": {"nbr_idx": graph.nbr_idx.astype(float)},
        "meta not json object": {"meta": np.array("[1, 2]")},
        "normal not unit": {"normal": np.where(np.arange(n)[:, None] == 3, 0.5, graph.normal)},
        "normal wrong shape": {"normal": graph.normal[:, :2]},
        "normal nan": {"normal": np.where(np.arange(n)[:, None] == 2, np.nan, graph.normal)},
    }
    raw = saved.read_bytes()
    for label, change in bad_cases.items():
        saved.write_bytes(raw)
        _rewrite(saved, **change)
        with pytest.raises(FileFormatError):
            ParticleGraph.load(saved)
        assert zipfile.is_zipfile(saved), label


def test_save_needs_npz_suffix(graph, tmp_path):
    from opd_core.errors import InputError

    with pytest.raises(InputError, match=".npz"):
        graph.save(tmp_path / "g.bin")
    assert not (tmp_path / "g.bin").exists()


def test_older_file_without_normals_loads_with_none(graph, saved):
    _rewrite(saved, normal=None)
    back = ParticleGraph.load(saved)
    assert back.normal.shape == (graph.particle_count, 3) and not back.normal.any()
    assert np.array_equal(back.x, graph.x)
