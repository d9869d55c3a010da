"""Type stubs of `cadet._cadet`, the Rust extension behind `cadet` (use the
`cadet` package's names; these are its building blocks)."""

from os import PathLike
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

_Path = Union[str, PathLike[str]]

class CadetError(Exception):
    """The base of CADET's own errors: FrameError and ContractError."""

class FrameError(CadetError):
    """A frame file is malformed or does not fit the frame contract; the message names the file and every problem."""

class ContractError(CadetError):
    """A head does not fit the ONNX head contract, or a frame does not fit the head; every violation is named."""

class PyFrame:
    path: Optional[str]
    frame_id: str
    environment: str
    class_names: List[str]
    timestep_s: float
    n_agents: int
    metadata: Dict[str, str]
    tensors: Dict[str, np.ndarray]
    def tensor(self, name: str) -> Optional[np.ndarray]: ...

class PyHead:
    path: str
    def __init__(self, path: _Path, device: str = "cpu", intra_threads: int = 1, ort_lib: Optional[_Path] = None) -> None: ...
    def contract_json(self) -> str: ...
    def plan(self, frame: PyFrame, removed: Optional[Sequence[int]] = None) -> np.ndarray: ...

class PyAuditRun:
    def records_json(self) -> str: ...
    def summary_json(self) -> str: ...
    def rejected(self) -> List[Tuple[str, str]]: ...
    def write(self, out_dir: _Path) -> None: ...

class PyAuditor:
    def __init__(
        self, head: PyHead, params_json: str, sigma_by_class: Dict[str, float], calibration: Optional[List[_Path]] = None
    ) -> None: ...
    def audit_json(self, frame: PyFrame) -> str: ...
    def tcm_plan(self, frame: PyFrame) -> np.ndarray: ...
    def calibration_json(self) -> str: ...

def read_frame(path: _Path) -> PyFrame: ...
def make_frame_tensors(tensors: Dict[str, np.ndarray], metadata: Dict[str, str]) -> PyFrame: ...
def write_frame_tensors(path: _Path, tensors: Dict[str, np.ndarray], metadata: Dict[str, str]) -> PyFrame: ...
def audit(head: PyHead, frames: List[_Path], params_json: str, workers: Optional[int] = None, progress: bool = False) -> PyAuditRun: ...
def spurgen_scenes_json(seed: int, count: int, noise: float) -> str: ...
def bench_json(
    seeds: int,
    seed_base: int,
    scenes: int,
    theta: float,
    rho_lo: float,
    rho_hi: float,
    lambda_: float,
    removal: str,
    stability: str,
    reach: str,
    min_influence_m: Optional[float],
) -> str: ...
def prior_reach(ego_forward_mps: float, reach: str) -> Tuple[float, float]: ...
