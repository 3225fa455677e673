"""Fuzz the checkpoint loader over mutated real checkpoints: only CheckpointError, ever,
naming the file that is wrong and what is wrong with it."""

import hashlib
import json
import math
import re
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.checkpoint import FORMAT, META, WEIGHTS, CheckpointError
from agent.goals import goal_space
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

SHA_MISMATCH = re.escape(f"contents do not match the SHA-256 in {META} (truncated or modified)")
NO_MANIFEST = re.escape("missing the 'tensors' manifest or 'sha256'")
#: What a re-hashed weights file with a flipped bit can be: unparseable, or parsed into
#: names, dtypes, shapes or values its manifest does not allow (or still a valid file).
BAD_WEIGHTS = (
    r"not a valid safetensors file \(|tensor names do not match the manifest in "
    + re.escape(META)
    + r"|tensor '[^']+' (is \w+\[[\d, ]*\], manifest says |contains NaN or Inf)"
)


def _expected(d, kind, field, value, meta, name=None):
    """What loading the mutated `d` must do: (file named first, regex of the problem, loads).

    `loads` is True for a mutation that changes nothing the loader checks, False for one
    it must refuse, None where either is right (then a refusal must still match).
    """
    weights, meta_file = d / WEIGHTS, d / META
    if kind in ("truncate", "flip"):
        return weights, SHA_MISMATCH, False
    if kind in ("flip-rehash", "header"):
        return weights, BAD_WEIGHTS, None
    if kind == "meta-junk":
        return (
            meta_file,
            r"not valid JSON \(\w+\)|" + re.escape(f"not a ProtoGE checkpoint (format must be {FORMAT!r})"),
            False,
        )
    if kind == "delete":
        if not (d / META).exists():
            return (
                d,
                re.escape(f"not a checkpoint (expected {META} and {WEIGHTS} here or in {d}/checkpoint)"),
                False,
            )
        return weights, "missing$", False
    if kind == "manifest-shape":
        shape = value if isinstance(value, list) else [7]
        if shape == meta["tensors"][name]["shape"]:
            return weights, "", True
        return weights, re.escape(f"tensor {name!r} is ") + r"\w+\[[\d, ]*\], manifest says ", False
    # meta-field: meta[field] = value
    if field == "format":
        return meta_file, re.escape(f"not a ProtoGE checkpoint (format must be {FORMAT!r})"), False
    if field == "tensors":
        return meta_file, NO_MANIFEST, False
    if field == "sha256":
        return (weights, SHA_MISMATCH, False) if isinstance(value, str) else (meta_file, NO_MANIFEST, False)
    if field in ("env", "goal_space"):
        if not isinstance(value, str):
            return meta_file, re.escape(f"field {field!r} must be a str, got {value!r}"), False
        env, space = (value, meta["goal_space"]) if field == "env" else (meta["env"], value)
        try:
            new = goal_space(env, space)
        except ValueError as e:
            return meta_file, re.escape(str(e)), False
        if (new.obs_dim, new.dim) != (meta["obs_dim"], meta["goal_dim"]):
            dims = (meta["obs_dim"], meta["goal_dim"])
            return meta_file, re.escape(f"dimensions {dims} do not fit {new.env}/{new.name}"), False
        return meta_file, "", True  # another name for a space of the same shape
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if field == "clip_obs":  # any number in its range is a valid clip
        wrong = re.escape("field 'clip_obs' must be a float in [")
        return meta_file, wrong, None if number and math.isfinite(value) else False
    # hidden, layers, obs_dim, goal_dim, act_dim: ints the weights' shapes pin down
    if type(value) is int and value == meta[field]:
        return meta_file, "", True
    wrong = re.escape(f"field {field!r} must be a int in [")
    if type(value) is not int:
        return meta_file, wrong, False
    sizes = rf"{wrong}|(.*\b{field}={value}\b.* (do not fit {re.escape(WEIGHTS)}: it (lacks|holds) |need ))"
    if field in ("obs_dim", "goal_dim"):
        sizes = rf"{wrong}|dimensions \(.*\b{value}\b.*\) do not fit "
    return meta_file, sizes, False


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
    original, name = json.loads(json.dumps(meta)), None  # what _expected compares against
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
    file, problem, loads = _expected(d, kind, field, value, original, name)
    try:
        policy = load_policy(d)
    except CheckpointError as e:
        message = str(e)
        assert loads is not True, f"a mutation the loader should accept was refused: {message}"
        assert message.startswith(f"{file}: "), (file, message)
        assert re.match(problem, message[len(f"{file}: ") :]), (problem, message)
        return
    assert loads is not False, f"{kind} {field} {value!r}: loaded, but {file} should be refused ({problem})"
    # A mutation the loader accepts must still give a working policy (e.g. a flipped
    # bit in a float that stays finite after re-hashing).
    import numpy as np

    from agent.envs import make_env

    obs, _ = make_env(policy.env).reset(seed=0)
    a = policy(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1)


def test_a_wrongly_typed_env_names_meta_json_once(real_checkpoint, tmp_path):
    d = tmp_path / "ckpt"
    shutil.copytree(real_checkpoint, d)
    meta = json.loads((d / META).read_text())
    (d / META).write_text(json.dumps({**meta, "env": None}))
    with pytest.raises(CheckpointError) as e:
        load_policy(d)
    assert str(e.value) == f"{d / META}: field 'env' must be a str, got None"
