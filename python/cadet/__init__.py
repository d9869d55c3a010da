"""CADET from Python: audit a driving planner for causal confusion with the
same Rust engine as the ``cadet`` command, in-process.

The four things a planner team does::

    import cadet

    head = cadet.Head("fixtures/planted_head.onnx")          # checked against the head contract
    result = cadet.audit(head, ["fixtures/frames/planted"])  # the two-stage audit of frame files
    result.summary["flags_per_frame"]                        # summary.json, as a dict
    result.write("out/")                                     # exactly `cadet audit --out out/`

    auditor = cadet.Auditor(head, stability=cadet.Stability.fit(result.records))
    plan = auditor.tcm_plan(cadet.read_frame("frame.safetensors"))   # every tick of a closed loop

Frames are DESIGN.md section 4's safetensors files: :func:`read_frame` and
:func:`write_frame` are the Rust reader and writer (every problem named, a
bad frame never written). SpurGen and the bench are :mod:`cadet.spurgen` and
:func:`bench`. A PyTorch head becomes a contract ONNX file with
:func:`cadet.export.export_head` (needs ``torch``; importing ``cadet`` does
not).

Errors: :class:`FrameError` (a frame file), :class:`ContractError` (a head,
or a frame that does not fit the head), both a :class:`CadetError` (catch
that for either); :class:`ValueError` (parameters),
:class:`TypeError` (an object where a :class:`Head` or :class:`Frame`
belongs), :class:`OSError` (a head or frame file that is missing, a folder that cannot
be written), each with the CLI's message. The GIL is released while the engine runs.

ONNX Runtime is found without configuration: the ``onnxruntime`` wheel in
this environment (its ``capi/libonnxruntime.so*``), else ``ORT_DYLIB_PATH``,
else the project's ``.cache/onnxruntime``.
"""

from __future__ import annotations

import importlib.util
import json
import math
import numbers
import os
import pathlib
import warnings
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _cadet
from ._cadet import CadetError, ContractError, FrameError

__all__ = [
    "AuditResult",
    "Auditor",
    "CadetError",
    "ContractError",
    "Frame",
    "FrameError",
    "Head",
    "Stability",
    "audit",
    "bench",
    "export_head",
    "find_onnxruntime",
    "make_frame",
    "prior_reach",
    "read_frame",
    "spurgen",
    "write_frame",
]

PathLike = Union[str, "os.PathLike[str]"]

#: The ONNX Runtime release the engine speaks to.
ONNXRUNTIME_VERSION = "1.31.1"


