"""Policy server over ZeroMQ (REQ/REP), a client, and a round-trip latency measurement.

Wire protocol (all messages multipart; no pickle):

* request  ``[header, state, image?, past_states?]``: ``header`` is UTF-8 JSON
  ``{"cmd": "predict", "instruction": str, "state_shape": [B, 60], "image_shape": [B, (V,) 3, H, W] | null,
  "image_dtype": "uint8" | "float32", "past_shape": [B, K, 60] | null, "num_steps": int | null,
  "seed": int | null}`` (``past_states``: q_{t-K..t-1} float32 for a policy with ``n_obs_steps`` = K + 1)
  (``seed`` fixes the start noise z0 = randn(B, H, 60) of a torch.Generator: reproducible chunks);
  ``state`` raw float32 bytes [rad]; ``image`` raw bytes (uint8 0..255 or float32 0..1), C-order.
* reply ``[header, chunk]``: ``{"ok": true, "shape": [B, H, 60], "server_ms": float}`` and the
  absolute joint chunk q̂_{t+1..t+H} as raw float32 bytes [rad]; or ``[{"ok": false, "error": str}]``.
* ``{"cmd": "info"}`` returns horizon, action_dim, num_inference_steps and the image size;
  ``{"cmd": "stop"}`` makes the server return from :meth:`PolicyServer.serve`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from h2h.errors import PolicyError

DEFAULT_ADDRESS = "tcp://127.0.0.1:5555"


class PolicyServer:
    """Serve a ``PhysDexPolicy`` on a ZeroMQ REP socket.

    Args:
        policy: the policy (put in eval mode).
        address: ZeroMQ endpoint to bind, e.g. ``tcp://0.0.0.0:5555``.
    """

    def __init__(self, policy, address: str = DEFAULT_ADDRESS):
        self.policy = policy.eval()
        self.address = address
        self.n_served = 0

    def _handle(self, frames: list[bytes]) -> list[bytes]:
        import torch

        head = json.loads(frames[0].decode())
        cmd = head.get("cmd", "predict")
        cfg = self.policy.config
        if cmd == "info":
            return [
                json.dumps(
                    {
                        "ok": True,
                        "horizon": cfg.horizon,
                        "action_dim": cfg.action_dim,
                        "num_inference_steps": cfg.num_inference_steps,
                        "image_size": list(cfg.encoder.image_size) if cfg.encoder.use_image else None,
                        "cameras": list(cfg.encoder.cameras) if cfg.encoder.use_image else [],
                        "n_obs_steps": cfg.n_obs_steps,
                    }
                ).encode()
            ]
        if cmd != "predict":
            raise PolicyError(f"unknown command {cmd!r}; valid commands are: predict, info, stop")
        state = np.frombuffer(frames[1], dtype=np.float32).reshape(head["state_shape"])
        obs = {"state": torch.from_numpy(state.copy()), "instruction": head.get("instruction", "")}
        if head.get("image_shape") is not None:
            if len(frames) < 3:
                raise PolicyError("header announces an image but the request has no image frame")
            dt = np.uint8 if head.get("image_dtype", "uint8") == "uint8" else np.float32
            img = np.frombuffer(frames[2], dtype=dt).reshape(head["image_shape"])
            obs["image" if img.ndim == 4 else "images"] = torch.from_numpy(img.copy())
        if head.get("past_shape") is not None:
            past = np.frombuffer(frames[-1], dtype=np.float32).reshape(head["past_shape"])
            obs["past_states"] = torch.from_numpy(past.copy())
        noise = None
        if head.get("seed") is not None:
            gen = torch.Generator().manual_seed(int(head["seed"]))
            noise = torch.randn(state.shape[0], cfg.horizon, cfg.action_dim, generator=gen)
        t0 = time.perf_counter()
        chunk = self.policy.predict_action_chunk(obs, noise=noise, num_steps=head.get("num_steps"))
        ms = 1000.0 * (time.perf_counter() - t0)
        arr = chunk.cpu().numpy().astype(np.float32)
        return [json.dumps({"ok": True, "shape": list(arr.shape), "server_ms": ms}).encode(), arr.tobytes()]

    def serve(self, max_requests: int | None = None, ready=None) -> int:
        """Answer requests until ``stop`` (or ``max_requests``); returns the number served.

        Args:
            max_requests: stop after this many replies (None: run until a ``stop`` command).
            ready: optional ``threading.Event`` set once the socket is bound.
        """
        import zmq

        ctx = zmq.Context.instance()
        sock = ctx.socket(zmq.REP)
        sock.setsockopt(zmq.LINGER, 0)
        try:
            sock.bind(self.address)
        except zmq.ZMQError as err:
            sock.close()
            raise PolicyError(f"cannot bind {self.address}: {err}; pick another --port") from err
        if ready is not None:
            ready.set()
        try:
            while max_requests is None or self.n_served < max_requests:
                frames = sock.recv_multipart()
                try:
                    if json.loads(frames[0].decode()).get("cmd") == "stop":
                        sock.send_multipart([b'{"ok": true, "stopped": true}'])
                        break
                    reply = self._handle(frames)
                except Exception as err:  # report to the client, keep serving
                    reply = [json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}"}).encode()]
                sock.send_multipart(reply)
                self.n_served += 1
        finally:
            sock.close()
        return self.n_served


class PolicyClient:
    """Client of :class:`PolicyServer`.

    Args:
        address: endpoint to connect to.
        timeout_ms: receive timeout; a slower reply raises ``PolicyError``.
    """

    def __init__(self, address: str = DEFAULT_ADDRESS, timeout_ms: int = 10_000):
        self.address = address
        self.timeout_ms = timeout_ms
        self._sock = self._connect()
        self.last_server_ms: float | None = None

    def _connect(self):
        import zmq

        sock = zmq.Context.instance().socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, self.timeout_ms)
        sock.connect(self.address)
        return sock

    def _call(self, frames: list[bytes]) -> list[bytes]:
        import zmq

        self._sock.send_multipart(frames)
        try:
            reply = self._sock.recv_multipart()
        except zmq.Again as err:
            # A REQ socket that missed its reply cannot send again: start a fresh one.
            self._sock.close()
            self._sock = self._connect()
            raise PolicyError(
                f"no reply from policy server at {self.address}; is `h2h serve` running?"
            ) from err
        head = json.loads(reply[0].decode())
        if not head.get("ok"):
            raise PolicyError(f"policy server error: {head.get('error')}")
        return reply

    def info(self) -> dict:
        """Server's policy info (horizon, action_dim, steps, image size)."""
        return json.loads(self._call([json.dumps({"cmd": "info"}).encode()])[0].decode())

    def predict(
        self,
        state: np.ndarray,
        instruction: str,
        image: np.ndarray | None = None,
        num_steps: int | None = None,
        seed: int | None = None,
        past_states: np.ndarray | None = None,
    ) -> np.ndarray:
        """Absolute joint chunk ``(B, H, 60)`` [rad] for ``state`` (60,) or (B, 60).

        Args:
            image: (3, H, W) or (B, 3, H, W), or several views (B, V, 3, H, W); uint8 0..255 or
                float 0..1.
            past_states: (K, 60) or (B, K, 60) q_{t-K..t-1} [rad] for a policy with n_obs_steps = K + 1.
            num_steps: Euler steps (default: the served policy's config).
            seed: seed of the start noise (None: random).
        """
        s = np.ascontiguousarray(np.atleast_2d(np.asarray(state, dtype=np.float32)))
        head = {
            "cmd": "predict",
            "instruction": instruction,
            "state_shape": list(s.shape),
            "image_shape": None,
            "past_shape": None,
            "num_steps": num_steps,
            "seed": seed,
        }
        frames = [b"", s.tobytes()]
        if image is not None:
            img = np.asarray(image)
            img = img[None] if img.ndim == 3 else img  # one sample: (3, H, W) -> (1, 3, H, W)
            img = np.ascontiguousarray(img if img.dtype == np.uint8 else img.astype(np.float32))
            head.update(
                image_shape=list(img.shape), image_dtype="uint8" if img.dtype == np.uint8 else "float32"
            )
            frames.append(img.tobytes())
        if past_states is not None:
            p = np.asarray(past_states, dtype=np.float32)
            p = np.ascontiguousarray(p[None] if p.ndim == 2 else p)  # (B, K, 60)
            head["past_shape"] = list(p.shape)
            frames.append(p.tobytes())
        frames[0] = json.dumps(head).encode()
        reply = self._call(frames)
        rh = json.loads(reply[0].decode())
        self.last_server_ms = float(rh["server_ms"])
        return np.frombuffer(reply[1], dtype=np.float32).reshape(rh["shape"])

    def stop_server(self) -> None:
        """Ask the server to return from ``serve``."""
        self._call([json.dumps({"cmd": "stop"}).encode()])

    def close(self) -> None:
        self._sock.close()


