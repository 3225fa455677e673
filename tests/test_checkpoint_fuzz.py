"""Fuzz the checkpoint loader over mutated real checkpoints: only CheckpointError, ever."""

import hashlib
import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.checkpoint import META, WEIGHTS, CheckpointError
from agent.policy import load_policy


@pytest.fixture(scope="module")
def real_checkpoint(tiny_checkpoints):
    return tiny_checkpoints / "push-objgrip-futureactual"


def _rehash(d):
    """An attacker who also fixes the SHA-256, so the parser itself is exercised."""
    meta = json.loads((d / META).read_text())
    meta["sha256"] = hashlib.sha256((d / WEIGHTS).read_bytes()).hexdigest()
    (d / META).write_text(json.dumps(meta))


json_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.text(max_size=8),
    st.lists(st.integers(-5, 5000), max_size=4),
    st.floats(allow_nan=True),
)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    kind=st.sampled_from(
        ["truncate", "flip", "flip-rehash", "header", "meta-field", "meta-junk", "manifest-shape", "delete"]
    ),
    pos=st.floats(0, 1, exclude_max=True),
    bit=st.integers(0, 7),
    field=st.sampled_from(
        [
            "env",
            "goal_space",
            "hidden",
            "layers",
            "obs_dim",
            "goal_dim",
            "act_dim",
            "clip_obs",
            "tensors",
            "format",
            "sha256",
        ]
    ),
    value=json_values,
    junk=st.binary(max_size=64),
)
def test_mutated_checkpoints_fail_cleanly(
    real_checkpoint, tmp_path_factory, kind, pos, bit, field, value, junk
):
    d = tmp_path_factory.mktemp("fuzz") / "ckpt"
    shutil.copytree(real_checkpoint, d)
    w = bytearray((d / WEIGHTS).read_bytes())
    meta = json.loads((d / META).read_text())
    if kind == "truncate":
        (d / WEIGHTS).write_bytes(bytes(w[: int(pos * len(w))]))
    elif kind in ("flip", "flip-rehash"):
        w[int(pos * len(w))] ^= 1 << bit
        (d / WEIGHTS).write_bytes(bytes(w))
        if kind == "flip-rehash":
            _rehash(d)
    elif kind == "header":  # garbage in the safetensors header length / JSON
        w[int(pos * min(len(w), 200))] ^= 1 << bit
        (d / WEIGHTS).write_bytes(bytes(w))
        _rehash(d)
    elif kind == "meta-field":
        meta[field] = value
        (d / META).write_text(json.dumps(meta))
    elif kind == "meta-junk":
        (d / META).write_bytes(junk)
    elif kind == "manifest-shape":
        name = sorted(meta["tensors"])[int(pos * len(meta["tensors"]))]
        meta["tensors"][name]["shape"] = value if isinstance(value, list) else [7]
        (d / META).write_text(json.dumps(meta))
    elif kind == "delete":
        (d / (WEIGHTS if bit % 2 else META)).unlink()
    try:
        policy = load_policy(d)
    except CheckpointError as e:
        assert str(d) in str(e) or "ckpt" in str(e)
        return
    # A mutation the loader accepts must still give a working policy (e.g. a flipped
    # bit in a float that stays finite after re-hashing).
    import numpy as np

    from agent.envs import make_env

    obs, _ = make_env(policy.env).reset(seed=0)
    a = policy(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1)
