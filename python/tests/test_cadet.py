"""The `cadet` Python package against the `cadet` command: the same records,
the same files, the same errors. Run from the repository root:

    pip install ./python && pytest python/tests

`CADET_BIN` names the `cadet` binary (default: target/release/cadet).
"""

from __future__ import annotations

import json
import os
import pathlib
import pickle
import subprocess

import numpy as np
import pytest

import cadet

REPO = pathlib.Path(__file__).resolve().parents[2]
FIXTURES = REPO / "fixtures"
CADET_BIN = os.environ.get("CADET_BIN", str(REPO / "target" / "release" / "cadet"))
# Wall-clock fields: the one part of a summary two runs never share.
TIMING = ("audit_ms_per_frame", "plan_ms_single", "internal_ms_per_frame")
HEADS = [
    ("planted_head.onnx", "frames/planted"),
    ("sparsedrive_head.onnx", "frames/sparsedrive"),
    ("boxes_head.onnx", "frames/planted"),
]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CADET_BIN, *args], capture_output=True, text=True, check=False)


def cli_audit(head: str, frames: str, out: pathlib.Path, *extra: str) -> list:
    done = cli("audit", "--model", str(FIXTURES / head), "--frames", str(FIXTURES / frames), "--out", str(out), "--quiet", "--workers", "2", *extra)
    assert done.returncode == 0, done.stderr
    return [json.loads(line) for line in (out / "audit.jsonl").read_text().splitlines()]


def without_timing(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING}


@pytest.mark.parametrize("head,frames", HEADS)
def test_records_equal_the_clis_audit_jsonl(head, frames, tmp_path):
    theirs = cli_audit(head, frames, tmp_path / "cli")
    result = cadet.audit(cadet.Head(FIXTURES / head), FIXTURES / frames, workers=2, progress=False)
    assert result.records == theirs
    assert without_timing(result.summary) == without_timing(json.loads((tmp_path / "cli" / "summary.json").read_text()))
    assert result.rejected == []


def test_prototype_removal_equals_the_clis_and_is_for_a_set_only(tmp_path):
    theirs = cli_audit("sparsedrive_head.onnx", "frames/sparsedrive", tmp_path / "cli", "--removal", "prototype")
    head = cadet.Head(FIXTURES / "sparsedrive_head.onnx")
    result = cadet.audit(head, FIXTURES / "frames/sparsedrive", removal="prototype", workers=1, progress=False)
    assert result.records == theirs
    assert result.summary["removal"] == "prototype"
    masked = cadet.audit(head, FIXTURES / "frames/sparsedrive", progress=False)
    moved = [p["frame_id"] for p, m in zip(result.records, masked.records) if p["plan_tcm"] != m["plan_tcm"]]
    assert moved and all(any(a["flagged"] for a in r["agents"]) for r in result.records if r["frame_id"] in moved)
    with pytest.raises(ValueError, match="^removal `prototype` needs the prototype dictionary of a set of frames.*: pass calibration="):
        cadet.Auditor(head, {"removal": "prototype"})