def _number(name: str, value: Any) -> float:
    """A parameter as a finite float: Python and numpy numbers alike, never
    a bool; NaN and infinity named here (JSON, which carries the parameters
    to the engine, cannot hold them). Like every parameter error, a
    ValueError."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, not {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {number}")
    return number


#: The largest whole number the engine takes (a 64-bit count or seed).
_MAX_WHOLE = 2**64 - 1


def _whole(name: str, value: Any, minimum: int, maximum: int = _MAX_WHOLE) -> int:
    """A count or an index as an int in [``minimum``, ``maximum``] (Python
    and numpy integers alike); a ValueError names a bad one, a number too
    large for the engine included (not an OverflowError without a name)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be a whole number, not {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    if value > maximum:
        raise ValueError(f"{name} must be at most {maximum}, got {value}")
    return int(value)


def _flag(name: str, value: Any) -> bool:
    """A switch as a bool: True or False (numpy's too), never a truthy
    string (``"no"`` is not False)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, not {value!r}")
    return bool(value)


def _choice(name: str, value: Any) -> str:
    """A named choice (removal, stability, reach) as a str; which names are
    choices the engine says. ``None`` or a number is named here, not read
    as the name ``"None"``."""
    if not isinstance(value, str):
        raise ValueError(f"{name} must be a name (a str), not {value!r}")
    return value


def _expect(name: str, value: Any, kind: type) -> Any:
    if not isinstance(value, kind):
        raise TypeError(f"{name} must be a cadet.{kind.__name__}, not {type(value).__name__} {value!r}")
    return value

# ---------------------------------------------------------------- ONNX Runtime


def find_onnxruntime(explicit: Optional[PathLike] = None) -> Optional[str]:
    """The ONNX Runtime library the engine will load, or ``None`` when the
    engine should try ``ORT_DYLIB_PATH`` and the project's ``.cache`` itself.

    In order: ``explicit``; the ``onnxruntime`` wheel installed beside this
    package (found without importing it); ``ORT_DYLIB_PATH``.
    """
    if explicit is not None:
        return os.fspath(explicit)
    try:
        spec = importlib.util.find_spec("onnxruntime")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        capi = pathlib.Path(spec.origin).parent / "capi"
        exact = capi / f"libonnxruntime.so.{ONNXRUNTIME_VERSION}"
        if exact.is_file():
            return str(exact)
        found = sorted(p for p in capi.glob("libonnxruntime.so*") if "providers" not in p.name)
        if found:
            return str(found[-1])
    env = os.environ.get("ORT_DYLIB_PATH")
    if env:
        return env
    return None


# ---------------------------------------------------------------- frames

_FLOAT_TENSORS = ("agent_boxes", "agent_velocity", "agent_score", "ego_velocity", "gt_plan", "gt_future_boxes")
_MASK_TENSORS = ("gt_plan_mask", "gt_future_mask")


class Frame:
    """A validated frame file (DESIGN.md section 4).

    ``tensors`` holds every tensor as a numpy array (``agent_boxes`` [N, 7],
    ``agent_velocity`` [N, 2], ``agent_class`` [N], ``agent_score`` [N],
    ``ego_velocity`` [2], the head's own inputs, and the optional ``gt_*``
    ground truth), each also an attribute (``frame.agent_boxes``); the
    contract's metadata are attributes too (``frame_id``, ``environment``,
    ``class_names``, ``timestep_s``), every key of it, yours included, is in
    ``metadata``.
    """

    __slots__ = ("_inner", "_tensors")

    def __init__(self, inner: Any):
        # Built by read_frame, make_frame and write_frame, never by hand.
        if not isinstance(inner, _cadet.PyFrame):
            raise TypeError("a Frame comes from cadet.read_frame, cadet.make_frame or cadet.write_frame, not from Frame(...)")
        self._inner = inner
        self._tensors: Optional[Dict[str, np.ndarray]] = None

    path = property(lambda self: self._inner.path, doc="The file it was read from or written to; None for a frame built by make_frame.")
    frame_id = property(lambda self: self._inner.frame_id, doc="The frame's id (metadata frame_id, else the file's stem).")
    environment = property(lambda self: self._inner.environment, doc="The environment the stability term groups by (metadata environment).")
    class_names = property(lambda self: self._inner.class_names, doc="The names agent_class indexes (metadata class_names).")
    timestep_s = property(lambda self: self._inner.timestep_s, doc="Seconds between plan waypoints (metadata timestep_s).")
    metadata = property(lambda self: self._inner.metadata, doc="Every metadata key, as strings.")
    n_agents = property(lambda self: self._inner.n_agents, doc="N, the number of agents.")

    @property
    def tensors(self) -> Dict[str, np.ndarray]:
        """Every tensor by name, as numpy arrays (copies, made once)."""
        if self._tensors is None:
            self._tensors = dict(self._inner.tensors)
        return self._tensors

    def __getattr__(self, name: str) -> np.ndarray:
        # agent_boxes, ego_velocity, gt_plan, ..., and the head's inputs.
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self.tensors[name]
        except KeyError:
            if name in ("gt_plan", "gt_plan_mask", "gt_future_boxes", "gt_future_mask"):
                return None  # type: ignore[return-value]
            raise AttributeError(f"frame {self.frame_id!r} has no tensor or attribute {name!r}") from None

    @property
    def inputs(self) -> Dict[str, np.ndarray]:
        """The tensors beyond the descriptive ones: what only the head reads."""
        skip = {"agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity", *_MASK_TENSORS, "gt_plan", "gt_future_boxes"}
        return {k: v for k, v in self.tensors.items() if k not in skip}

    def __repr__(self) -> str:
        return self._inner.__repr__()


def read_frame(path: PathLike) -> Frame:
    """Reads and validates a frame file; :class:`FrameError` names the file
    and every problem (a path that is no file is Python's
    ``FileNotFoundError`` or ``IsADirectoryError``, as for a :class:`Head`)."""
    return Frame(_cadet.read_frame(os.fspath(path)))


def _as_tensor(name: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.dtype.byteorder not in "=|":
        # Big-endian (or explicitly little-endian) arrays: the engine reads
        # native order, so the same values in it.
        array = array.astype(array.dtype.newbyteorder("="))
    if name == "agent_class":
        if array.dtype.kind not in "iu":
            raise FrameError(f"tensor `agent_class` must hold integers (class indices), not {array.dtype}")
        if array.dtype.kind == "u" and array.size and int(array.max()) > np.iinfo(np.int64).max:
            raise FrameError(f"tensor `agent_class` holds {int(array.max())}, beyond int64: class indices index class_names")
        array = array.astype(np.int64, copy=False)
    elif name in _MASK_TENSORS:
        # A float mask would be truncated on the cast: 0.5 is not "valid".
        if array.dtype.kind not in "biu":
            raise FrameError(f"tensor `{name}` must hold bool or integer 0/1, not {array.dtype}")
        if array.dtype.kind in "iu" and array.size:
            # Checked before the cast, which would wrap 256 to 0 and -1 to
            # 255; in the reader's words for a mask value.
            outside = np.flatnonzero((array.ravel() != 0) & (array.ravel() != 1))
            if outside.size:
                element = int(outside[0])
                raise FrameError(f"tensor `{name}` has value {int(array.ravel()[element])} at element {element}; a mask holds 0 or 1")
        array = array.astype(np.uint8, copy=False)
    elif array.dtype == np.float64 or name in _FLOAT_TENSORS:
        # numpy's default float is float64; frames hold float32.
        if array.dtype.kind not in "fiu":
            # A bool array is not a number: True as 1.0 m is a mistake.
            raise FrameError(f"tensor `{name}` must be numeric, not {array.dtype}")
        # A float64 beyond float32's range becomes inf, which the reader
        # then names; numpy's own overflow warning would only repeat it.
        with np.errstate(over="ignore"):
            array = array.astype(np.float32, copy=False)
    # In place in the engine when contiguous. (np.ascontiguousarray would
    # make a 0-d array 1-d: a scalar tensor is kept as shape ().)
    return array if array.flags.c_contiguous else array.copy(order="C")


def _frame_parts(tensor_values: Mapping[str, Any], inputs: Optional[Mapping[str, Any]], metadata: Optional[Mapping[str, Any]]) -> tuple:
    for what, given in (("inputs", inputs), ("metadata", metadata)):
        if given is not None and not isinstance(given, Mapping):
            raise TypeError(f"{what} must be a mapping of names to values, not {type(given).__name__}")
    for name in inputs or {}:
        if not isinstance(name, str):
            raise TypeError(f"inputs are named by strings (the head's input names), not {type(name).__name__} {name!r}")
    tensors: Dict[str, np.ndarray] = {}
    for name, value in tensor_values.items():
        if value is not None:
            tensors[name] = _as_tensor(name, value)
    for name, value in (inputs or {}).items():
        if name == "__metadata__":
            raise FrameError("input name `__metadata__` is reserved: safetensors keeps the file's metadata under it")
        if name in tensors:
            raise FrameError(f"input `{name}` is also a descriptive tensor of the frame; pass it once")
        tensors[name] = _as_tensor(name, value)
    meta: Dict[str, str] = {}
    given_as: Dict[str, Any] = {}
    for k, v in (metadata or {}).items():
        key = str(k)
        if key in given_as:
            # A dict may hold 1 and "1": one of them would vanish silently.
            raise ValueError(f"metadata keys {given_as[key]!r} and {k!r} are both written as {key!r}; give each key once, as a str")
        given_as[key] = k
        meta[key] = v if isinstance(v, str) else _metadata_json(key, v)
    return tensors, meta


def _metadata_json(key: str, value: Any) -> str:
    """A metadata value that is not a string, as JSON; numpy scalars and
    arrays as their Python values."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    try:
        return json.dumps(value)
    except (TypeError, ValueError) as e:
        raise TypeError(f"metadata `{key}`: a value that is not a string is written as JSON, and {type(value).__name__} cannot be ({e})") from None


