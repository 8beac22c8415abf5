"""The bake cache: hits for the same inputs, misses for others, and corrupt or mismatching files
rebuilt (atomically), never trusted."""

import numpy as np
import pytest

from sdprt import cache, designs


@pytest.fixture
def mesh():
    import trimesh

    m = trimesh.creation.icosphere(1)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int32), np.asarray(m.vertex_normals)


@pytest.fixture(autouse=True)
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("SDPRT_CACHE_DIR", str(tmp_path / "c"))
    return tmp_path / "c"


def _bake(mesh, **kw):
    v, f, n = mesh
    p, w = designs.load(5)
    return cache.cached_bake(v, f, n, p, w, progress=False, **kw)


def test_second_bake_comes_from_cache_with_equal_bits(mesh):
    a, hit_a = _bake(mesh)
    b, hit_b = _bake(mesh)
    assert (hit_a, hit_b) == (False, True)
    assert np.array_equal(a.bits, b.bits)
    assert np.allclose(a.ao(), b.ao())


def test_other_inputs_miss(mesh):
    _bake(mesh)
    v, f, n = mesh
    moved = (v + [0, 1e-6, 0], f, n)
    assert _bake(moved)[1] is False
    assert _bake(mesh, max_distance=0.5)[1] is False
    v, f, n = mesh
    p, w = designs.load(5)
    keys = {b: cache.bake_key(v, f, n, p, w, b, np.inf) for b in ("cpu", "gl-depth", "cuda")}
    assert len(set(keys.values())) == 3  # approximate bits, and unchecked ones, are never another's


def test_exact_host_backends_share_entries(mesh):
    a, hit = _bake(mesh, backend="cpu")
    assert hit is False
    for other in ("sweep", "brute"):
        b, hit = _bake(mesh, backend=other)
        assert hit is True and b.backend == other and np.array_equal(a.bits, b.bits)


def test_corrupt_file_is_rebuilt(mesh, cache_dir):
    a, _ = _bake(mesh)
    (path,) = cache_dir.glob("bits-*.npz")
    path.write_bytes(path.read_bytes()[:50])  # truncated
    b, hit = _bake(mesh)
    assert hit is False and np.array_equal(a.bits, b.bits)
    assert _bake(mesh)[1] is True  # the rebuilt file is good again


def test_tampered_bits_fail_the_checksum(mesh, cache_dir):
    a, _ = _bake(mesh)
    (path,) = cache_dir.glob("bits-*.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["bits"] = data["bits"] ^ np.uint32(1)
    np.savez(path, **data)
    key = str(data["key"])
    assert cache.load_bits(key) is None
    b, hit = _bake(mesh)
    assert hit is False and np.array_equal(a.bits, b.bits)


def test_file_with_another_key_is_not_trusted(mesh, cache_dir):
    _bake(mesh)
    (path,) = cache_dir.glob("bits-*.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    key = str(data["key"])
    data["key"] = np.array("0" * 64)
    np.savez(path, **data)
    assert cache.load_bits(key) is None


def test_no_temporary_files_are_left(mesh, cache_dir):
    _bake(mesh)
    assert [p.name for p in cache_dir.iterdir() if not p.name.startswith("bits-")] == []
