"""``OUT/.cache``: outputs are hard links of the cache entries; pruning keeps what the last run uses."""

from __future__ import annotations

import json
import os

import pytest

from h2h.cli.main import main
from h2h.convert.cache import link_into, prune
from h2h.errors import H2HError


def _out_with_cache(tmp_path):
    """An output folder with two stage entries of which the summary uses one."""
    out = tmp_path / "out"
    used, stale = out / ".cache" / "retarget-aaaa", out / ".cache" / "retarget-bbbb"
    for entry, text in ((used, "new"), (stale, "old")):
        (entry / "dataset" / "meta").mkdir(parents=True)
        (entry / "labels.npz").write_text(text * 1000)
        (entry / "dataset" / "meta" / "info.json").write_text("{}")
    link_into(used / "labels.npz", out / "labels.npz")
    link_into(used / "dataset", out / "dataset")
    (out / "summary.json").write_text(json.dumps({"cache": {"retarget": used.name}}))
    return out, used, stale


def test_link_into_links_files_and_folders_atomically(tmp_path):
    out, used, _ = _out_with_cache(tmp_path)
    assert (out / "labels.npz").samefile(used / "labels.npz")
    assert os.stat(out / "labels.npz").st_nlink == 2
    assert (out / "dataset" / "meta" / "info.json").samefile(used / "dataset" / "meta" / "info.json")
    # linking again replaces the output (no "file exists"), and a rewrite of the output by an
    # atomic rename leaves the cache entry untouched
    link_into(used / "labels.npz", out / "labels.npz")
    tmp = out / "labels.tmp"
    tmp.write_text("edited")
    os.replace(tmp, out / "labels.npz")
    assert (used / "labels.npz").read_text() == "new" * 1000
    assert not [p for p in out.iterdir() if p.name.startswith(".labels.")]


def test_prune_removes_only_unused_entries(tmp_path):
    out, used, stale = _out_with_cache(tmp_path)
    dry = prune(out, dry_run=True)
    assert dry.removed == [stale] and dry.kept == [used] and stale.exists()
    assert dry.freed_bytes == 3000 + 2  # the stale files are linked nowhere else
    res = prune(out)
    assert not stale.exists() and used.exists()
    assert res.freed_bytes == 3002
    assert (out / "labels.npz").read_text() == "new" * 1000
    everything = prune(out, everything=True)
    assert everything.removed == [used] and everything.freed_bytes == 0  # the outputs still link them
    assert not (out / ".cache").exists() and (out / "labels.npz").is_file()


def test_prune_refuses_a_folder_without_cache_or_summary(tmp_path):
    with pytest.raises(H2HError, match="no .cache folder"):
        prune(tmp_path)
    (tmp_path / ".cache" / "recover-x").mkdir(parents=True)
    with pytest.raises(H2HError, match="--all"):
        prune(tmp_path)


def test_cli_cache_prune(tmp_path, capsys):
    out, used, stale = _out_with_cache(tmp_path)
    assert main(["cache", "prune", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["removed"] == [stale.name] and payload["kept"] == [used.name]
    assert main(["cache", "prune", str(tmp_path / "nothing")]) == 1
