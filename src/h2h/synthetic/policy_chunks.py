"""SYNTHETIC chunk data for PhysDex tests, benchmarks and the loss-storyline experiment.

Everything here is synthetic, not human-derived: smooth joint trajectories
``q_j(t) = c_j + a_j sin(2π f_j t + φ_j)`` per joint, with the centre/amplitude chosen so the
trajectory stays inside ``[lower, upper]`` (the embodiment's limits when given), and a flat
synthetic "image" whose colour encodes the episode's instruction. Items follow the chunk-loader
contract (``h2h.dataset.loader.ChunkDataset``): ``state``, relative ``actions``,
``action_is_pad`` (end-of-episode padding repeats the last state), ``instruction``, optional
``image``, ``episode_index``, ``frame_index``.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch

from h2h.artifacts import chunk_indices
from h2h.dataset.features import EGO_IMAGE, WRIST_IMAGE_PREFIX
from h2h.dataset.lerobot_v3 import EpisodeData, write_lerobot_v3

SYNTHETIC_INSTRUCTIONS = ("synthetic: reach the cup", "synthetic: pour water", "synthetic: wave both hands")


def _finite_limits(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J,) float64 limits [rad] with infinite ones replaced by -pi / +pi."""
    lo = np.where(np.isfinite(lower), lower, -np.pi).astype(np.float64)
    hi = np.where(np.isfinite(upper), upper, np.pi).astype(np.float64)
    return lo, hi


def synthetic_trajectories(
    n_episodes: int,
    length: int,
    lower: np.ndarray,
    upper: np.ndarray,
    fps: float = 30.0,
    seed: int = 0,
    amplitude_frac: float = 0.25,
) -> list[np.ndarray]:
    """Smooth SYNTHETIC joint trajectories ``(length, J)`` [rad] inside ``[lower, upper]``.

    Args:
        lower, upper: (J,) limits [rad] (infinite limits are treated as ±π).
        amplitude_frac: amplitude as a fraction of each joint's range.
    """
    rng = np.random.default_rng(seed)
    lo, hi = _finite_limits(lower, upper)
    rng_j = hi - lo
    t = np.arange(length) / fps  # (T,)
    out = []
    for _ in range(n_episodes):
        amp = amplitude_frac * rng_j * rng.uniform(0.3, 1.0, size=lo.shape)
        centre = rng.uniform(lo + amp + 0.05 * rng_j, hi - amp - 0.05 * rng_j)
        freq = rng.uniform(0.1, 0.5, size=lo.shape)  # [Hz]
        phase = rng.uniform(0, 2 * np.pi, size=lo.shape)
        q = centre + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)  # (T, J)
        out.append(q)
    return out


def synthetic_reaching_trajectories(
    n_episodes: int,
    length: int,
    lower: np.ndarray,
    upper: np.ndarray,
    n_tasks: int = 3,
    fps: float = 30.0,
    time_constant_s: float = 0.8,
    seed: int = 0,
) -> tuple[list[np.ndarray], list[int]]:
    """SYNTHETIC goal-reaching trajectories: each task has a goal posture ``g_k``; an episode of
    task ``k`` starts at a random posture and follows ``q(t) = g + (q0 - g) exp(-t / time_constant_s)``
    plus a small per-episode goal offset (unobservable noise). Future states are then (almost) a
    function of ``(q_t, task)``, so a policy can learn and generalise to held-out starts.

    Returns:
        ``(trajectories, task_ids)``: list of ``(length, J)`` arrays [rad] and the task of each.
    """
    rng = np.random.default_rng(seed)
    lo, hi = _finite_limits(lower, upper)
    span = hi - lo
    goals = rng.uniform(lo + 0.2 * span, hi - 0.2 * span, size=(n_tasks, lo.size))  # (K, J)
    t = np.arange(length) / fps
    decay = np.exp(-t / time_constant_s)[:, None]  # (T, 1)
    trajs, tasks = [], []
    for e in range(n_episodes):
        k = e % n_tasks
        q0 = rng.uniform(lo + 0.1 * span, hi - 0.1 * span)
        g = np.clip(goals[k] + 0.02 * span * rng.standard_normal(lo.size), lo, hi)
        trajs.append(g + (q0 - g) * decay)  # (T, J)
        tasks.append(k)
    return trajs, tasks