def write_frame(
    path: PathLike,
    *,
    agent_boxes: Any,
    agent_velocity: Any,
    agent_class: Any,
    agent_score: Any,
    ego_velocity: Any,
    inputs: Optional[Mapping[str, Any]] = None,
    gt_plan: Any = None,
    gt_plan_mask: Any = None,
    gt_future_boxes: Any = None,
    gt_future_mask: Any = None,
    metadata: Optional[Mapping[str, Any]] = None,
) -> Frame:
    """Writes a frame file with the Rust writer and returns it as read back.

    ``metadata`` holds ``frame_id``, ``environment``, ``class_names`` (a list,
    written as JSON), ``timestep_s`` and any key of your own; values that are
    not strings are written as JSON. Float arrays are stored as float32,
    ``agent_class`` as int64. The frame is checked as ``cadet audit`` checks
    it before anything is written (its size too: at most the reader's 512
    MiB); :class:`FrameError` names every problem and leaves an existing
    file untouched. A path that cannot be written (a missing folder, a
    directory) is an :class:`OSError`.
    """
    tensors, meta = _frame_parts(
        {
            "agent_boxes": agent_boxes,
            "agent_velocity": agent_velocity,
            "agent_class": agent_class,
            "agent_score": agent_score,
            "ego_velocity": ego_velocity,
            "gt_plan": gt_plan,
            "gt_plan_mask": gt_plan_mask,
            "gt_future_boxes": gt_future_boxes,
            "gt_future_mask": gt_future_mask,
        },
        inputs,
        metadata,
    )
    return Frame(_cadet.write_frame_tensors(os.fspath(path), tensors, meta))


