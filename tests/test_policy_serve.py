"""Policy server/client over ZeroMQ: replies match direct inference; errors are reported."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
import torch

from h2h.errors import PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.modeling import PhysDexPolicy
from h2h.policy.serve import PolicyClient, PolicyServer, measure_latency


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(params=[1, 2], ids=["q_t", "history"])
def served(request):
    cfg = PhysDexConfig.from_dict(
        {
            "horizon": 8,
            "n_action_steps": 4,
            "num_inference_steps": 1,
            "n_obs_steps": request.param,
            "encoder": {"image_size": [32, 32], "cnn_channels": [8]},
            "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
        }
    )
    torch.manual_seed(0)
    pol = PhysDexPolicy(cfg)
    for p in pol.dit.parameters():
        torch.nn.init.normal_(p, std=0.1)
    addr = f"tcp://127.0.0.1:{_free_port()}"
    server = PolicyServer(pol, addr)
    ready = threading.Event()
    th = threading.Thread(target=server.serve, kwargs={"ready": ready}, daemon=True)
    th.start()
    assert ready.wait(10)
    client = PolicyClient(addr, timeout_ms=20_000)
    yield pol, client
    client.stop_server()
    client.close()
    th.join(10)
    assert not th.is_alive()


def test_server_reply_matches_direct_inference(served):
    pol, client = served
    info = client.info()
    assert info["horizon"] == 8 and info["action_dim"] == 60 and info["image_size"] == [32, 32]
    rng = np.random.default_rng(0)
    state = rng.uniform(-0.5, 0.5, 60).astype(np.float32)
    image = rng.integers(0, 256, size=(3, 32, 32), dtype=np.uint8)
    obs = {"state": torch.from_numpy(state), "instruction": "pour water", "image": torch.from_numpy(image)}
    past = None
    if info["n_obs_steps"] == 2:
        past = (state - 0.01)[None]  # (K=1, 60)
        obs["past_states"] = torch.from_numpy(past)
        assert not np.array_equal(
            client.predict(state, "pour water", image, seed=7, past_states=past + 0.1),
            client.predict(state, "pour water", image, seed=7, past_states=past),
        )
    chunk = client.predict(state, "pour water", image, seed=7, past_states=past)
    assert chunk.shape == (1, 8, 60) and chunk.dtype == np.float32
    noise = torch.randn(1, 8, 60, generator=torch.Generator().manual_seed(7))
    direct = pol.predict_action_chunk(obs, noise=noise).numpy()
    np.testing.assert_array_equal(chunk, direct)
    assert not np.array_equal(client.predict(state, "pour water", image, seed=8, past_states=past), chunk)
    if past is not None:
        return
    lat = measure_latency(client, state, "pour water", image, n=5, warmup=1)
    assert lat.n == 5 and lat.mean_ms > 0 and lat.server_mean_ms is not None
    assert lat.server_mean_ms <= lat.mean_ms + 1e-6


def test_server_reports_errors_and_keeps_serving(served):
    pol, client = served
    past = np.zeros((1, 60), np.float32) if pol.config.n_obs_steps == 2 else None
    with pytest.raises(PolicyError, match="joints"):
        client.predict(np.zeros(59, np.float32), "x", np.zeros((3, 32, 32), np.uint8), past_states=past)
    with pytest.raises(PolicyError, match="no 'image'"):
        client.predict(np.zeros(60, np.float32), "x", past_states=past)
    if past is not None:
        with pytest.raises(PolicyError, match="no 'past_states'"):
            client.predict(np.zeros(60, np.float32), "x", np.zeros((3, 32, 32), np.uint8))
    img = np.zeros((3, 32, 32), np.uint8)
    assert client.predict(np.zeros(60, np.float32), "x", img, past_states=past).shape == (1, 8, 60)


def test_client_times_out_without_server():
    client = PolicyClient(f"tcp://127.0.0.1:{_free_port()}", timeout_ms=200)
    with pytest.raises(PolicyError, match="no reply"):
        client.info()
    client.close()
