"""Benchmark h2h forward kinematics against the anchors, on the same URDF and the same sites.

1. numpy FK of all site poses (positions + rotations) at a batch of N configurations, in
   configurations/s, next to Pinocchio called per configuration in a Python loop the way users
   call it (``forwardKinematics`` + ``updateFramePlacements``, then the site poses copied out of
   ``data.oMf`` into arrays). Target ratio >= 10.
2. torch FK forward+backward at a batch of (256, 40, J) in float32 on CPU, next to
   ``pytorch_kinematics`` (``build_chain_from_urdf``, ``forward_kinematics`` of the same frames).
   Target ratio >= 3.

Uses the PrimeU URDF (``src/h2h/robots/primeu/primeu.urdf``) when it exists, else the Wuji hand
from ``../shared/data``. ``--json`` prints one JSON object. The machine may be shared: ours and
the anchor run interleaved ``--repeats`` times; ``ratio`` compares the best run of each (the
``timeit`` convention), ``ratio_paired_median`` is the median of the per-pair ratios.

Usage: ``python benchmarks/bench_fk.py --json``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PRIMEU_URDF = REPO / "src" / "h2h" / "robots" / "primeu" / "primeu.urdf"


def _find_wuji() -> Path | None:
    for base in (os.environ.get("H2H_SHARED"), REPO.parent / "shared", REPO.parent.parent / "shared"):
        if base and (Path(base) / "data" / "wuji-hand" / "urdf" / "right.urdf").exists():
            return Path(base) / "data" / "wuji-hand" / "urdf" / "right.urdf"
    return None


def _robot(which: str):
    """(name, urdf_path, KinematicModel, site names that are URDF links) for the benchmark."""
    from h2h.kinematics import KinematicModel

    if which in ("auto", "primeu") and PRIMEU_URDF.exists():
        model = KinematicModel.from_urdf(PRIMEU_URDF)
        try:  # the embodiment's sites; the PrimeU URDF carries each one as a fixed leaf link
            from h2h.embodiment import load_primeu

            sites = tuple(s for s in load_primeu().sites if s in model.link_names)
        except Exception:  # noqa: BLE001 - fall back to every fixed leaf link
            parents = {model.parent_link(n) for n in model.link_names}
            sites = tuple(n for n in model.link_names if n not in parents)
        return "primeu", PRIMEU_URDF, model, sites
    if which == "primeu":
        raise SystemExit(f"{PRIMEU_URDF} not found; run `h2h robot build` or use --robot wuji")
    wuji = _find_wuji()
    if wuji is None:
        raise SystemExit("neither the PrimeU URDF nor ../shared/data/wuji-hand is present")
    model = KinematicModel.from_urdf(wuji)
    return "wuji-hand-right", wuji, model, tuple(n for n in model.link_names if n.endswith("tip_link"))


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _paired_times(ours, anchor, repeats: int) -> dict:
    """Interleaved runs (load changes on a shared machine hit both sides alike).

    Returns best-of-N times (the ``timeit`` convention: the least disturbed run), median times,
    and the median of the per-pair ratios ``anchor / ours``.
    """
    ours(), anchor()  # warm-up
    t_ours, t_anchor = [], []
    for _ in range(repeats):
        t_ours.append(_timed(ours))
        t_anchor.append(_timed(anchor))
    return {
        "ours_min": min(t_ours),
        "anchor_min": min(t_anchor),
        "ours_median": statistics.median(t_ours),
        "anchor_median": statistics.median(t_anchor),
        "paired_median_ratio": statistics.median(a / o for o, a in zip(t_ours, t_anchor, strict=True)),
    }


def bench_numpy(urdf: Path, model, sites, batch: int, n_loop: int, repeats: int) -> dict:
    import pinocchio as pin

    from h2h.kinematics import NumpyFK

    rng = np.random.default_rng(0)
    Q = rng.uniform(model.lower, model.upper, size=(batch, model.dof))
    fk = NumpyFK(model, sites=sites)

    pm = pin.buildModelFromUrdf(str(urdf))
    pd = pm.createData()
    qidx = [pm.joints[pm.getJointId(n)].idx_q for n in model.joint_names]
    fids = [pm.getFrameId(n, pin.FrameType.BODY) for n in sites]
    Qp = np.zeros((n_loop, pm.nq))
    Qp[:, qidx] = Q[:n_loop]
    pos = np.empty((n_loop, len(sites), 3))
    rot = np.empty((n_loop, len(sites), 3, 3))

    def pin_loop() -> None:
        for i in range(n_loop):
            pin.forwardKinematics(pm, pd, Qp[i])
            pin.updateFramePlacements(pm, pd)
            for k, f in enumerate(fids):
                M = pd.oMf[f]
                pos[i, k] = M.translation
                rot[i, k] = M.rotation

    def pin_fk_only() -> None:
        for i in range(n_loop):
            pin.forwardKinematics(pm, pd, Qp[i])
            pin.updateFramePlacements(pm, pd)

    # the Pinocchio loop covers n_loop configs: scale its time to the batch for the ratio
    tm = _paired_times(lambda: fk.site_poses(Q), pin_loop, repeats)
    t_pin_fk = min(_timed(pin_fk_only) for _ in range(max(1, repeats // 2)))
    ours_pos, ours_rot = fk.site_poses(Q[:n_loop])
    ours, anchor = batch / tm["ours_min"], n_loop / tm["anchor_min"]
    return {
        "batch": batch,
        "h2h_configs_per_s": ours,
        "anchor": "pinocchio forwardKinematics + updateFramePlacements per config in a Python loop, "
        "site poses (translation + rotation) copied out of data.oMf",
        "anchor_configs_per_s": anchor,
        "anchor_loop_configs": n_loop,
        "anchor_fk_only_configs_per_s": n_loop / t_pin_fk,
        "ratio": ours / anchor,
        "ratio_paired_median": tm["paired_median_ratio"] * batch / n_loop,
        "h2h_configs_per_s_median": batch / tm["ours_median"],
        "anchor_configs_per_s_median": n_loop / tm["anchor_median"],
        "ratio_vs_fk_only": ours / (n_loop / t_pin_fk),
        "target_ratio": 10.0,
        "max_abs_diff_pos_m": float(np.abs(ours_pos - pos).max()),
        "max_abs_diff_rot": float(np.abs(ours_rot - rot).max()),
    }


def bench_torch(urdf: Path, model, sites, batch_shape: tuple[int, int], repeats: int) -> dict:
    import pytorch_kinematics as pk
    import torch

    from h2h.kinematics import TorchFK

    torch.manual_seed(0)
    J = model.dof
    lo, hi = torch.tensor(model.lower), torch.tensor(model.upper)
    q0 = (lo + (hi - lo) * torch.rand(*batch_shape, J, dtype=torch.float64)).float()
    tfk = TorchFK(model, sites=sites, dtype=torch.float32)
    q_ours = q0.clone().requires_grad_(True)

    def ours() -> None:
        q_ours.grad = None
        pos, rot = tfk(q_ours)
        (pos.sum() + rot.sum()).backward()

    chain = pk.build_chain_from_urdf(urdf.read_bytes()).to(dtype=torch.float32)
    pk_names = chain.get_joint_parameter_names()
    col = [model.joint_index(n) for n in pk_names]
    q_pk = q0.reshape(-1, J)[:, col].clone().requires_grad_(True)  # pk's own joint order
    frame_idx = chain.get_frame_indices(*sites)

    def theirs() -> None:
        q_pk.grad = None
        out = chain.forward_kinematics(q_pk, frame_indices=frame_idx)
        loss = sum(out[n].get_matrix()[:, :3, :].sum() for n in sites)
        loss.backward()

    tm = _paired_times(ours, theirs, repeats)
    t_ours, t_pk = tm["ours_min"], tm["anchor_min"]
    with torch.no_grad():
        pos, _ = tfk(q0.reshape(-1, J)[:256])
        out = chain.forward_kinematics(q_pk[:256].detach(), frame_indices=frame_idx)
        pos_pk = torch.stack([out[n].get_matrix()[:, :3, 3] for n in sites], dim=1)
    # gradients agree too (same loss on both sides)
    g_diff = (q_ours.grad.reshape(-1, J)[:, col] - q_pk.grad).abs().max().item()
    return {
        "batch_shape": [*batch_shape, J],
        "dtype": "float32",
        "device": "cpu",
        "torch_threads": torch.get_num_threads(),
        "h2h_forward_backward_ms": t_ours * 1e3,
        "anchor": f"pytorch_kinematics {getattr(pk, '__version__', '0.10.0')} build_chain_from_urdf + "
        "forward_kinematics(frame_indices=sites) + backward",
        "anchor_forward_backward_ms": t_pk * 1e3,
        "h2h_configs_per_s": float(np.prod(batch_shape)) / t_ours,
        "anchor_configs_per_s": float(np.prod(batch_shape)) / t_pk,
        "ratio": t_pk / t_ours,
        "ratio_paired_median": tm["paired_median_ratio"],
        "h2h_forward_backward_ms_median": tm["ours_median"] * 1e3,
        "anchor_forward_backward_ms_median": tm["anchor_median"] * 1e3,
        "target_ratio": 3.0,
        "max_abs_diff_pos_m": (pos - pos_pk).abs().max().item(),
        "max_abs_diff_grad": g_diff,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--robot", choices=["auto", "primeu", "wuji"], default="auto")
    ap.add_argument("--batch", type=int, default=10_000, help="numpy FK batch size")
    ap.add_argument("--pin-loop", type=int, default=2_000, help="configs in the Pinocchio Python loop")
    ap.add_argument("--torch-batch", type=int, nargs=2, default=(256, 40), metavar=("B", "H"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch intra-op threads for both sides (default 1: multi-threaded OpenMP kernels time "
        "erratically on a loaded shared CPU; 0 keeps torch's default)",
    )
    ap.add_argument("--only", choices=["numpy", "torch"], default=None, help="run one case only")
    args = ap.parse_args()

    name, urdf, model, sites = _robot(args.robot)
    result = {
        "benchmark": "fk",
        "robot": name,
        "urdf": str(urdf.relative_to(REPO) if urdf.is_relative_to(REPO) else urdf),
        "dof": model.dof,
        "n_sites": len(sites),
        "sites": list(sites),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "load_avg_1m": os.getloadavg()[0],
        },
        "note": "ours and the anchor run interleaved --repeats times; throughputs and `ratio` use the "
        "best run of each (timeit convention), `ratio_paired_median` the median of per-pair ratios; on "
        "a shared CPU compare ratios, not absolute numbers",
    }
    cases = {"numpy_fk": ("numpy_vs_pinocchio_loop", 10.0), "torch_fk": ("torch_vs_pytorch_kinematics", 3.0)}
    if args.only != "torch":
        pin_loop = min(args.pin_loop, args.batch)
        result["numpy_fk"] = bench_numpy(urdf, model, sites, args.batch, pin_loop, args.repeats)
    if args.only != "numpy":
        if args.torch_threads > 0:
            import torch

            torch.set_num_threads(args.torch_threads)
        result["torch_fk"] = bench_torch(
            urdf, model, sites, tuple(args.torch_batch), max(1, args.repeats // 2)
        )
    result["ratios"] = {label: result[key]["ratio"] for key, (label, _) in cases.items() if key in result}
    result["targets_met"] = {
        label: result[key]["ratio"] >= target for key, (label, target) in cases.items() if key in result
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"robot {name} ({model.dof} DoF, {len(sites)} sites), {urdf}")
    if "numpy_fk" in result:
        n = result["numpy_fk"]
        print(
            f"numpy FK  N={n['batch']}: {n['h2h_configs_per_s']:,.0f} cfg/s   pinocchio loop "
            f"{n['anchor_configs_per_s']:,.0f} cfg/s   ratio {n['ratio']:.1f}x (target 10x)"
        )
    if "torch_fk" in result:
        t = result["torch_fk"]
        print(
            f"torch FK+bwd {tuple(t['batch_shape'])}: {t['h2h_forward_backward_ms']:.1f} ms   "
            f"pytorch_kinematics {t['anchor_forward_backward_ms']:.1f} ms   "
            f"ratio {t['ratio']:.1f}x (target 3x)"
        )


if __name__ == "__main__":
    main()