def make_frame(
    *,
    agent_boxes: Any,
    agent_velocity: Any,
    agent_class: Any,
    agent_score: Any,
    ego_velocity: Any,
    inputs: Optional[Mapping[str, Any]] = None,
    gt_plan: Any = None,
    gt_plan_mask: Any = None,
    gt_future_boxes: Any = None,
    gt_future_mask: Any = None,
    metadata: Optional[Mapping[str, Any]] = None,
) -> Frame:
    """The frame :func:`write_frame` would write, built in memory and never
    written: what a closed loop hands the :class:`Auditor` every tick. The
    same checks; :class:`FrameError` names every problem."""
    tensors, meta = _frame_parts(
        {
            "agent_boxes": agent_boxes,
            "agent_velocity": agent_velocity,
            "agent_class": agent_class,
            "agent_score": agent_score,
            "ego_velocity": ego_velocity,
            "gt_plan": gt_plan,
            "gt_plan_mask": gt_plan_mask,
            "gt_future_boxes": gt_future_boxes,
            "gt_future_mask": gt_future_mask,
        },
        inputs,
        metadata,
    )
    return Frame(_cadet.make_frame_tensors(tensors, meta))


# ---------------------------------------------------------------- the head


class Head:
    """A planning head (ONNX, DESIGN.md section 3), checked against the
    contract when it loads: :class:`ContractError` names every violation
    (and a file ONNX Runtime cannot load as a model).

    ``head.contract`` is the dict ``GET /api/models`` gives for it;
    ``head.plan(frame, removed=[...])`` plans with those agents dropped.
    ONNX Runtime is loaded once per process, by the first head: a later
    head's ``ort_lib`` does not load another. What is ONNX Runtime's fault,
    not the head's, is a :class:`RuntimeError` (never a ContractError): no
    library anywhere (it lists every place that was looked at), a file that
    is not the library, another library than the one loaded, a device the
    build or the library lacks.
    """

    def __init__(self, path: PathLike, device: str = "cpu", intra_threads: int = 1, ort_lib: Optional[PathLike] = None):
        self._inner = _cadet.PyHead(os.fspath(path), device, _whole("intra_threads", intra_threads, 1), find_onnxruntime(ort_lib))
        self.contract: Dict[str, Any] = json.loads(self._inner.contract_json())

    @property
    def path(self) -> str:
        return self._inner.path

    def plan(self, frame: Frame, removed: Optional[Iterable[int]] = None) -> np.ndarray:
        """The plan, ``[T, 2]`` metres in the ego frame (cumulative), with the
        agents of ``removed`` (indices) dropped by the key-padding mask."""
        _expect("frame", frame, Frame)
        if removed is not None and (isinstance(removed, (str, bytes)) or not isinstance(removed, Iterable)):
            raise TypeError(f"removed must be a list of agent indices, not {type(removed).__name__} {removed!r}")
        return self._inner.plan(frame._inner, None if removed is None else [_whole("a removed agent index", i, 0) for i in removed])

    def __repr__(self) -> str:
        return self._inner.__repr__()