@dataclass(frozen=True)
class Latency:
    """Latency statistics [ms] over ``n`` requests (after warm-up)."""

    n: int
    mean_ms: float
    p50_ms: float
    p90_ms: float
    p99_ms: float
    max_ms: float
    server_mean_ms: float | None

    def to_dict(self) -> dict:
        return asdict(self)


def latency_stats(samples_ms: list[float], server_ms: list[float] | None = None) -> Latency:
    a = np.asarray(samples_ms, dtype=np.float64)
    return Latency(
        int(a.size),
        float(a.mean()),
        float(np.percentile(a, 50)),
        float(np.percentile(a, 90)),
        float(np.percentile(a, 99)),
        float(a.max()),
        float(np.mean(server_ms)) if server_ms else None,
    )


def measure_latency(
    client: PolicyClient,
    state: np.ndarray,
    instruction: str,
    image: np.ndarray | None = None,
    n: int = 50,
    warmup: int = 5,
) -> Latency:
    """Round-trip latency of ``client.predict`` (client clock), plus the server's inference time."""
    for _ in range(warmup):
        client.predict(state, instruction, image)
    rt, srv = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        client.predict(state, instruction, image)
        rt.append(1000.0 * (time.perf_counter() - t0))
        srv.append(client.last_server_ms)
    return latency_stats(rt, srv)
