"""Atomic writes: nothing half-written on failure, normal permissions on success."""

from __future__ import annotations

import os
import stat
import zipfile

import numpy as np
import pytest

from h2h.atomic import atomic_dir, atomic_path, save_npz_atomic


def test_atomic_path_failure_leaves_previous_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_dir_replaces_whole_and_survives_failure(tmp_path):
    root = tmp_path / "ds"
    with atomic_dir(root) as tmp:
        (tmp / "a").write_text("1")
    with pytest.raises(RuntimeError), atomic_dir(root) as tmp:
        (tmp / "b").write_text("2")
        raise RuntimeError("crash")
    assert sorted(p.name for p in root.iterdir()) == ["a"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_outputs_get_umask_permissions(tmp_path):
    mask = os.umask(0o022)
    try:
        f = save_npz_atomic(tmp_path / "x.npz", a=np.arange(3))
        with atomic_dir(tmp_path / "d"):
            pass
    finally:
        os.umask(mask)
    assert stat.S_IMODE(f.stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755
    np.testing.assert_array_equal(np.load(f)["a"], np.arange(3))


def test_npz_auto_deflates_only_where_it_pays(tmp_path):
    """``compressed="auto"``: every member reads back equal (dtype too); a noisy float array is
    stored, a mostly-zero one, strings and small members are deflated."""
    rng = np.random.default_rng(0)
    arrays = {
        "q": np.cumsum(rng.normal(size=(1800, 60)), axis=0),  # (T, J) trajectories: ~40% gain only
        "correction": np.where(rng.random((1800, 30)) < 0.01, rng.normal(size=(1800, 30)), 0.0),
        "status": np.array(["ok"] * 1800),
        "fps": np.array(30.0),
    }
    path = save_npz_atomic(tmp_path / "a.npz", compressed="auto", **arrays)
    with np.load(path) as z:
        for k, v in arrays.items():
            assert z[k].dtype == v.dtype
            np.testing.assert_array_equal(z[k], v)
    kinds = {i.filename: i.compress_type for i in zipfile.ZipFile(path).infolist()}
    assert kinds["q.npy"] == zipfile.ZIP_STORED
    assert {kinds[k] for k in ("correction.npy", "status.npy", "fps.npy")} == {zipfile.ZIP_DEFLATED}
    stored = save_npz_atomic(tmp_path / "b.npz", compressed=False, **arrays)
    assert path.stat().st_size < stored.stat().st_size