# ---------------------------------------------------------------- the audit


def _params(
    theta: float,
    rho_lo: float,
    rho_hi: float,
    lambda_: float,
    min_score: float,
    removal: str,
    stability: str,
    internal: bool,
    min_influence_m: Optional[float] = None,
    reach: str = "closing",
) -> str:
    request = {
        "theta": _number("theta", theta),
        "rho_lo": _number("rho_lo", rho_lo),
        "rho_hi": _number("rho_hi", rho_hi),
        "lambda": _number("lambda_", lambda_),
        "min_score": _number("min_score", min_score),
        "removal": _choice("removal", removal),
        "stability": _choice("stability", stability),
        "reach": _choice("reach", reach),
        "internal": _flag("internal", internal),
    }
    # Absent: the engine's default (one source of truth, the Rust constant).
    if min_influence_m is not None:
        request["min_influence_m"] = _number("min_influence_m", min_influence_m)
    return json.dumps(request)


class AuditResult:
    """The audit of a set of frames: ``records`` (audit.jsonl's objects),
    ``summary`` (summary.json), ``rejected`` (frames that could not be
    audited, with why), ``to_pandas()`` and ``write(out_dir)``."""

    def __init__(self, run: Any):
        self._run = run
        self._records: Optional[List[Dict[str, Any]]] = None
        self.summary: Dict[str, Any] = json.loads(run.summary_json())
        self.rejected: List[tuple] = list(run.rejected())

    @property
    def records(self) -> List[Dict[str, Any]]:
        """audit.jsonl's objects, in input order (turned into dicts on first
        use: a run that is only written never pays for them)."""
        if self._records is None:
            self._records = json.loads(self._run.records_json())
        return self._records

    def write(self, out_dir: PathLike) -> None:
        """Writes exactly ``cadet audit --out``'s files: audit.jsonl,
        summary.json, summary.md and the SVG figures."""
        out = os.fspath(out_dir)
        if not out:
            raise ValueError("out_dir is empty: name the folder to write into")
        self._run.write(out)

    def to_pandas(self):
        """One row per agent of every frame (pandas must be installed)."""
        try:
            import pandas as pd
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("AuditResult.to_pandas needs pandas: pip install pandas") from e
        rows = []
        for r in self.records:
            for a in r["agents"]:
                rows.append({"frame_id": r["frame_id"], "environment": r["environment"], **a})
        return pd.DataFrame(rows)

    def __repr__(self) -> str:
        return f"AuditResult(frames={self.summary.get('frames')}, rejected={len(self.rejected)}, flags_per_frame={self.summary.get('flags_per_frame')})"


def _frame_paths(frames: Union[PathLike, Frame, Iterable[Union[PathLike, Frame]]], name: str = "frames") -> List[str]:
    if isinstance(frames, (str, os.PathLike, Frame)):
        frames = [frames]
    if isinstance(frames, bytes) or not isinstance(frames, Iterable):
        raise TypeError(f"{name} must be a path, a Frame or a list of them, not {type(frames).__name__} {frames!r}")
    out = []
    for f in frames:
        if isinstance(f, Frame):
            if f.path is None:
                # Its frame id is no file: reading one of that name would
                # audit another frame.
                alone = ", or audit it alone with an Auditor" if name == "frames" else ""
                raise TypeError(f"frame {f.frame_id!r} was built in memory (make_frame) and {name} are read from frame files: write it with write_frame{alone}")
            out.append(f.path)
        elif isinstance(f, (str, os.PathLike)):
            path = os.fspath(f)
            if not path:
                raise ValueError(f"an empty path among the {name}: name a frame file or a folder of them")
            out.append(path)
        else:
            raise TypeError(f"{name} are paths, folders or cadet.Frame objects, not {type(f).__name__} {f!r}")
        if not os.path.exists(out[-1]):
            # A typo is Python's error, not a frame the audit leaves out.
            raise FileNotFoundError(f"{name}: {out[-1]} does not exist (name a frame file or a folder of them)")
    if not out:
        raise ValueError(f"no {name} given" if name != "frames" else "no frames to audit")
    return out