class SyntheticChunkDataset(torch.utils.data.Dataset):
    """SYNTHETIC chunk dataset over trajectories (one item per frame).

    Args:
        trajectories: list of ``(T_e, J)`` arrays [rad].
        horizon: chunk length H.
        image_size: ``(H, W)`` of the flat synthetic image, or None for no image.
        tasks: task id of each episode (instruction ``instructions[task]``); default ``e % n``.
        n_obs_steps: observed states per item (``past_states`` (n_obs_steps - 1, J) when > 1).
    """

    def __init__(
        self,
        trajectories: list[np.ndarray],
        horizon: int,
        image_size: tuple[int, int] | None = None,
        instructions: tuple[str, ...] = SYNTHETIC_INSTRUCTIONS,
        tasks: list[int] | None = None,
        n_obs_steps: int = 1,
    ):
        self.n_obs_steps = int(n_obs_steps)
        self.trajs = [np.asarray(q, dtype=np.float32) for q in trajectories]
        self.tasks = (
            list(tasks) if tasks is not None else [e % len(instructions) for e in range(len(self.trajs))]
        )
        self.horizon = horizon
        self.image_size = image_size
        self.instructions = instructions
        self.chunks = [chunk_indices(len(q), horizon) for q in self.trajs]  # (idx (T, H), is_pad (T, H))
        self.index = [(e, f) for e, q in enumerate(self.trajs) for f in range(len(q))]
        self.episode_indices = np.asarray([e for e, _ in self.index], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        e, f = self.index[i]
        q = self.trajs[e]
        fut, pad = self.chunks[e][0][f], self.chunks[e][1][f]  # (H,), (H,)
        item = {
            "state": torch.from_numpy(q[f].copy()),
            "actions": torch.from_numpy(q[fut] - q[f]),  # (H, J) relative
            "action_is_pad": torch.from_numpy(pad.copy()),
            "instruction": self.instructions[self.tasks[e]],
            "episode_index": e,
            "frame_index": f,
        }
        if self.n_obs_steps > 1:  # q_{t-K..t-1}, the first state repeated before the episode start
            item["past_states"] = torch.from_numpy(
                q[np.maximum(f - np.arange(self.n_obs_steps - 1, 0, -1), 0)]
            )
        if self.image_size is not None:
            item["image"] = (
                torch.from_numpy(task_colour(self.tasks[e])).view(3, 1, 1).expand(3, *self.image_size).clone()
            )
        return item


def task_colour(task: int) -> np.ndarray:
    """(3,) float32 RGB in [0, 1] of the flat SYNTHETIC image of a task."""
    return np.array([(task % 3) / 2.0, ((task // 3) % 3) / 2.0, 0.5], dtype=np.float32)


def write_synthetic_lerobot(
    root,
    trajectories: list[np.ndarray],
    tasks: list[int],
    joint_names,
    fps: int = 30,
    image_hw: tuple[int, int] | None = (64, 64),
    instructions: tuple[str, ...] = SYNTHETIC_INSTRUCTIONS,
    wrist_sides: tuple[str, ...] = (),
):
    """Write SYNTHETIC trajectories as a LeRobot v3.0 dataset with EXPORT's writer.

    Each episode's ego video (when ``image_hw``) is a flat frame of the task's colour; each wrist
    view ``observation.images.wrist_<side>`` (``wrist_sides``) is a flat frame of the colour's
    complement. Every frame's status is ``ok``. Returns the writer's ``ExportResult``.
    """

    keys = [EGO_IMAGE] + [f"{WRIST_IMAGE_PREFIX}{side}" for side in wrist_sides] if image_hw else []
    eps = []
    for q, k in zip(trajectories, tasks, strict=True):
        videos = {}
        for v, key in enumerate(keys):
            rgb = task_colour(k) if v == 0 else 1.0 - task_colour(k)
            frame = np.broadcast_to((255 * rgb).round().astype(np.uint8), (*image_hw, 3)).copy()
            videos[key] = itertools.repeat(frame, len(q))  # binds this episode's frame now
        eps.append(EpisodeData(q=np.asarray(q), task=instructions[k], status=["ok"] * len(q), videos=videos))
    return write_lerobot_v3(
        root, eps, list(joint_names), fps, video_hw={key: image_hw for key in keys} if keys else None
    )
