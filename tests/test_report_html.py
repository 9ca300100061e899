"""The HTML quality report: built from labels, self-contained, and rendered by headless Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from h2h.artifacts import Labels
from h2h.report.html import EpisodeInputs, build_report, find_episodes


def _synthetic_labels(T: int = 60, J: int = 6) -> Labels:
    t = np.arange(T) / 30.0
    q = 0.3 * np.sin(t[:, None] * np.arange(1, J + 1))  # (T, J)
    status = np.array(["ok"] * T, dtype=object)
    status[10:13] = "degraded"
    status[40] = "failed"
    reason = np.where(status == "ok", "", "synthetic test reason").astype(str)
    return Labels(
        joint_names=tuple(f"j{i}" for i in range(J)),
        timestamps_s=t,
        q=q,
        status=status.astype(str),
        fps=30.0,
        robot="synthetic_test_robot",
        status_reason=reason,
        diagnostics={
            "fingertip_error_mm": np.abs(np.random.default_rng(0).normal(2, 1, (T, 2, 5))),
            "wrist_error_mm": np.abs(np.random.default_rng(1).normal(1, 0.3, (T, 2))),
            "limit_active": np.zeros((T, J), bool),
        },
    )


def test_report_is_self_contained_and_lists_bad_frames(tmp_path):
    ep_dir = tmp_path / "episode_000_synthetic"
    _synthetic_labels().save(ep_dir / "labels.npz")
    episodes = find_episodes(tmp_path)
    assert len(episodes) == 1
    out = build_report(episodes, tmp_path / "report.html")
    text = out.read_text()
    assert "http://" not in text and "https://" not in text  # nothing external
    assert text.count("data:image/png;base64,") >= 2
    assert "synthetic test reason" in text
    assert "degraded: 3" in text and "failed: 1" in text


def test_report_without_labels_is_a_clear_error(tmp_path):
    from h2h.errors import H2HError

    with pytest.raises(H2HError, match="no labels.npz"):
        find_episodes(tmp_path)


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_report_renders_plots_in_headless_chromium(tmp_path):
    labels = _synthetic_labels()
    out = build_report([EpisodeInputs("synthetic", labels)], tmp_path / "report.html")
    # Append a probe that counts decoded images after load, then read the DOM back.
    probe = tmp_path / "probe.html"
    probe.write_text(
        out.read_text().replace(
            "</body>",
            "<div id='probe'></div><script>window.addEventListener('load',()=>{const im=[...document.images];"
            "document.getElementById('probe').textContent='loaded='+im.filter(i=>i.complete&&i.naturalWidth>100)"
            ".length+' total='+im.length;});</script></body>",
        )
    )
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'chrome'}",
        "--virtual-time-budget=5000",
    ]
    dom = subprocess.run(
        ["chromium", *flags, "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120
    ).stdout
    m = re.search(r"loaded=(\d+) total=(\d+)", dom)
    assert m, dom[-500:]
    assert int(m.group(2)) >= 2 and m.group(1) == m.group(2)
    shot = tmp_path / "shot.png"
    subprocess.run(
        ["chromium", *flags, "--window-size=1200,1600", f"--screenshot={shot}", out.as_uri()],
        capture_output=True,
        timeout=120,
    )
    assert shot.exists() and shot.stat().st_size > 10_000
