"""SpurGen, the controlled benchmark (paper Sec. V-A), from Python: the same
scenes as ``cadet bench`` and ``cadet frames synth`` for the same seed."""

from __future__ import annotations

import json
from typing import Any, Dict, List

from . import _cadet


def scenes(seed: int = 0, count: int = 400, noise: float = 0.0) -> List[Dict[str, Any]]:
    """``count`` scenes of seed ``seed`` at perception-noise level ``noise``.

    Each scene is a dict: ``id``, ``environment`` (sunny / rain / night),
    ``noise``, ``ego`` (``vx_mps``, ``vy_mps``), ``perceived`` (what the
    planner and the audit see: per agent ``x_m``, ``y_m``, ``length_m``,
    ``width_m``, ``yaw_rad``, ``vx_mps``, ``vy_mps``, ``confidence``,
    ``class_weight``) and ``truth`` (per agent its ``category``, ``role`` -
    causal, benign or spurious by construction - ``placement``, true
    ``state``, ``appearance`` and ``gt_irrelevant``).
    """
    from . import _number, _whole

    return json.loads(_cadet.spurgen_scenes_json(_whole("seed", seed, 0), _whole("count", count, 0), _number("noise", noise)))
