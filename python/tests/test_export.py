"""`maca export`: the exported actor gives the actions `maca rollout --checkpoint` flies."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import maca

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))


@pytest.fixture(scope="module")
def exported(run_maca, trained_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "actor.safetensors"
    report = json.loads(run_maca("export", "--checkpoint", trained_run, "--out", out, "--json").stdout)
    assert report["obs_dim"] == 38 and report["scenario"] == "2u1o"
    return out


def _episode_actions(run_maca, trained_run, tmp_path, seed):
    trace = tmp_path / f"t{seed}.json"
    run_maca("rollout", "--checkpoint", trained_run, "--seed", seed, "--trace", trace)
    return json.loads(trace.read_text())


def _check_actor(actor, scenario, trace):
    env = maca.parallel_env(scenario)
    obs, _ = env.reset(seed=trace["seed"])
    worst = 0.0
    for step in trace["steps"][1:]:
        got = np.asarray(actor(np.stack([obs[a] for a in env.agents])), dtype=np.float64)
        want = np.array([u["policy_action"] for u in step["uavs"]])
        worst = max(worst, float(np.abs(got - want).max()))
        obs, *_ = env.step({f"uav_{i}": np.array([u["action"]], np.float32) for i, u in enumerate(step["uavs"])})
    assert worst <= 1e-5, worst
    assert not env.agents


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numpy_actor_matches_maca_rollout(run_maca, trained_run, exported, tmp_path, seed):
    pytest.importorskip("safetensors")
    from numpy_actor import NumpyActor

    actor = NumpyActor(str(exported))
    assert actor.scenario["name"] == "2u1o"
    _check_actor(actor, actor.scenario, _episode_actions(run_maca, trained_run, tmp_path, seed))


def test_torch_actor_matches_maca_rollout(run_maca, trained_run, exported, tmp_path):
    torch = pytest.importorskip("torch", reason="torch is not installed: SKIPPED (the numpy test covers the file)")
    from torch_actor import MacaActor

    actor = MacaActor.load(str(exported))

    def act(obs):
        with torch.no_grad():
            return actor(torch.from_numpy(obs)).numpy()

    _check_actor(act, actor.scenario, _episode_actions(run_maca, trained_run, tmp_path, 5))


def test_metadata_describes_the_actor(exported):
    safetensors = pytest.importorskip("safetensors")
    with safetensors.safe_open(str(exported), "np") as f:
        meta = f.metadata()
        shapes = {k: f.get_tensor(k).shape for k in f.keys()}
    h = int(meta["hidden"])
    assert meta["format"] == "maca-actor" and meta["obs_dim"] == "38"
    assert shapes == {"l1.weight": (h, 38), "l1.bias": (h,), "l2.weight": (h, h), "l2.bias": (h,),
                      "out.weight": (1, h), "out.bias": (1,)}
    assert json.loads(meta["layout"])["dim"] == 38
    assert json.loads(meta["scenario"]) == maca.scenario("2u1o")


def test_export_of_a_missing_checkpoint_fails_cleanly(run_maca, tmp_path):
    out = tmp_path / "actor.safetensors"
    proc = run_maca("export", "--checkpoint", tmp_path / "nope", "--out", out, check=False)
    assert proc.returncode != 0
    assert "no such checkpoint" in proc.stderr
    assert not out.exists()


@pytest.fixture(scope="module")
def exported_onnx(run_maca, trained_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "actor.onnx"
    report = json.loads(
        run_maca("export", "--checkpoint", trained_run, "--format", "onnx", "--out", out, "--json").stdout
    )
    assert report["format"] == "onnx" and report["obs_dim"] == 38
    return out


@pytest.mark.parametrize("seed", [0, 3])
def test_onnx_actor_matches_maca_rollout(run_maca, trained_run, exported_onnx, tmp_path, seed):
    ort = pytest.importorskip("onnxruntime")
    sess = ort.InferenceSession(str(exported_onnx), providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta()
    assert meta.producer_name == "maca"
    scenario = json.loads(meta.custom_metadata_map["scenario"])
    assert scenario == maca.scenario("2u1o")
    (inp,), (out,) = sess.get_inputs(), sess.get_outputs()
    assert (inp.name, inp.type, inp.shape) == ("obs", "tensor(float)", ["batch", 38])
    assert (out.name, out.shape) == ("action", ["batch", 1])

    def act(obs):
        (action,) = sess.run(None, {"obs": np.ascontiguousarray(obs, dtype=np.float32)})
        assert action.shape == (obs.shape[0], 1)
        return action[:, 0]

    _check_actor(act, scenario, _episode_actions(run_maca, trained_run, tmp_path, seed))


def test_onnx_model_declares_opset_13(exported_onnx):
    ort = pytest.importorskip("onnxruntime")
    # An ONNX ModelProto that starts with ir_version 8 (field 1, varint) and holds
    # opset_import (field 8) { version (field 2) 13 } with the default (empty) domain.
    raw = exported_onnx.read_bytes()
    assert raw[:2] == bytes([0x08, 8])
    assert bytes([0x42, 0x02, 0x10, 13]) in raw
    ort.InferenceSession(str(exported_onnx), providers=["CPUExecutionProvider"])