def audit(
    head: Head,
    frames: Union[PathLike, Frame, Iterable[Union[PathLike, Frame]]],
    *,
    theta: float = 0.5,
    rho_lo: float = 0.2,
    rho_hi: float = 0.6,
    lambda_: float = 1.0,
    min_score: float = 0.25,
    min_influence_m: Optional[float] = None,
    reach: str = "closing",
    removal: str = "mask",
    stability: str = "class",
    internal: bool = True,
    workers: Optional[int] = None,
    progress: bool = True,
) -> AuditResult:
    """The two-stage audit of ``cadet audit``: frame files, folders of them,
    or :class:`Frame` objects read or written as files (a frame built by
    :func:`make_frame` has none: audit it with an :class:`Auditor`). Same defaults and the same
    records; frames that cannot be audited are in ``result.rejected``.
    ``min_influence_m`` (metres; ``None``: the engine's default, 0: the
    paper's) is the raw plan change below which an agent is not scored;
    ``reach`` is the physics prior's (``closing``: a lead the ego meets counts at
    any distance, else as ``speed``; ``speed``; ``fixed``: 60 m and 4 s at every speed).
    ``removal`` is how TCM removes the flagged agents: ``mask`` (key padding,
    the removal operator), ``zero``, ``mean`` (the set's mean query) or
    ``prototype`` (the plan averaged over a 4-prototype k-means dictionary of
    the set's queries, the paper's backdoor-style variant).
    ``progress`` draws the CLI's progress bar on a terminal."""
    _expect("head", head, Head)
    params = _params(theta, rho_lo, rho_hi, lambda_, min_score, removal, stability, internal, min_influence_m, reach)
    workers = None if workers is None else _whole("workers", workers, 1)
    return AuditResult(_cadet.audit(head._inner, _frame_paths(frames), params, workers, _flag("progress", progress)))


