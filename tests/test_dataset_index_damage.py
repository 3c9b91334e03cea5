"""A damaged table index (flipped bytes, bit rot under an unchanged mtime, a truncated, deleted or
re-headed array, a damaged meta.json) is found when it opens, named in one line on stderr and rebuilt
to what the devkit gives; an intact index opens without reading its arrays."""
import os
import time

import numpy as np
import pytest

from openemma.data import open_dataset
from openemma.data import index as table_index

from .test_dataset_index import assert_index_equals_devkit

VERSION = "v1.0-mini"


@pytest.fixture
def demo_index(demo_root, tmp_path, monkeypatch):
    """The demo's index built into a cache of this test's own (the shared one stays intact), opened
    once more so that verified.json records every file, and a copy of its arrays as built."""
    monkeypatch.setenv("OPENEMMA_CACHE", str(tmp_path / "cache"))
    ds = open_dataset(demo_root, VERSION)
    # verified.json counts only files changed before it was written; where the kernel's clock is
    # coarse, the build's last rename and its record can share a tick, so the next open hashes once more
    time.sleep(0.02)
    open_dataset(demo_root, VERSION)
    folder = table_index.index_dir(str(demo_root), VERSION)
    return folder, {name: np.array(arr) for name, arr in ds.index.arrays.items()}


def _data_offset(path):
    with open(path, "rb") as fh:
        version = np.lib.format.read_magic(fh)
        table_index._HEADER_READERS[version](fh)
        return fh.tell()


def flip_bytes(path, keep_mtime: bool) -> None:
    """Flip bits in the first value's high bytes (an exponent bit of a float64); with keep_mtime, as bit
    rot would: size, mtime and inode as before."""
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[_data_offset(path) + 6] ^= 0x10
    with open(path, "r+b") as fh:  # in place: the same inode
        fh.write(data)
    if keep_mtime:
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
        after = path.stat()
        assert (after.st_size, after.st_mtime_ns, after.st_ino) == (st.st_size, st.st_mtime_ns, st.st_ino)


def rewrite_header(path, old: bytes, new: bytes) -> None:
    """A header that says another dtype or shape, of the same length (the file keeps its size)."""
    data = path.read_bytes()
    end = _data_offset(path)
    assert data[:end].count(old) == 1 and len(old) == len(new)
    path.write_bytes(data[:end].replace(old, new) + data[end:])


def _shape_text(arr) -> bytes:
    return f"'shape': {arr.shape}".encode()


DAMAGE = {
    "flipped bytes": ("ann_translation.npy", lambda p, a: flip_bytes(p, keep_mtime=False),
                      "holds other bytes than when built (its SHA-256 differs)"),
    "bit rot, mtime kept": ("ann_translation.npy", lambda p, a: flip_bytes(p, keep_mtime=True),
                            "holds other bytes than when built (its SHA-256 differs)"),
    "truncated": ("sd_translation.npy", lambda p, a: os.truncate(p, p.stat().st_size - 8),
                  "bytes long, {size} when built (truncated or overwritten)"),
    "deleted": ("sample_token.npy", lambda p, a: p.unlink(), "is missing"),
    "dtype in the header": ("ann_translation.npy", lambda p, a: rewrite_header(p, b"'<f8'", b"'<f4'"),
                            "has the header of a <f4 array of shape {shape}, a <f8 array of shape {shape} when built"),
    "shape in the header": ("ann_size.npy",
                            lambda p, a: rewrite_header(p, _shape_text(a), _shape_text(a).replace(b", 3)", b", 2)")),
                            "has the header of a <f8 array of shape {shape2}, a <f8 array of shape {shape} when built"),
    "magic overwritten": ("ann_visibility.npy", lambda p, a: p.write_bytes(b"\0" * 6 + p.read_bytes()[6:]),
                          "has a damaged header"),
    "meta.json": ("meta.json", lambda p, a: p.write_bytes(p.read_bytes().replace(b"scene-", b"scene_", 1)),
                  "holds other bytes than when built (its SHA-256 differs)"),
}


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_damage_is_named_on_stderr_and_rebuilt_to_the_devkits_data(kind, demo_root, demo_index, capsys):
    folder, built = demo_index
    name, damage, why = DAMAGE[kind]
    path = folder / name
    arr = built.get(path.stem)
    if arr is not None:
        shape2 = (*arr.shape[:-1], 2)
        why = why.format(size=arr.nbytes + _data_offset(path), shape=arr.shape, shape2=shape2)
    damage(path, arr)
    if kind in ("flipped bytes", "bit rot, mtime kept"):  # without the check a box would silently move
        assert not np.array_equal(np.load(path)[0], built[path.stem][0])
    capsys.readouterr()

    ds = open_dataset(demo_root, VERSION)

    err = capsys.readouterr().err
    first, rest = err.split("\n", 1)
    assert first.startswith(f"the table index file {path} ") and first.endswith("; rebuilding the index")
    assert why in first, first
    assert "indexing nuScenes v1.0-mini" in rest  # then the build's own progress
    assert set(ds.index.arrays) == set(built)
    for array_name, arr in built.items():
        np.testing.assert_array_equal(ds.index.arrays[array_name], arr, err_msg=array_name)
    assert_index_equals_devkit(demo_root, VERSION)
    assert "rebuilding" not in capsys.readouterr().err  # the rebuilt index opens clean


def test_a_warm_open_reads_no_array_and_a_touch_is_checked_once(demo_root, demo_index, monkeypatch, capsys):
    folder, built = demo_index
    hashed = []
    sha256 = table_index._sha256
    monkeypatch.setattr(table_index, "_sha256", lambda fh: hashed.append(os.path.basename(fh.name)) or sha256(fh))
    capsys.readouterr()
    open_dataset(demo_root, VERSION)
    assert hashed == []  # every array's stat is the verified one: only headers and sizes are read

    os.utime(folder / "ann_velocity.npy")  # touched, bytes intact: hashed, kept, not rebuilt
    open_dataset(demo_root, VERSION)
    assert hashed == ["ann_velocity.npy"]
    time.sleep(0.02)  # past the tick of the new record (see demo_index)
    open_dataset(demo_root, VERSION)
    assert hashed == ["ann_velocity.npy"]

    (folder / "verified.json").unlink()  # the way to have every file checked again
    ds = open_dataset(demo_root, VERSION)
    assert sorted(hashed[1:]) == sorted(f"{n}.npy" for n in built)
    assert capsys.readouterr().err == ""  # nothing was said or rebuilt
    for array_name, arr in built.items():
        np.testing.assert_array_equal(ds.index.arrays[array_name], arr, err_msg=array_name)


def test_a_path_with_control_characters_is_escaped_in_the_message(demo_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OPENEMMA_CACHE", str(tmp_path / "cache\x1b[31m"))
    open_dataset(demo_root, VERSION)
    folder = table_index.index_dir(str(demo_root), VERSION)
    (folder / "ann_token.npy").unlink()
    capsys.readouterr()
    open_dataset(demo_root, VERSION)
    first = capsys.readouterr().err.split("\n", 1)[0]
    assert "\x1b" not in first and "cache\\x1b[31m" in first and "ann_token.npy is missing" in first
