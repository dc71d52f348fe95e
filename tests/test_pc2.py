"""PC2 point caches: exact bytes, round trip, streaming, atomic writes, bad files."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from opd_core.errors import FileFormatError, InputError
from opd_core.pc2 import HEADER_SIZE, Pc2Writer, read_pc2, read_pc2_frame, read_pc2_header, write_pc2


def _positions(frames=5, verts=7, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(frames, verts, 3)).astype(np.float32)


def test_round_trip_and_independent_byte_check(tmp_path):
    pos = _positions()
    path = write_pc2(tmp_path / "a.pc2", pos, start_frame=3.0, sample_rate=0.5)
    data = path.read_bytes()
    # independent decoding with struct only
    sig, version, nv, start, rate, nf = struct.unpack_from("<12siiffi", data, 0)
    assert sig == b"POINTCACHE2\x00"
    assert (version, nv, start, rate, nf) == (1, 7, 3.0, 0.5, 5)
    assert len(data) == 32 + 5 * 7 * 3 * 4
    floats = struct.unpack_from("<" + "f" * (5 * 7 * 3), data, 32)
    np.testing.assert_array_equal(np.array(floats, dtype=np.float32).reshape(5, 7, 3), pos)
    # our reader
    pc = read_pc2(path)
    assert pc.positions.dtype == np.float32
    np.testing.assert_array_equal(pc.positions, pos)
    assert (pc.start_frame, pc.sample_rate, pc.frame_count, pc.vertex_count) == (3.0, 0.5, 5, 7)
    np.testing.assert_array_equal(read_pc2(path, mmap=True).positions, pos)
    np.testing.assert_array_equal(read_pc2_frame(path, 4), pos[4])
    assert read_pc2_header(path) == (7, 3.0, 0.5, 5)


def test_float64_input_is_rounded_to_float32(tmp_path):
    pos = np.random.default_rng(1).normal(size=(2, 4, 3))
    write_pc2(tmp_path / "b.pc2", pos)
    np.testing.assert_array_equal(read_pc2(tmp_path / "b.pc2").positions, pos.astype(np.float32))


def test_streaming_writer_is_atomic(tmp_path):
    target = tmp_path / "s.pc2"
    write_pc2(target, _positions(2, 3, seed=5))
    before = target.read_bytes()
    pos = _positions(4, 3)
    w = Pc2Writer(target, 3, start_frame=1.0)
    for f in pos[:2]:
        w.write_frame(f)
    # while streaming, the old file is untouched and the frames go to a hidden temporary
    assert target.read_bytes() == before
    assert w.temp_path.exists() and w.temp_path != target
    for f in pos[2:]:
        w.write_frame(f)
    w.close()
    assert not w.temp_path.exists()
    np.testing.assert_array_equal(read_pc2(target).positions, pos)


def test_writer_aborts_on_exception(tmp_path):
    target = tmp_path / "x.pc2"
    with pytest.raises(RuntimeError):
        with Pc2Writer(target, 2) as w:
            w.write_frame(np.zeros((2, 3)))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_resume_truncates_to_checkpoint(tmp_path):
    pos = _positions(6, 4)
    temp = tmp_path / "part"
    w = Pc2Writer(tmp_path / "r.pc2", 4, temp_path=temp)
    for f in pos[:5]:
        w.write_frame(f)
    w.detach()  # "crash" after frame 5; checkpoint says 3
    w2 = Pc2Writer.resume(temp, tmp_path / "r.pc2", 4, frames=3)
    for f in pos[3:]:
        w2.write_frame(f)
    w2.close()
    ref = write_pc2(tmp_path / "ref.pc2", pos)
    assert (tmp_path / "r.pc2").read_bytes() == ref.read_bytes()


def test_wrong_frame_shape(tmp_path):
    with Pc2Writer(tmp_path / "w.pc2", 3) as w:
        with pytest.raises(InputError, match=r"expected \(3, 3\)"):
            w.write_frame(np.zeros((4, 3)))


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda b: b[:20], "shorter than the 32-byte header"),
        (lambda b: b[:-4], "truncated"),
        (lambda b: b + b"\0" * 12, "truncated or damaged"),
        (lambda b: b"POINTCACHE3\0" + b[12:], "not a PC2 file"),
        (lambda b: b[:12] + struct.pack("<i", 2) + b[16:], "version 2"),
        (lambda b: b[:16] + struct.pack("<i", -1) + b[20:], "damaged"),
        (lambda b: b"", "shorter"),
    ],
)
def test_bad_files(tmp_path, mutate, match):
    good = write_pc2(tmp_path / "g.pc2", _positions(3, 2)).read_bytes()
    bad = tmp_path / "bad.pc2"
    bad.write_bytes(mutate(good))
    with pytest.raises(FileFormatError, match=match):
        read_pc2(bad)


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="does not exist"):
        read_pc2(tmp_path / "none.pc2")


def test_zero_frames_is_valid(tmp_path):
    with Pc2Writer(tmp_path / "z.pc2", 5):
        pass
    pc = read_pc2(tmp_path / "z.pc2")
    assert pc.positions.shape == (0, 5, 3)
    assert (tmp_path / "z.pc2").stat().st_size == HEADER_SIZE


BLENDER_READS_PC2 = r"""
import sys
import bpy
import numpy as np

path, start = sys.argv[1], float(sys.argv[2])
expected = np.load(sys.argv[3])
frames, nv = expected.shape[:2]
mesh = bpy.data.meshes.new("m")
mesh.from_pydata(expected[0].tolist(), [], [(0, 1, 2)])
obj = bpy.data.objects.new("m", mesh)
bpy.context.scene.collection.objects.link(obj)
mod = obj.modifiers.new("cache", "MESH_CACHE")
mod.cache_format = "PC2"
mod.filepath = path
mod.frame_start = start  # Blender ignores the header's start frame: the add-on must set this
for k in range(frames):
    bpy.context.scene.frame_set(int(start) + k)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    co = np.empty(nv * 3, dtype=np.float32)
    ev.vertices.foreach_get("co", co)
    assert np.array_equal(co.reshape(nv, 3), expected[k]), k
print("ok", frames)
"""


@pytest.mark.blender
def test_blender_mesh_cache_reads_our_pc2_bit_exactly(tmp_path):
    """The real reader: Blender's Mesh Cache modifier (bpy module) plays our file back exactly."""
    import subprocess
    import sys

    pos = _positions(frames=6, verts=5, seed=3)
    write_pc2(tmp_path / "c.pc2", pos, start_frame=7.0)
    np.save(tmp_path / "expected.npy", pos)
    script = tmp_path / "check.py"
    script.write_text(BLENDER_READS_PC2)
    proc = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "c.pc2"), "7", str(tmp_path / "expected.npy")],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0 and "ok 6" in proc.stdout, proc.stdout + proc.stderr