class Stability:
    """Sigma per class, as a calibration set gives it: what the online
    :class:`Auditor` scores with (the batch audit estimates it over its set)."""

    def __init__(self, sigma_by_class: Optional[Mapping[str, float]] = None, mode: str = "class"):
        if mode not in ("class", "none"):
            raise ValueError(f"stability mode {mode!r} is not one of class, none")
        self.mode = mode
        if sigma_by_class is not None and not isinstance(sigma_by_class, Mapping):
            raise TypeError(f"sigma_by_class must be a mapping of class names to sigma, not {type(sigma_by_class).__name__}")
        # Checked in either mode (a bad value is a mistake even where mode
        # `none` then scores with sigma 0), kept in mode `class` only.
        checked = {str(k): _number(f"sigma of class {k!r}", v) for k, v in (sigma_by_class or {}).items()}
        for k, v in checked.items():
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"sigma of class {k!r} is {v}; sigma lies in [0, 1]")
        self.sigma_by_class: Dict[str, float] = checked if mode == "class" else {}

    @classmethod
    def fit(cls, records: Union[AuditResult, Iterable[Mapping[str, Any]]]) -> "Stability":
        """The class-level sigma of a batch audit, read off its records (every
        audited agent of a class carries its class's sigma)."""
        if isinstance(records, AuditResult):
            records = records.records
        sigma: Dict[str, float] = {}
        for k, r in enumerate(records):
            if not isinstance(r, Mapping) or not isinstance(r.get("agents"), list):
                raise ValueError(f"record {k} is not an audit.jsonl record (a mapping with an `agents` list): {str(r)[:80]}")
            for a in r["agents"]:
                if not isinstance(a, Mapping) or not {"class", "sigma"} <= a.keys():
                    raise ValueError(f"record {k} has an agent without `class` and `sigma`: {str(a)[:80]}")
                if not a.get("audited", True):
                    continue
                name, value = a["class"], a["sigma"]
                if not isinstance(name, str) or isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                    raise ValueError(f"record {k} has an agent whose class is not a name or whose sigma is not a finite number: {str(a)[:80]}")
                # Every audited agent of a class carries the run's one sigma:
                # two values mean records of two runs.
                if sigma.setdefault(name, float(value)) != float(value):
                    raise ValueError(f"class {name!r} has sigma {sigma[name]} and {float(value)} (record {k}): these records come from more than one run")
        if not sigma:
            raise ValueError("no audited agent in these records: there is no sigma to fit")
        return cls(sigma, "class")

    @classmethod
    def from_summary(cls, summary: Union[PathLike, Mapping[str, Any]]) -> "Stability":
        """The sigma a batch audit scored with, from its summary.json (a path,
        a ``cadet audit --out`` folder, or the dict): its ``stability`` and
        ``sigma_by_class``."""
        source = "the summary"
        if not isinstance(summary, Mapping):
            p = pathlib.Path(summary)
            if p.is_dir():
                p = p / "summary.json"
            source = str(p)
            with open(p, encoding="utf-8") as f:
                try:
                    summary = json.load(f)
                except json.JSONDecodeError as e:
                    raise ValueError(f"{source} is not JSON: {e}") from None
            if not isinstance(summary, Mapping):
                raise ValueError(f"{source} holds a JSON {type(summary).__name__}, not a cadet audit summary (an object)")
        mode = summary.get("stability", "class")
        if "sigma_by_class" not in summary and mode == "class":
            raise ValueError(f"{source} has no sigma_by_class (written before it existed); use Stability.from_audit_jsonl on its run")
        sigma_by_class = summary.get("sigma_by_class", {})
        if not isinstance(sigma_by_class, Mapping):
            raise ValueError(f"{source}: sigma_by_class must be an object of class names to sigma, not {sigma_by_class!r}")
        return cls(sigma_by_class, mode)

    @classmethod
    def from_audit_jsonl(cls, path: PathLike) -> "Stability":
        """:meth:`fit` on a ``cadet audit --out`` folder's audit.jsonl (or the file)."""
        p = pathlib.Path(path)
        if p.is_dir():
            p = p / "audit.jsonl"
        records = []
        with open(p, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise ValueError(f"{p}: line {number} is not a JSON record: {e}") from None
        return cls.fit(records)

    @classmethod
    def none(cls) -> "Stability":
        """sigma = 0: the paper's single-frame protocol."""
        return cls(None, "none")

    def __repr__(self) -> str:
        return f"Stability(mode={self.mode!r}, sigma_by_class={self.sigma_by_class})"


class Auditor:
    """The online audit, one frame at a time, for a closed loop: the same
    stage 1, scores, stage 2 and internal effect as :func:`audit` gives the
    frame when its sigma is ``stability``'s. ``audit(frame)`` returns the
    record; ``tcm_plan(frame)`` the PCR-TCM plan.

    ``params`` takes :func:`audit`'s keywords, with the same defaults:
    ``theta``, ``rho_lo``, ``rho_hi``, ``lambda_``, ``min_score``,
    ``min_influence_m``, ``reach``, ``removal`` and ``internal``; sigma
    comes from ``stability`` (default :meth:`Stability.none`, sigma = 0), a
    class it does not name scoring with sigma 0 (with a warning, once per
    class).

    ``mean`` and ``prototype`` removal substitute what a set gives (the mean
    agent query; a k-means dictionary of them), which one frame does not
    have: they fit it on ``calibration``, frame files or folders of them
    (every one must fit the head), as :func:`audit` fits it on its own set;
    typically the frames ``stability`` was fitted on (folders are not read
    recursively). With the batch's set and sigma, a frame's record is the
    batch's. ``mask`` and ``zero`` substitute nothing a set gives and refuse
    a calibration. ``auditor.calibration`` says what was fitted on."""

    def __init__(
        self,
        head: Head,
        params: Optional[Mapping[str, Any]] = None,
        stability: Optional[Stability] = None,
        calibration: Optional[Union[PathLike, Iterable[PathLike]]] = None,
    ):
        p = {
            "theta": 0.5,
            "rho_lo": 0.2,
            "rho_hi": 0.6,
            "lambda_": 1.0,
            "min_score": 0.25,
            "min_influence_m": None,
            "reach": "closing",
            "removal": "mask",
            "internal": True,
        }
        if params is not None and not isinstance(params, Mapping):
            raise TypeError(f"params must be a mapping of parameter names to values (e.g. {{'theta': 0.4}}), not {type(params).__name__}")
        unknown = set(params or {}) - set(p)
        if unknown:
            raise ValueError(f"unknown parameter(s) {sorted(unknown)}; the auditor takes {sorted(p)}")
        p.update(params or {})
        _expect("head", head, Head)
        stability = _expect("stability", stability or Stability.none(), Stability)
        self.stability = stability
        params_json = _params(
            p["theta"],
            p["rho_lo"],
            p["rho_hi"],
            p["lambda_"],
            p["min_score"],
            p["removal"],
            stability.mode,
            p["internal"],
            p["min_influence_m"],
            p["reach"],
        )
        calibration_paths = None if calibration is None else _frame_paths(calibration, "calibration frames")
        self._inner = _cadet.PyAuditor(head._inner, params_json, stability.sigma_by_class, calibration_paths)
        #: What ``mean`` or ``prototype`` removal was fitted on: ``frames``,
        #: ``queries`` (agent queries in them) and ``dictionary`` (as
        #: summary.json's, prototype only); ``None`` for mask and zero.
        self.calibration: Optional[Dict[str, Any]] = json.loads(self._inner.calibration_json())
        self._without_sigma: set = set()

    def _check_classes(self, frame: Frame) -> None:
        """Warns once per class that a frame has and the stability does not
        name: its agents score with sigma 0, which a misspelt or missing
        class would otherwise do silently."""
        if self.stability.mode != "class":
            return
        names = frame.class_names
        for index in set(frame._inner.tensor("agent_class").tolist()):
            name = names[index] if 0 <= index < len(names) else str(index)
            if name not in self.stability.sigma_by_class and name not in self._without_sigma:
                self._without_sigma.add(name)
                warnings.warn(
                    f"class {name!r} has no sigma in this Auditor's Stability (it names {sorted(self.stability.sigma_by_class)}); "
                    "its agents are scored with sigma 0",
                    stacklevel=3,
                )

    def audit(self, frame: Frame) -> Dict[str, Any]:
        """The frame's record, an audit.jsonl line as a dict: per agent its
        influence, rho and its terms, sigma, PCR score and flag; the base
        and PCR-TCM plans. :class:`ContractError` when the frame does not
        fit the head."""
        self._check_classes(_expect("frame", frame, Frame))
        return json.loads(self._inner.audit_json(frame._inner))

    def tcm_plan(self, frame: Frame) -> np.ndarray:
        """The PCR-TCM plan of the frame, ``[T, 2]`` metres: the head's plan
        with the agents the audit flags removed (the record's
        ``plan_tcm``)."""
        self._check_classes(_expect("frame", frame, Frame))
        return self._inner.tcm_plan(frame._inner)


# ---------------------------------------------------------------- the physics prior


def prior_reach(ego_forward_mps: float, reach: str = "closing") -> Tuple[float, float]:
    """The physics prior's corridor look-ahead (m) and urgency horizon T_max
    (s) for an ego moving forward at ``ego_forward_mps`` (m/s; negative counts
    as standing still), under ``reach`` (``closing``, ``speed`` or
    ``fixed``) and the engine's other defaults - the numbers an audit uses.
    Under ``closing``, an agent the ego meets at constant velocity is on the
    path past the look-ahead too; every other agent is held to it."""
    return _cadet.prior_reach(_number("ego_forward_mps", ego_forward_mps), _choice("reach", reach))


# ---------------------------------------------------------------- SpurGen and the bench


def bench(
    *,
    seeds: int = 5,
    seed_base: int = 0,
    scenes: int = 400,
    theta: float = 0.5,
    rho_lo: float = 0.2,
    rho_hi: float = 0.6,
    lambda_: float = 1.0,
    removal: str = "null",
    stability: str = "none",
    reach: str = "closing",
    min_influence_m: Optional[float] = None,
) -> Dict[str, Any]:
    """``cadet bench --format json`` (without ``timing``) as a dict."""
    floor = None if min_influence_m is None else _number("min_influence_m", min_influence_m)
    return json.loads(
        _cadet.bench_json(
            _whole("seeds", seeds, 0),
            _whole("seed_base", seed_base, 0),
            _whole("scenes", scenes, 0),
            _number("theta", theta),
            _number("rho_lo", rho_lo),
            _number("rho_hi", rho_hi),
            _number("lambda_", lambda_),
            _choice("removal", removal),
            _choice("stability", stability),
            _choice("reach", reach),
            floor,
        )
    )


def export_head(module: Any, example_inputs: Any, path: PathLike, **kwargs: Any) -> Head:
    """Exports a PyTorch head to the ONNX head contract and loads it back
    with :class:`Head` (see :func:`cadet.export.export_head`; needs torch)."""
    from .export import export_head as _export

    return _export(module, example_inputs, path, **kwargs)


from . import spurgen  # noqa: E402  (a submodule that uses the names above)
