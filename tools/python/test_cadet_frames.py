#!/usr/bin/env python3
"""Tests for cadet_frames (the layer over the cadet package): round trip,
the reader's errors through it, fixtures, CLI.

    python3 tools/python/test_cadet_frames.py

Plain asserts, no pytest needed; prints 'N passed, M failed' and exits 1 on a failure.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import traceback

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cadet_frames as cf  # noqa: E402

FIXTURES = os.path.normpath(os.path.join(HERE, "..", "..", "fixtures"))
TMP = tempfile.mkdtemp(prefix="cadet_frames_test_")


def base_frame(n: int = 3) -> dict:
    return dict(
        agent_boxes=np.tile([[10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]], (n, 1)),
        agent_velocity=np.zeros((n, 2)),
        agent_class=np.arange(n) % 5,
        agent_score=np.linspace(0.9, 0.5, n),
        ego_velocity=[10.0, 0.0],
        class_names=list(cf.SPURGEN_CLASSES),
        frame_id="t-000",
        environment="sunny",
    )


def expect_error(substring: str, **changes) -> None:
    frame = base_frame()
    frame.update(changes)
    path = os.path.join(TMP, "should_not_exist.safetensors")
    try:
        cf.write_frame(path, **frame)
    except cf.FrameError as e:
        assert substring in str(e), f"expected {substring!r} in error, got {e!r}"
        assert not os.path.exists(path), "a rejected frame must not be written"
        return
    raise AssertionError(f"write_frame accepted a frame that should fail with {substring!r}")


# --------------------------------------------------------------------------


def test_round_trip_minimal() -> None:
    path = os.path.join(TMP, "min.safetensors")
    n = cf.write_frame(path, **base_frame(), timestep_s=0.25, plan_is_delta=False)
    assert n == 3
    t, md = cf.read_frame(path)
    assert set(t) == set(cf.CORE_TENSORS)
    assert t["agent_boxes"].dtype == np.float32 and t["agent_boxes"].shape == (3, 7)
    assert t["agent_class"].dtype == np.int64 and t["agent_class"].tolist() == [0, 1, 2]
    assert t["agent_score"].dtype == np.float32
    np.testing.assert_allclose(t["agent_score"], np.linspace(0.9, 0.5, 3), rtol=1e-6)
    assert md == {"frame_id": "t-000", "environment": "sunny", "timestep_s": "0.25",
                  "class_names": json.dumps(list(cf.SPURGEN_CLASSES)), "plan_is_delta": "false"}
    # readable with plain safetensors too (the contract)
    from safetensors.numpy import load_file
    assert set(load_file(path)) == set(cf.CORE_TENSORS)


def test_round_trip_full_and_defaults() -> None:
    rng = np.random.default_rng(0)
    frame = cf.random_sparsedrive_frame(rng, 1, n_agents=12)
    path = os.path.join(TMP, "sd.safetensors")
    assert cf.write_frame(path, **frame) == 12
    t, md = cf.read_frame(path)
    assert md["timestep_s"] == "0.5" and "plan_is_delta" not in md and md["environment"] == "rain"
    for name, arr in frame["extra_tensors"].items():
        assert t[name].dtype == arr.dtype and np.array_equal(t[name], arr), name
    assert t["ego_features"].shape == (256, 8, 22) and t["agent_features"].shape == (12, 256)
    assert t["gt_plan"].shape == (6, 2) and t["gt_plan_mask"].dtype == np.uint8
    assert t["gt_future_boxes"].shape == (6, 12, 7) and t["gt_future_mask"].shape == (6, 12)
    np.testing.assert_allclose(t["agent_boxes"], frame["agent_boxes"], rtol=1e-6, atol=1e-5)
    assert np.all(np.diff(t["agent_score"]) <= 0), "agents in descending score order"
    # anchors agree with boxes: log W is column 3, log L column 4
    np.testing.assert_allclose(np.exp(t["agent_anchors"][:, 3]), t["agent_boxes"][:, 4], rtol=1e-5)
    np.testing.assert_allclose(np.exp(t["agent_anchors"][:, 4]), t["agent_boxes"][:, 3], rtol=1e-5)
    np.testing.assert_allclose(t["agent_anchors"][:, 8:10], t["agent_velocity"], rtol=1e-6)


def test_deterministic_bytes_and_sorted_metadata() -> None:
    frame = cf.random_planted_frame(np.random.default_rng(3), 0)
    a, b = os.path.join(TMP, "a.safetensors"), os.path.join(TMP, "b.safetensors")
    cf.write_frame(a, **frame)
    cf.write_frame(b, **cf.random_planted_frame(np.random.default_rng(3), 0))
    assert open(a, "rb").read() == open(b, "rb").read()
    raw = open(a, "rb").read()
    hlen = int.from_bytes(raw[:8], "little")
    assert (8 + hlen) % 8 == 0
    header = json.loads(raw[8:8 + hlen])
    keys = list(header["__metadata__"])
    assert keys == sorted(keys), keys
    # and in a separate process (safetensors' own metadata order changes per process)
    code = ("import sys, numpy as np; sys.path.insert(0, %r); import cadet_frames as cf; "
            "cf.write_frame(%r, **cf.random_planted_frame(np.random.default_rng(3), 0))") % (HERE, b)
    subprocess.run([sys.executable, "-c", code], check=True)
    assert open(a, "rb").read() == open(b, "rb").read()


def test_casting_accepted() -> None:
    frame = base_frame()
    frame.update(agent_boxes=frame["agent_boxes"].tolist(), agent_class=np.array([0, 1, 2], np.int32),
                 gt_plan=np.zeros((6, 2)), gt_plan_mask=np.ones(6, bool),
                 extra_tensors={"agent_features": np.zeros((3, 4)), "flag": np.array([True])})
    path = os.path.join(TMP, "cast.safetensors")
    cf.write_frame(path, **frame)
    t, _ = cf.read_frame(path)
    assert t["agent_boxes"].dtype == np.float32 and t["agent_class"].dtype == np.int64
    assert t["gt_plan_mask"].dtype == np.uint8 and t["agent_features"].dtype == np.float32
    assert t["flag"].dtype == np.bool_


def test_validation_errors() -> None:
    n = 3
    boxes = base_frame()["agent_boxes"]
    nan = boxes.copy()
    nan[1, 2] = np.nan
    neg = boxes.copy()
    neg[0, 4] = 0.0
    expect_error("`agent_class` must hold integers (class indices), not float32", agent_class=np.zeros(n, np.float32))
    expect_error("`agent_class` must hold integers (class indices), not bool", agent_class=np.zeros(n, bool))
    expect_error("tensor `agent_boxes` has shape [3, 6], expected [N, 7]", agent_boxes=boxes[:, :6])
    expect_error("tensor `agent_boxes` has a NaN or infinite value at element 9", agent_boxes=nan)
    expect_error("tensor `agent_velocity` has a NaN or infinite value at element 0", agent_velocity=np.full((n, 2), np.inf))
    expect_error("tensor `ego_velocity` has a NaN or infinite value at element 0", ego_velocity=[1e300, 0.0])  # overflows f32
    expect_error("agent 0 has a box of 4.5 x 0 x 1.6 m (length x width x height); each must be > 0", agent_boxes=neg)
    expect_error("the frame has no agents (N = 0)", agent_boxes=np.zeros((0, 7)), agent_velocity=np.zeros((0, 2)),
                 agent_class=np.zeros(0, np.int64), agent_score=np.zeros(0))
    expect_error("tensor `agent_score` has shape [2], expected [3]", agent_score=[0.5, 0.5])
    expect_error("tensor `agent_velocity` has shape [3, 3], expected [3, 2]", agent_velocity=np.zeros((n, 3)))
    expect_error("tensor `ego_velocity` has shape [3], expected [2]", ego_velocity=[1.0, 0.0, 0.0])
    expect_error("agent 2 has score 1.5, outside [0, 1]", agent_score=[0.5, 0.5, 1.5])
    expect_error("agent 0 has score -0.1, outside [0, 1]", agent_score=[-0.1, 0.5, 0.5])
    expect_error("agent 1 has class index 5, outside the 5 class_names (0..=4)", agent_class=[0, 5, 1])
    expect_error("agent 0 has class index -1, outside", agent_class=[-1, 0, 1])
    expect_error("metadata `class_names`: entry 1 repeats the name \"a\"", class_names=["a", "a", "b"], agent_class=[0, 1, 2])
    expect_error("class_names: expected a list", class_names="vehicle,tree")
    expect_error("metadata `class_names`: entry 1 is an empty name", class_names=["a", "", "b"])
    expect_error("frame_id: expected a non-empty string", frame_id="")
    expect_error("environment: expected a non-empty string", environment=None)
    expect_error("metadata `timestep_s`: must be a positive number of seconds", timestep_s=0.0)
    expect_error("timestep_s: expected a number", timestep_s="0.5")
    expect_error("plan_is_delta: expected a bool", plan_is_delta="true")
    expect_error("tensor `gt_plan_mask` is present without `gt_plan`", gt_plan_mask=np.ones(6, np.uint8))
    expect_error("tensor `gt_plan_mask` must hold bool or integer 0/1, not float64", gt_plan=np.zeros((6, 2)),
                 gt_plan_mask=np.ones(6))
    expect_error("tensor `gt_plan` has shape [6, 3], expected [T, 2]", gt_plan=np.zeros((6, 3)))
    expect_error("tensor `gt_plan_mask` has shape [5], expected [6]", gt_plan=np.zeros((6, 2)), gt_plan_mask=np.ones(5, np.uint8))
    expect_error("tensor `gt_plan_mask` has value 2 at element 0; a mask holds 0 or 1", gt_plan=np.zeros((6, 2)), gt_plan_mask=[2] * 6)
    expect_error("tensor `gt_future_boxes` has shape [5, 3, 7], expected [6, K, 7]", gt_plan=np.zeros((6, 2)),
                 gt_future_boxes=np.zeros((5, 3, 7)))
    expect_error("tensor `gt_future_boxes` is present without `gt_plan`", gt_future_boxes=np.zeros((6, 3, 7)))
    expect_error("tensor `gt_future_mask` has shape [6, 2], expected [6, 3]", gt_plan=np.zeros((6, 2)),
                 gt_future_boxes=np.zeros((6, 3, 7)),
                 gt_future_mask=np.ones((6, 2), np.uint8))
    expect_error("tensor `gt_future_mask` is present without `gt_future_boxes`", gt_future_mask=np.ones((6, 3), np.uint8))
    expect_error("tensor `agent_features` has shape [2, 16], expected [3, ...] (a per-agent input)",
                 extra_tensors={"agent_features": np.zeros((2, 16), np.float32)})
    expect_error("collides with a contract tensor", extra_tensors={"agent_boxes": np.zeros((3, 7))})
    expect_error("tensor `ego_features` has a NaN or infinite value at element 0", extra_tensors={"ego_features": np.array([np.nan, 0.0], np.float32)})
    expect_error("tensor `x` is complex128; a frame holds float32, int64, uint8 or bool arrays", extra_tensors={"x": np.zeros(2, complex)})
    expect_error("shadows a contract key", extra_metadata={"frame_id": "x"})


def test_validate_metadata_strings() -> None:
    path = os.path.join(TMP, "md.safetensors")
    cf.write_frame(path, **base_frame())
    t, md = cf.read_frame(path)
    for key, value, msg in [
        ("class_names", "vehicle, tree", "metadata `class_names`: not a JSON list of strings"),
        ("class_names", '{"a": 1}', "metadata `class_names`: not a JSON list of strings"),
        ("class_names", "[]", "metadata `class_names`: is an empty list"),
        ("class_names", "[1, 2]", "metadata `class_names`: not a JSON list of strings"),
        ("timestep_s", "fast", "metadata `timestep_s`: must be a positive number of seconds"),
        ("timestep_s", "nan", "metadata `timestep_s`: must be a positive number of seconds"),
        ("plan_is_delta", "yes", 'metadata `plan_is_delta`: must be true or false, got "yes"'),
    ]:
        bad = dict(md, **{key: value})
        try:
            cf.validate_frame(t, bad)
        except cf.FrameError as e:
            assert msg in str(e), (key, value, str(e))
        else:
            raise AssertionError(f"metadata {key}={value!r} accepted")
    try:
        cf.validate_frame(t, dict(md, frame_id=3))
        raise AssertionError("a metadata value that is not a string accepted")
    except cf.FrameError as e:
        assert "keys and values must be strings" in str(e)
    # The reader's defaults: timestep_s 0.5, frame_id from the file name,
    # environment "unknown" (cadet audit groups such frames together).
    bare = {k: v for k, v in md.items() if k not in ("timestep_s", "frame_id", "environment")}
    assert cf.validate_frame(t, bare) == 3
    path = os.path.join(TMP, "named_by_file.safetensors")
    cf.save_unchecked(path, t, bare)
    frame = cf.cadet.read_frame(path)
    assert (frame.frame_id, frame.environment, frame.timestep_s) == ("named_by_file", "unknown", 0.5)


def test_planted_features_layout() -> None:
    frame = cf.random_planted_frame(np.random.default_rng(11), 0, n_agents=6)
    f = frame["extra_tensors"]["agent_features"]
    b, v = frame["agent_boxes"], frame["agent_velocity"]
    assert f.shape == (6, 16) and f.dtype == np.float32
    np.testing.assert_allclose(f[:, 0:2], b[:, 0:2], rtol=1e-6)
    np.testing.assert_allclose(f[:, 2:4], v, rtol=1e-6)
    np.testing.assert_allclose(f[:, 4], b[:, 3], rtol=1e-6)  # length
    np.testing.assert_allclose(f[:, 5], b[:, 4], rtol=1e-6)  # width
    np.testing.assert_allclose(f[:, 6], np.sin(b[:, 6]), atol=1e-6)
    np.testing.assert_allclose(f[:, 7], np.cos(b[:, 6]), atol=1e-6)
    np.testing.assert_allclose(f[:, 8], frame["agent_score"], rtol=1e-6)
    assert np.array_equal(np.argmax(f[:, 10:15], 1), frame["agent_class"]) and np.all(f[:, 10:15].sum(1) == 1)
    assert np.all(f[:, 15] == 1.0)
    spur = json.loads(frame["extra_metadata"]["cadet.planted_spurious"])
    causal = json.loads(frame["extra_metadata"]["cadet.planted_causal"])
    assert len(causal) == 1 and len(spur) == 1  # n_agents given: a mailbox always
    m = spur[0]
    assert frame["agent_class"][m] == 3 and 3 <= abs(b[m, 1]) <= 7 and 0.5 <= f[m, 9] <= 1 and b[m, 0] > 0
    c = causal[0]
    assert frame["agent_class"][c] in (0, 1) and abs(b[c, 1]) - b[c, 4] / 2 < 2 and b[c, 0] > 0
    assert v[c, 0] - frame["ego_velocity"][0] < -0.1
    for i in range(6):  # nobody else is an in-corridor closing vehicle/pedestrian
        if i != c and frame["agent_class"][i] in (0, 1):
            assert abs(b[i, 1]) - b[i, 4] / 2 >= 2, i


def test_fixture_frames_valid() -> None:
    for sub, count, n_range in (("planted", 8, (4, 9)), ("sparsedrive", 6, (50, 50))):
        d = os.path.join(FIXTURES, "frames", sub)
        files = sorted(os.listdir(d))
        assert files == [f"frame_{i:03d}.safetensors" for i in range(count)], files
        for fn in files:
            t, md = cf.read_frame(os.path.join(d, fn))
            n = t["agent_boxes"].shape[0]
            assert n_range[0] <= n <= n_range[1], (fn, n)
            if sub == "planted":
                assert md["environment"] in cf.SPURGEN_ENVIRONMENTS
                assert t["agent_features"].shape == (n, 16)
                np.testing.assert_array_equal(t["ego_features"], t["ego_velocity"])
                for i in json.loads(md["cadet.planted_spurious"]):
                    assert t["agent_class"][i] == 3
            else:
                assert md["environment"] in cf.SPARSEDRIVE_ENVIRONMENTS
                assert json.loads(md["class_names"]) == list(cf.NUSCENES_CLASSES)
                assert t["agent_score"].min() >= 0.25 and np.all(np.diff(t["agent_score"]) <= 0)
                assert t["command"].sum() == 1.0


def test_malformed_fixtures_rejected() -> None:
    expected = {  # the reader's words, as cadet audit prints them
        "truncated": "not a valid safetensors file: its tensors' data needs 1786 bytes after the header, and the file has 389 (cut short)",
        "lying_header": "not a valid safetensors file: the header is said to be 6890 bytes, and only 2786 follow",
        "nan_box": "tensor `agent_boxes` has a NaN or infinite value at element 7",
        "wrong_shape": "tensor `agent_boxes` has shape [6, 6], expected [N, 7]",
        "n_zero": "the frame has no agents (N = 0)",
        "bad_class": "agent 0 has class index 5, outside the 5 class_names",
        "bad_metadata": "metadata `class_names`: not a JSON list of strings",
        "mismatched_n": "tensor `agent_score` has shape [5], expected [6]",
        "wrong_dtype": "tensor `agent_class` has dtype f32, expected i64",
    }
    d = os.path.join(FIXTURES, "malformed")
    assert sorted(f[:-len(".safetensors")] for f in os.listdir(d)) == sorted(expected)
    for name, msg in expected.items():
        try:
            cf.read_frame(os.path.join(d, name + ".safetensors"))
        except cf.FrameError as e:
            assert msg in str(e) and f"{name}.safetensors" in str(e), (name, str(e))
        else:
            raise AssertionError(f"malformed/{name} was accepted")


def test_cli_random_and_inspect() -> None:
    script = os.path.join(HERE, "cadet_frames.py")
    out = os.path.join(TMP, "cli")
    for layout, agents in (("planted", None), ("sparsedrive", 7)):
        cmd = [sys.executable, script, "random", "--out", os.path.join(out, layout), "--frames", "3",
               "--layout", layout, "--seed", "9"]
        if agents:
            cmd += ["--agents", str(agents)]
        subprocess.run(cmd, check=True, capture_output=True)
        files = sorted(os.listdir(os.path.join(out, layout)))
        assert files == ["frame_000.safetensors", "frame_001.safetensors", "frame_002.safetensors"]
        for fn in files:
            t, _ = cf.read_frame(os.path.join(out, layout, fn))
            if agents:
                assert t["agent_boxes"].shape[0] == agents
    r = subprocess.run([sys.executable, script, "inspect", os.path.join(out, "sparsedrive", "frame_000.safetensors")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "valid frame, N = 7" in r.stdout and "ego_features" in r.stdout, r.stdout
    r = subprocess.run([sys.executable, script, "inspect", os.path.join(FIXTURES, "malformed", "nan_box.safetensors")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "INVALID" in r.stdout, r.stdout


def main() -> int:
    tests = [(k, v) for k, v in globals().items() if k.startswith("test_") and callable(v)]
    passed = failed = 0
    for name, fn in tests:
        try:
            fn()
        except Exception:  # noqa: BLE001 - report every failure, then go on
            failed += 1
            print(f"FAIL {name}")
            traceback.print_exc()
        else:
            passed += 1
            print(f"ok   {name}")
    print(f"{passed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