def test_writing_where_a_file_stands_is_an_os_error(tmp_path):
    result = cadet.audit(cadet.Head(FIXTURES / "planted_head.onnx"), FIXTURES / "frames/planted", progress=False)
    (tmp_path / "taken").write_text("mine")
    with pytest.raises(OSError, match="taken"):
        result.write(tmp_path / "taken")
    assert (tmp_path / "taken").read_text() == "mine"
    frame = cadet.read_frame(FIXTURES / "frames/planted/frame_000.safetensors")
    descriptive = {k: v for k, v in frame.tensors.items() if k in ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity")}
    meta = {"class_names": frame.class_names}
    with pytest.raises(FileNotFoundError, match="folder .*no/such/folder does not exist"):
        cadet.write_frame(tmp_path / "no/such/folder/f.safetensors", **descriptive, metadata=meta)
    with pytest.raises(IsADirectoryError, match="is a directory, not a frame file"):
        cadet.write_frame(tmp_path, **descriptive, metadata=meta)
    # A path that is not there is Python's error too, not a frame left out.
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    with pytest.raises(FileNotFoundError, match="typo_dir does not exist"):
        cadet.audit(head, [FIXTURES / "frames/planted", tmp_path / "typo_dir"], progress=False)


def test_write_gives_the_clis_files(tmp_path):
    cli_audit("planted_head.onnx", "frames/planted", tmp_path / "cli")
    result = cadet.audit(cadet.Head(FIXTURES / "planted_head.onnx"), FIXTURES / "frames/planted", progress=False)
    result.write(tmp_path / "py")
    names = lambda d: sorted(p.name for p in d.iterdir())  # noqa: E731
    assert names(tmp_path / "py") == names(tmp_path / "cli")
    assert (tmp_path / "py" / "audit.jsonl").read_bytes() == (tmp_path / "cli" / "audit.jsonl").read_bytes()
    for svg in (tmp_path / "cli").glob("*.svg"):
        assert (tmp_path / "py" / svg.name).read_bytes() == svg.read_bytes(), svg.name


@pytest.mark.parametrize("removal,stability", [("mask", "class"), ("zero", "class"), ("mask", "none")])
def test_the_online_auditor_equals_the_batch_audit_frame_by_frame(removal, stability):
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    batch = cadet.audit(head, FIXTURES / "frames/planted", removal=removal, stability=stability, progress=False)
    sigma = cadet.Stability.fit(batch) if stability == "class" else cadet.Stability.none()
    auditor = cadet.Auditor(head, {"removal": removal}, sigma)
    for record, path in zip(batch.records, sorted((FIXTURES / "frames/planted").glob("*.safetensors"))):
        frame = cadet.read_frame(path)
        assert auditor.audit(frame) == record, path.name
        np.testing.assert_array_equal(auditor.tcm_plan(frame), np.array(record["plan_tcm"]))


@pytest.mark.parametrize("removal", ["mean", "prototype"])
def test_the_online_auditor_calibrated_on_the_batch_set_equals_the_batch_for_substituting_removal(removal):
    head = cadet.Head(FIXTURES / "sparsedrive_head.onnx")
    folder = FIXTURES / "frames/sparsedrive"
    batch = cadet.audit(head, folder, removal=removal, progress=False)
    auditor = cadet.Auditor(head, {"removal": removal}, cadet.Stability.fit(batch), calibration=folder)
    paths = sorted(folder.glob("*.safetensors"))
    assert auditor.calibration == {"frames": len(paths), "queries": sum(cadet.read_frame(p).n_agents for p in paths), "dictionary": batch.summary.get("dictionary")}
    for record, path in zip(batch.records, paths):
        assert auditor.audit(cadet.read_frame(path)) == record, path.name
    # The same files in another order and listed one by one fit the same
    # substitutes (the mean's sums are exact), and a batch of them in that
    # order gives the same records and sigma.
    shuffled = cadet.Auditor(head, {"removal": removal}, cadet.Stability.fit(batch), calibration=list(reversed(paths)))
    assert all(shuffled.audit(cadet.read_frame(p)) == r for p, r in zip(paths, batch.records))
    backwards = cadet.audit(head, list(reversed(paths)), removal=removal, progress=False)
    assert list(reversed(backwards.records)) == batch.records
    assert backwards.summary["sigma_by_class"] == batch.summary["sigma_by_class"]
    assert cadet.Auditor(head).calibration is None


def test_a_calibration_frame_that_does_not_fit_the_head_is_named(tmp_path):
    head = cadet.Head(FIXTURES / "sparsedrive_head.onnx")
    good = sorted((FIXTURES / "frames/sparsedrive").glob("*.safetensors"))[0]
    planted = FIXTURES / "frames/planted/frame_000.safetensors"
    with pytest.raises(cadet.FrameError, match=r"^1 calibration frame\(s\) cannot be used:\n  .*frame_000.safetensors: "):
        cadet.Auditor(head, {"removal": "prototype"}, calibration=[good, planted])


@pytest.mark.parametrize("floor,reach", [("0", "fixed"), ("2.5", "speed"), ("1", "closing")])
def test_the_floor_and_the_reach_reach_the_engine_as_the_clis_flags(floor, reach, tmp_path):
    theirs = cli_audit("planted_head.onnx", "frames/planted", tmp_path, "--min-influence-m", floor, "--reach", reach)
    result = cadet.audit(cadet.Head(FIXTURES / "planted_head.onnx"), FIXTURES / "frames/planted", min_influence_m=float(floor), reach=reach, progress=False)
    assert result.records == theirs
    assert (result.summary["min_influence_m"], result.summary["reach"]) == (float(floor), reach)
    for a in (a for r in result.records for a in r["agents"]):
        assert a["below_min_influence"] == (a["audited"] and a["influence_raw"] < float(floor))
        assert not (a["below_min_influence"] and (a["flagged"] or a["flagged_influence_only"]))


def test_prior_reach_is_the_engines_formula_by_hand():
    # Speed-following: look-ahead v (3 s + v / (2 * 3.4 m/s^2)), at least 60 m;
    # T_max 3 s + v / (2 * 3.4 m/s^2), at least 4 s; the paper's: 60 m and 4 s.
    assert cadet.prior_reach(25.0, "fixed") == (60.0, 4.0)
    lookahead_m, ttc_max_s = cadet.prior_reach(25.0, "speed")
    assert lookahead_m == pytest.approx(75.0 + 625.0 / 6.8) and ttc_max_s == pytest.approx(3.0 + 25.0 / 6.8)
    assert cadet.prior_reach(25.0) == cadet.prior_reach(25.0, "closing") == (lookahead_m, ttc_max_s)
    assert cadet.prior_reach(10.0, "speed") == pytest.approx((60.0, 3.0 + 10.0 / 6.8))
    assert cadet.prior_reach(-3.0, "speed") == cadet.prior_reach(0.0, "speed") == (60.0, 4.0)
    with pytest.raises(ValueError, match="ego_forward_mps must be a finite number"):
        cadet.prior_reach(float("nan"))
    for not_a_speed in ("10", True, None):
        with pytest.raises(ValueError, match="ego_forward_mps must be a number"):
            cadet.prior_reach(not_a_speed)
    with pytest.raises(ValueError, match="is not one of closing, speed, fixed"):
        cadet.prior_reach(20.0, "far")
    with pytest.raises(ValueError, match="reach must be a name"):
        cadet.prior_reach(20.0, None)


def test_a_frame_made_in_memory_is_the_frame_written(tmp_path):
    path = sorted((FIXTURES / "frames/planted").glob("*.safetensors"))[0]
    written = cadet.read_frame(path)
    t = written.tensors
    descriptive = ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity", "gt_plan")
    inputs = {k: v for k, v in t.items() if k not in descriptive and not k.startswith("gt_")}
    made = cadet.make_frame(**{k: t[k] for k in descriptive if k in t}, inputs=inputs, metadata={"frame_id": "made", "class_names": written.class_names})
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    np.testing.assert_array_equal(head.plan(made), head.plan(written))
    assert not list(tmp_path.iterdir()), "nothing written"
    with pytest.raises(cadet.FrameError, match="no agents"):
        cadet.make_frame(agent_boxes=np.zeros((0, 7)), agent_velocity=np.zeros((0, 2)), agent_class=np.zeros(0, np.int64), agent_score=np.zeros(0), ego_velocity=np.zeros(2))


def test_a_frame_made_in_memory_has_no_file_for_the_batch_audit(tmp_path, monkeypatch):
    # Its frame id is no path: a file of that name in the working folder
    # must not be audited in its place.
    written = cadet.read_frame(sorted((FIXTURES / "frames/planted").glob("*.safetensors"))[1])
    t = written.tensors
    made = cadet.make_frame(
        **{k: t[k] for k in ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity")},
        inputs={k: v for k, v in written.inputs.items() if not k.startswith("gt_")},
        metadata={"frame_id": "planted-000", "class_names": written.class_names},
    )
    assert made.path is None and "in memory" in repr(made)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "planted-000").write_bytes((FIXTURES / "frames/planted/frame_000.safetensors").read_bytes())
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    with pytest.raises(TypeError, match="'planted-000' was built in memory"):
        cadet.audit(head, [made], progress=False)
    # The online auditor takes it, but not as a calibration frame, which is read from its file.
    assert cadet.Auditor(head).audit(made)["frame_id"] == "planted-000"
    with pytest.raises(TypeError, match="calibration frames are read from frame files: write it with write_frame$"):
        cadet.Auditor(head, {"removal": "mean"}, calibration=[made])


def test_an_object_where_a_head_or_frame_belongs_is_a_type_error():
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    frame_file = str(FIXTURES / "frames/planted/frame_000.safetensors")
    for call in (
        lambda: cadet.audit(str(FIXTURES / "planted_head.onnx"), frame_file),
        lambda: head.plan(frame_file),
        lambda: cadet.Auditor(head).audit(frame_file),
        lambda: cadet.Auditor(head).tcm_plan(frame_file),
        lambda: cadet.Auditor(head, stability={"vehicle": 0.5}),
        lambda: cadet.audit(head, [frame_file, 3]),
    ):
        with pytest.raises(TypeError, match="must be a cadet|frames are paths"):
            call()


def test_numpy_numbers_are_parameters_and_nan_is_named():
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    frames = FIXTURES / "frames/planted"
    plain = cadet.audit(head, frames, theta=0.5, workers=1, progress=False)
    as_numpy = cadet.audit(head, frames, theta=np.float32(0.5), min_score=np.float64(0.25), workers=np.int64(1), progress=False)
    assert as_numpy.records == plain.records
    for kwargs, needle in [
        ({"theta": float("nan")}, "theta must be a finite number, got nan"),
        ({"lambda_": float("inf")}, "lambda_ must be a finite number, got inf"),
        ({"lambda_": -1.0}, "^lambda_ must be a finite number >= 0, got -1$"),
        ({"min_influence_m": np.float64("nan")}, "min_influence_m must be a finite number"),
        ({"workers": -1}, "workers must be at least 1, got -1"),
        ({"workers": 1.5}, "workers must be a whole number"),
    ]:
        with pytest.raises(ValueError, match=needle):
            cadet.audit(head, frames, progress=False, **kwargs)
    with pytest.raises(ValueError, match="intra_threads must be at least 1, got -1"):
        cadet.Head(FIXTURES / "planted_head.onnx", intra_threads=-1)
    with pytest.raises(ValueError, match="^device `tpu` is not one of cpu, cuda$"):
        cadet.Head(FIXTURES / "planted_head.onnx", device="tpu")
    frame = cadet.read_frame(FIXTURES / "frames/planted/frame_000.safetensors")
    with pytest.raises(ValueError, match="a removed agent index must be at least 0, got -1"):
        head.plan(frame, removed=[-1])
    with pytest.raises(ValueError, match="seed must be at least 0, got -1"):
        cadet.spurgen.scenes(seed=-1, count=3)
    with pytest.raises(ValueError, match="^noise must be a number from 0 to 100, got -0.5$"):
        cadet.spurgen.scenes(count=3, noise=-0.5)
    with pytest.raises(ValueError, match="^noise must be a number from 0 to 100, got 1e300$"):
        cadet.spurgen.scenes(count=3, noise=1e300)
    # A size no run could hold is refused, not an abort on allocation.
    with pytest.raises(ValueError, match="^scenes must be at most 1000000, got 1000000000000"):
        cadet.spurgen.scenes(count=10**12)
    with pytest.raises(ValueError, match="^seeds must be at most 10000, got 99999999999"):
        cadet.bench(seeds=99999999999, scenes=3)
    with pytest.raises(ValueError, match="theta must be a finite number"):
        cadet.Auditor(head, {"theta": float("nan")})
    with pytest.raises(ValueError, match="^removal `mean` needs the mean query of a set of frames, which one frame on its own does not have: pass calibration="):
        cadet.Auditor(head, {"removal": "mean"})
    with pytest.raises(ValueError, match="^no calibration frames given$"):
        cadet.Auditor(head, {"removal": "mean"}, calibration=[])
    with pytest.raises(cadet.FrameError, match="^no frame files"):
        cadet.Auditor(head, {"removal": "mean"}, calibration=FIXTURES)
    with pytest.raises(ValueError, match="^an empty path among the calibration frames"):
        cadet.Auditor(head, {"removal": "mean"}, calibration="")
    with pytest.raises(ValueError, match="^removal `zero` substitutes nothing a set gives and reads no calibration frames"):
        cadet.Auditor(head, {"removal": "zero"}, calibration=FIXTURES / "frames/planted")
    # Named as Python spells it, wherever the engine's rule is broken.
    with pytest.raises(ValueError, match="^lambda_ must be a finite number >= 0"):
        cadet.Auditor(head, {"lambda_": -1.0})
    with pytest.raises(ValueError, match="^lambda_ must be a finite number >= 0"):
        cadet.bench(seeds=1, scenes=3, lambda_=-1.0)


def test_byte_order_is_the_engines_and_a_class_index_beyond_int64_is_named():
    frame = cadet.read_frame(FIXTURES / "frames/planted/frame_000.safetensors")
    t = frame.tensors
    parts = {k: t[k] for k in ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity")}
    inputs = {k: v for k, v in frame.inputs.items() if not k.startswith("gt_")}
    meta = {"class_names": frame.class_names}
    swapped = {k: v.astype(v.dtype.newbyteorder(">")) for k, v in inputs.items()}
    big_endian = cadet.make_frame(**{**parts, "agent_boxes": parts["agent_boxes"].astype(">f4")}, inputs=swapped, metadata=meta)
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    np.testing.assert_array_equal(head.plan(big_endian), head.plan(frame))
    huge = np.full(len(parts["agent_class"]), 2**63, dtype=np.uint64)
    with pytest.raises(cadet.FrameError, match="holds 9223372036854775808, beyond int64"):
        cadet.make_frame(**{**parts, "agent_class": huge}, inputs=inputs, metadata=meta)


def test_a_class_the_stability_does_not_name_is_warned_about_once():
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    frame = cadet.read_frame(FIXTURES / "frames/planted/frame_000.safetensors")
    named = cadet.Stability.fit(cadet.audit(head, FIXTURES / "frames/planted", progress=False))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cadet.Auditor(head, stability=named).audit(frame)  # every class named: no warning
        cadet.Auditor(head, stability=cadet.Stability.none()).audit(frame)  # sigma 0 by choice
    misspelt = cadet.Stability({k.upper(): v for k, v in named.sigma_by_class.items()})
    auditor = cadet.Auditor(head, stability=misspelt)
    with pytest.warns(UserWarning, match="has no sigma in this Auditor's Stability") as caught:
        auditor.audit(frame)
        auditor.tcm_plan(frame)
    classes = {frame.class_names[i] for i in frame.agent_class}
    assert len(caught) == len(classes), "once per class, not per call"


def test_a_bad_onnxruntime_path_does_not_stop_the_next_head():
    # A fresh process: the first head asks for a library that is not one.
    script = (
        "import cadet, sys\n"
        "try:\n"
        "    cadet.Head(sys.argv[1], ort_lib=sys.argv[2])\n"
        "    sys.exit('the bad library loaded')\n"
        "except RuntimeError as e:\n"
        "    assert not isinstance(e, cadet.ContractError) and 'cannot load ONNX Runtime' in str(e), repr(e)\n"
        "print(cadet.Head(sys.argv[1]).contract['name'])\n"
    )
    import sys

    done = subprocess.run(
        [sys.executable, "-c", script, str(FIXTURES / "planted_head.onnx"), str(REPO / "README.md")], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0 and done.stdout.strip() == "planted_head", done.stderr


def test_another_onnxruntime_path_after_one_loaded_is_refused_not_ignored():
    script = (
        "import cadet, sys\n"
        "cadet.Head(sys.argv[1])\n"
        "try:\n"
        "    cadet.Head(sys.argv[1], ort_lib=sys.argv[2])\n"
        "    sys.exit('the second library was ignored')\n"
        "except RuntimeError as e:\n"
        "    assert not isinstance(e, cadet.ContractError) and 'already loaded in this process' in str(e), repr(e)\n"
        "print('refused')\n"
    )
    import sys

    done = subprocess.run(
        [sys.executable, "-c", script, str(FIXTURES / "planted_head.onnx"), "/etc/hostname"], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0 and done.stdout.strip() == "refused", done.stderr


def test_stability_reads_a_cli_run(tmp_path):
    records = cli_audit("planted_head.onnx", "frames/planted", tmp_path)
    fitted = cadet.Stability.from_audit_jsonl(tmp_path)
    assert fitted.sigma_by_class == cadet.Stability.fit(records).sigma_by_class
    assert cadet.Stability.from_summary(tmp_path).sigma_by_class == fitted.sigma_by_class
    none = cli_audit("planted_head.onnx", "frames/planted", tmp_path / "none", "--stability", "none")
    assert cadet.Stability.from_summary(tmp_path / "none" / "summary.json").mode == "none"
    assert all(a["sigma"] == 0.0 for r in none for a in r["agents"])
    assert set(fitted.sigma_by_class) == {a["class"] for r in records for a in r["agents"]}
    # A file that is no summary is named, with what is wrong.
    (tmp_path / "list.json").write_text("[1]")
    with pytest.raises(ValueError, match="list.json holds a JSON list, not a cadet audit summary"):
        cadet.Stability.from_summary(tmp_path / "list.json")
    (tmp_path / "cut.json").write_text("{")
    with pytest.raises(ValueError, match="cut.json is not JSON"):
        cadet.Stability.from_summary(tmp_path / "cut.json")
    with pytest.raises(ValueError, match="sigma_by_class must be an object of class names to sigma, not None"):
        cadet.Stability.from_summary({"stability": "class", "sigma_by_class": None})


def sample_frame(**overrides):
    rng = np.random.default_rng(7)
    n = 4
    args = dict(
        agent_boxes=np.column_stack([rng.uniform(5, 40, n), rng.uniform(-6, 6, n), np.full(n, 0.8), np.full(n, 4.5), np.full(n, 1.9), np.full(n, 1.6), np.zeros(n)]),
        agent_velocity=rng.normal(size=(n, 2)),
        agent_class=np.array([0, 1, 2, 0]),
        agent_score=np.array([0.9, 0.8, 0.5, 0.7]),
        ego_velocity=np.array([10.0, 0.0]),
        inputs={"agent_features": rng.normal(size=(n, 16)).astype(np.float32), "ego_features": np.array([10.0, 0.0], dtype=np.float32)},
        gt_plan=np.cumsum(np.full((6, 2), [5.0, 0.0]), axis=0),
        metadata={"frame_id": "py-0", "environment": "rain", "class_names": ["vehicle", "pedestrian", "tree"], "timestep_s": "0.5", "team": "planning"},
    )
    args.update(overrides)
    return args


def test_a_frame_written_from_python_reads_back_in_rust_and_in_safetensors(tmp_path):
    from safetensors.numpy import load_file

    args = sample_frame()
    path = tmp_path / "f.safetensors"
    written = cadet.write_frame(path, **args)
    again = cadet.read_frame(path)
    assert (again.frame_id, again.environment, again.class_names, again.metadata["team"]) == ("py-0", "rain", ["vehicle", "pedestrian", "tree"], "planning")
    st = load_file(str(path))
    for name in ("agent_boxes", "agent_velocity", "agent_score", "ego_velocity", "gt_plan"):
        np.testing.assert_array_equal(st[name], np.asarray(args[name], dtype=np.float32))
        np.testing.assert_array_equal(again.tensors[name], st[name])
        assert again.tensors[name].dtype == np.float32
    np.testing.assert_array_equal(st["agent_class"], args["agent_class"].astype(np.int64))
    np.testing.assert_array_equal(st["agent_features"], args["inputs"]["agent_features"])
    assert sorted(written.tensors) == sorted(st)
    # The CLI reads it too.
    done = cli("frames", "validate", str(path))
    assert done.returncode == 0, done.stdout
    # Same frame, same bytes.
    cadet.write_frame(tmp_path / "g.safetensors", **args)
    assert (tmp_path / "g.safetensors").read_bytes() == path.read_bytes()
    # A 0-d input keeps its shape () in the file and read back.
    scalar = cadet.write_frame(tmp_path / "s.safetensors", **sample_frame(inputs={**args["inputs"], "speed_limit": np.float32(3.0)}))
    assert scalar.tensors["speed_limit"].shape == () and load_file(str(tmp_path / "s.safetensors"))["speed_limit"].shape == ()
    # Two metadata keys that would be written as one are refused, not one dropped.
    with pytest.raises(ValueError, match="metadata keys 1 and '1' are both written as '1'"):
        cadet.make_frame(**sample_frame(metadata={**args["metadata"], 1: "a", "1": "b"}))


def test_a_bad_frame_is_refused_and_nothing_is_overwritten(tmp_path):
    path = tmp_path / "f.safetensors"
    path.write_bytes(b"kept")
    with pytest.raises(cadet.FrameError, match=r"agent_score.*NaN|NaN.*agent_score"):
        cadet.write_frame(path, **sample_frame(agent_score=np.array([0.9, np.nan, 0.5, 0.7])))
    with pytest.raises(cadet.FrameError, match=r"agent_velocity"):
        cadet.write_frame(path, **sample_frame(agent_velocity=np.zeros((3, 2))))
    with pytest.raises(cadet.FrameError, match="agent_class"):
        cadet.write_frame(path, **sample_frame(agent_class=np.array([0.0, 1.0, 2.0, 0.0])))
    assert path.read_bytes() == b"kept"


@pytest.mark.parametrize(
    "file,needle",
    [
        ("truncated.safetensors", "not a valid safetensors file"),
        ("lying_header.safetensors", "not a valid safetensors file"),
        ("nan_box.safetensors", "tensor `agent_boxes` has a NaN or infinite value"),
        ("wrong_shape.safetensors", "tensor `agent_boxes` has shape [6, 6], expected [N, 7]"),
        ("n_zero.safetensors", "no agents (N = 0)"),
        ("bad_class.safetensors", "class index 5, outside the 5 class_names"),
        ("bad_metadata.safetensors", "metadata `class_names`"),
        ("mismatched_n.safetensors", "tensor `agent_score` has shape [5], expected [6]"),
        ("wrong_dtype.safetensors", "tensor `agent_class` has dtype f32, expected i64"),
    ],
)
def test_every_malformed_fixture_raises_frame_error_naming_file_and_problem(file, needle):
    path = FIXTURES / "malformed" / file
    with pytest.raises(cadet.FrameError) as err:
        cadet.read_frame(path)
    assert str(path) in str(err.value) and needle in str(err.value)


def test_a_head_outside_the_contract_raises_contract_error():
    with pytest.raises(cadet.ContractError, match="agent_padding_mask"):
        cadet.Head(FIXTURES / "no_mask_head.onnx")
    with pytest.raises(cadet.ContractError, match="imports ONNX opset 13; the contract needs 17 or later"):
        cadet.Head(FIXTURES / "old_opset_head.onnx")
    with pytest.raises(ValueError, match="opset 13: the head contract needs ONNX opset 17"):
        cadet.export_head(None, {}, "unused.onnx", opset=13)
    with pytest.raises(FileNotFoundError, match="nope.onnx does not exist"):
        cadet.Head(FIXTURES / "nope.onnx")
    with pytest.raises(IsADirectoryError, match="is a directory"):
        cadet.Head(FIXTURES / "frames")
    with pytest.raises(cadet.ContractError, match="cannot load the ONNX model .*README.md"):
        cadet.Head(REPO / "README.md")
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    assert head.contract["query_dim"] == 16 and head.contract["name"] == "planted_head"
    # A frame without the head's inputs is named.
    sparse = cadet.read_frame(sorted((FIXTURES / "frames/sparsedrive").glob("*.safetensors"))[0])
    with pytest.raises(cadet.ContractError, match="agent_features|ego_features"):
        head.plan(sparse)


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        ({"theta": 2}, "theta"),
        ({"rho_lo": 0.7, "rho_hi": 0.3}, "rho_lo"),
        ({"lambda_": -1}, "lambda"),
        ({"removal": "blur"}, "removal `blur`"),
        ({"stability": "rerender"}, "real frames offer none and class"),
        ({"min_score": 1.5}, "min_score"),
        ({"min_influence_m": -1}, "min_influence_m"),
        ({"min_influence_m": "big"}, "min_influence_m must be a number"),
        ({"reach": "far"}, "reach `far`"),
        ({"workers": 0}, "workers"),
        ({"theta": "high"}, "theta must be a number"),
        ({"removal": None}, "removal must be a name"),
        ({"stability": 1}, "stability must be a name .a str., not 1"),
    ],
)
def test_bad_parameters_raise_value_error(kwargs, needle):
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace("[", r"\[")):
        cadet.audit(head, FIXTURES / "frames/planted", progress=False, **kwargs)


def test_frames_that_cannot_be_audited_are_named(tmp_path):
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    with pytest.raises(cadet.FrameError, match="no frame could be audited") as err:
        cadet.audit(head, FIXTURES / "malformed", progress=False)
    assert "nan_box.safetensors" in str(err.value) and "truncated.safetensors" in str(err.value)
    with pytest.raises(cadet.FrameError, match="no frame files"):
        cadet.audit(head, tmp_path, progress=False)
    # One base for CADET's own errors, to catch either.
    assert issubclass(cadet.FrameError, cadet.CadetError) and issubclass(cadet.ContractError, cadet.CadetError)
    assert not issubclass(cadet.CadetError, (ValueError, OSError))
    mixed = cadet.audit(head, [FIXTURES / "frames/planted", FIXTURES / "malformed/nan_box.safetensors"], progress=False)
    assert len(mixed.records) == 8 and len(mixed.rejected) == 1
    assert mixed.rejected[0][0].endswith("nan_box.safetensors") and "NaN" in mixed.rejected[0][1]
    assert mixed.summary["frames_not_audited"] == [{"file": mixed.rejected[0][0], "reason": mixed.rejected[0][1]}]


def test_a_set_whose_every_frame_fails_in_the_second_stage_is_an_error(tmp_path):
    """A head whose plan length follows the batch size passes stage 1 and
    fails every frame in stage 2: no summary of zero frames comes back."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    nodes = [
        helper.make_node("Shape", ["agent_padding_mask"], ["shape"]),
        helper.make_node("Slice", ["shape", "zero", "one"], ["batch"]),
        helper.make_node("Concat", ["batch", "batch", "two"], ["plan_shape"], axis=0),
        helper.make_node("ConstantOfShape", ["plan_shape"], ["plan"], value=helper.make_tensor("v", TensorProto.FLOAT, [1], [1.0])),
    ]
    constants = [onnx.numpy_helper.from_array(np.array(v, np.int64), n) for n, v in (("zero", [0]), ("one", [1]), ("two", [2]))]
    graph = helper.make_graph(
        nodes,
        "plan_length_follows_batch",
        [
            helper.make_tensor_value_info("agent_padding_mask", TensorProto.BOOL, ["B", "N"]),
            helper.make_tensor_value_info("agent_features", TensorProto.FLOAT, [1, "N", 16]),
            helper.make_tensor_value_info("ego_features", TensorProto.FLOAT, [1, 2]),
        ],
        [helper.make_tensor_value_info("plan", TensorProto.FLOAT, ["B", "T", 2])],
        initializer=constants,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "batch_length_head.onnx"
    onnx.save(model, str(path))
    with pytest.raises(cadet.FrameError, match="no frame could be audited") as err:
        cadet.audit(cadet.Head(path), FIXTURES / "frames/planted", progress=False)
    assert "plans changed length between the calls for one frame" in str(err.value)
    out = tmp_path / "out"
    done = cli("audit", "--model", str(path), "--frames", str(FIXTURES / "frames/planted"), "--out", str(out), "--quiet")
    assert done.returncode == 1 and "no frame could be audited" in done.stderr and not out.exists()


def test_plans_follow_removal():
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    frame = cadet.read_frame(FIXTURES / "frames/planted/frame_000.safetensors")
    full = head.plan(frame)
    assert full.shape == (6, 2)
    planted = json.loads(frame.metadata["cadet.planted_spurious"])
    assert not np.allclose(head.plan(frame, removed=planted), full), "removing the planted mailbox changes the plan"
    with pytest.raises(ValueError, match="out of range"):
        head.plan(frame, removed=[99])


def test_spurgen_and_bench_are_the_clis():
    scenes = cadet.spurgen.scenes(seed=3, count=12)
    assert scenes == cadet.spurgen.scenes(seed=3, count=12)
    assert [s["environment"] for s in scenes[:3]] == ["sunny", "rain", "night"]
    assert scenes[0]["truth"][0]["placement"] == "in-path"
    done = cli("bench", "--format", "json", "--seeds", "1", "--scenes", "30", "--quiet")
    assert done.returncode == 0, done.stderr
    theirs = json.loads(done.stdout)
    theirs.pop("timing")
    assert cadet.bench(seeds=1, scenes=30) == theirs
    with pytest.raises(ValueError, match="stability"):
        cadet.bench(seeds=1, scenes=30, stability="often")
    with pytest.raises(ValueError, match="removal must be a name"):
        cadet.bench(seeds=1, scenes=30, removal=None)


def test_to_pandas_has_a_row_per_agent():
    pd = pytest.importorskip("pandas")
    result = cadet.audit(cadet.Head(FIXTURES / "planted_head.onnx"), FIXTURES / "frames/planted", progress=False)
    table = result.to_pandas()
    assert isinstance(table, pd.DataFrame) and len(table) == sum(len(r["agents"]) for r in result.records)
    assert {"frame_id", "environment", "rho", "pcr", "flagged"} <= set(table.columns)


def test_the_audit_releases_the_gil(tmp_path):
    """While the engine audits on another thread, this one keeps running.
    A held GIL would stop it for the whole call once the worker has it: at
    most about one switch interval (5 ms) of spinning. Released, it spins at
    its own speed alone when a core is free, and measured at 16% of it with
    the machine's two cores busy with four other threads: the bar is 5% of
    the span, and never less than four switch intervals."""
    import sys
    import threading
    import time

    from cadet import _cadet

    head = cadet.Head(FIXTURES / "sparsedrive_head.onnx")
    # Forty versions of each frame, each its own file with its own bytes (a
    # file named twice is audited once, a copy of one's bytes not at all):
    # the header is padded with k spaces, which safetensors allows.
    frames = []
    for k in range(40):
        for p in sorted((FIXTURES / "frames/sparsedrive").glob("*.safetensors")):
            data = p.read_bytes()
            n = int.from_bytes(data[:8], "little")
            version = tmp_path / f"{k:02d}-{p.name}"
            version.write_bytes((n + k).to_bytes(8, "little") + data[8 : 8 + n] + b" " * k + data[8 + n :])
            frames.append(str(version))
    params = cadet._params(0.5, 0.2, 0.6, 1.0, 0.25, "mask", "class", False)
    alone, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 0.1:
        alone += 1
    rate = alone / 0.1
    span = {}

    def run():
        start = time.perf_counter()
        _cadet.audit(head._inner, frames, params, 1, False)  # the Rust call alone
        span["s"] = time.perf_counter() - start

    worker = threading.Thread(target=run)
    worker.start()
    spins = 0
    while worker.is_alive():
        spins += 1
    worker.join()
    assert span["s"] > 0.05, "the audit must take long enough to tell"
    bar_s = max(0.05 * span["s"], 4 * sys.getswitchinterval())
    assert spins > rate * bar_s, f"{spins} spins in {span['s']:.2f} s against {rate:.0f}/s alone"


def test_onnxruntime_is_found_in_the_wheel():
    found = cadet.find_onnxruntime()
    assert found is not None and "libonnxruntime.so" in found
    assert cadet.find_onnxruntime("/explicit/lib.so") == "/explicit/lib.so"


def test_stability_fit_names_records_that_are_not_audit_records():
    with pytest.raises(ValueError, match="record 0 is not an audit.jsonl record"):
        cadet.Stability.fit([{"a": 1}])
    with pytest.raises(ValueError, match="record 1 has an agent without `class` and `sigma`"):
        cadet.Stability.fit([{"agents": []}, {"agents": [{"class": "car"}]}])
    assert cadet.Stability.fit([{"agents": [{"class": "car", "sigma": 0.25}]}]).sigma_by_class == {"car": 0.25}
    for bad in ["abc", None, True, float("nan")]:
        with pytest.raises(ValueError, match="record 0 has an agent whose class is not a name or whose sigma"):
            cadet.Stability.fit([{"agents": [{"class": "car", "sigma": bad}]}])
    with pytest.raises(ValueError, match="class 'car' has sigma 0.25 and 0.5 .record 1.: these records come from more than one run"):
        cadet.Stability.fit([{"agents": [{"class": "car", "sigma": 0.25}]}, {"agents": [{"class": "car", "sigma": 0.5}]}])
    with pytest.raises(ValueError, match="no audited agent"):
        cadet.Stability.fit([])


def test_a_frame_and_a_head_that_disagree_on_plan_is_delta_are_refused():
    head = cadet.Head(FIXTURES / "planted_head.onnx")  # its metadata: cadet.plan_is_delta=false
    args = sample_frame()
    args["metadata"] = {**args["metadata"], "plan_is_delta": "TRUE"}
    with pytest.raises(cadet.ContractError, match="plan_is_delta=true, the head's says cadet.plan_is_delta=false"):
        head.plan(cadet.make_frame(**args))
    args["metadata"]["plan_is_delta"] = " false"
    assert len(head.plan(cadet.make_frame(**args))) == 6, "agreeing, it plans"


def test_a_cadet_error_survives_a_worker_process(tmp_path):
    # A worker (multiprocessing) sends its exception back pickled: the class
    # must be importable by its __module__.
    with pytest.raises(cadet.FrameError) as e:
        cadet.read_frame(FIXTURES / "malformed/truncated.safetensors")
    again = pickle.loads(pickle.dumps(e.value))
    assert type(again) is cadet.FrameError and str(again) == str(e.value)
    assert cadet.FrameError.__module__ == cadet.ContractError.__module__ == "cadet._cadet"


def test_a_mask_that_is_not_0_or_1_is_named_not_wrapped(tmp_path):
    for bad, named in (([257, 256, 1, 1, 0, 1], "257 at element 0"), ([1, 1, -1, 1, 1, 1], "-1 at element 2")):
        with pytest.raises(cadet.FrameError, match=f"`gt_plan_mask` has value {named}; a mask holds 0 or 1"):
            cadet.write_frame(tmp_path / "m.safetensors", **sample_frame(gt_plan_mask=np.array(bad)))
    assert not (tmp_path / "m.safetensors").exists()
    frame = cadet.write_frame(tmp_path / "m.safetensors", **sample_frame(gt_plan_mask=np.array([1, 0, 1, 1, 0, 1])))
    assert frame.tensors["gt_plan_mask"].tolist() == [1, 0, 1, 1, 0, 1]


def test_switches_counts_and_containers_are_checked_by_name():
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    frame = cadet.read_frame(FIXTURES / "frames/planted/frame_000.safetensors")
    with pytest.raises(ValueError, match="internal must be True or False, not 'no'"):
        cadet.audit(head, FIXTURES / "frames/planted", internal="no")
    with pytest.raises(ValueError, match="a removed agent index must be at most"):
        head.plan(frame, removed=[2**70])
    with pytest.raises(TypeError, match="removed must be a list of agent indices, not int 0"):
        head.plan(frame, removed=0)
    with pytest.raises(TypeError, match="frames must be a path, a Frame or a list of them, not int 5"):
        cadet.audit(head, 5)
    with pytest.raises(ValueError, match="workers must be at most"):
        cadet.audit(head, FIXTURES / "frames/planted", workers=2**64)
    with pytest.raises(ValueError, match="seed_base must be at most 18446744073709551615"):
        cadet.bench(seeds=1, seed_base=2**64, scenes=3)
    with pytest.raises(TypeError, match="metadata must be a mapping"):
        cadet.make_frame(**sample_frame(metadata=[1, 2]))
    with pytest.raises(TypeError, match="inputs are named by strings"):
        cadet.make_frame(**sample_frame(inputs={1: np.zeros(2, np.float32)}))


def test_small_misuses_are_named(tmp_path):
    head = cadet.Head(FIXTURES / "planted_head.onnx")
    assert repr(head).endswith("agents=any, query_dim=16)"), repr(head)
    with pytest.raises(TypeError, match="params must be a mapping of parameter names to values"):
        cadet.Auditor(head, "theta")
    with pytest.raises(TypeError, match="a Frame comes from cadet.read_frame"):
        cadet.Frame(None)
    with pytest.raises(ValueError, match="sigma of class 'vehicle'"):
        cadet.Stability({"vehicle": "zz"}, "none")
    assert cadet.Stability({"vehicle": 0.3}, "none").sigma_by_class == {}
    with pytest.raises(FileNotFoundError, match="does not exist"):
        cadet.read_frame(tmp_path / "missing.safetensors")
    with pytest.raises(IsADirectoryError, match="is a directory, not a frame file"):
        cadet.read_frame(tmp_path)
    # numpy values in the metadata are written as their Python values; others are named.
    meta = {"frame_id": "np", "class_names": np.array(["vehicle", "pedestrian", "tree"]), "timestep_s": np.float32(0.5)}
    made = cadet.make_frame(**sample_frame(metadata=meta))
    assert (made.class_names, made.timestep_s) == (["vehicle", "pedestrian", "tree"], 0.5)
    with pytest.raises(TypeError, match="metadata `team`: a value that is not a string is written as JSON, and object cannot be"):
        cadet.make_frame(**sample_frame(metadata={"team": object()}))
    with pytest.raises(cadet.FrameError, match="input name `__metadata__` is reserved"):
        cadet.make_frame(**sample_frame(inputs={"__metadata__": np.zeros(2, np.float32)}))
    result = cadet.audit(head, FIXTURES / "frames/planted", progress=False)
    with pytest.raises(ValueError, match="out_dir is empty"):
        result.write("")
    bad = tmp_path / "audit.jsonl"
    bad.write_text(json.dumps(result.records[0]) + "\n\n{not json\n")
    with pytest.raises(ValueError, match=r"audit.jsonl: line 3 is not a JSON record"):
        cadet.Stability.from_audit_jsonl(tmp_path)


def test_bool_boxes_are_refused_and_a_frame_in_memory_takes_the_future_too(tmp_path):
    boxes = sample_frame()["agent_boxes"]
    with pytest.raises(cadet.FrameError, match="tensor `agent_boxes` must be numeric, not bool"):
        cadet.make_frame(**sample_frame(agent_boxes=boxes.astype(bool)))
    future = np.tile(boxes[None].astype(np.float32), (6, 1, 1))
    made = cadet.make_frame(**sample_frame(gt_future_boxes=future, gt_future_mask=np.ones((6, 4), np.uint8)))
    written = cadet.write_frame(tmp_path / "f.safetensors", **sample_frame(gt_future_boxes=future, gt_future_mask=np.ones((6, 4), np.uint8)))
    assert np.array_equal(made.tensors["gt_future_boxes"], written.tensors["gt_future_boxes"])


def test_a_stability_of_something_other_than_numbers_is_named():
    with pytest.raises(ValueError, match="sigma of class 'a' must be a number, not 'x'"):
        cadet.Stability({"a": "x"})
    with pytest.raises(TypeError, match="sigma_by_class must be a mapping"):
        cadet.Stability([0.1])
    assert cadet.Stability({"vehicle": np.float32(0.25)}).sigma_by_class == {"vehicle": 0.25}
