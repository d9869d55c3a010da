"""PyTorch -> the ONNX planning-head contract (DESIGN.md section 3).

``export_head(module, example_inputs, path)`` traces ``module`` with the
example inputs, writes an ONNX file whose axes follow the contract - the
batch B of ``agent_padding_mask`` and of the plan dynamic, the agent count N
of the mask and of every ``agent_*`` input dynamic, every other input at
batch 1, float32 throughout, opset 17 - stores ``cadet.plan_is_delta`` in
its metadata, then loads it with :class:`cadet.Head`, which checks it and
names every violation (:class:`cadet.ContractError`). With ``check=True``
(the default) it also compares the exported plans with torch's on the
example inputs, with and without a removed agent.

torch (and onnx, for the metadata) are needed here only: importing
``cadet`` never imports them.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Mapping, Optional

import numpy as np

MASK = "agent_padding_mask"


def _dynamic_axes(names, output_names) -> Dict[str, Dict[int, str]]:
    axes: Dict[str, Dict[int, str]] = {}
    for name in names:
        if name == MASK:
            axes[name] = {0: "B", 1: "N"}
        elif name.startswith("agent_"):
            axes[name] = {1: "N"}
    for name in output_names:
        axes[name] = {0: "B"}
    return axes


def export_head(
    module: Any,
    example_inputs: Mapping[str, Any],
    path: "os.PathLike[str] | str",
    *,
    output_names: Optional[list] = None,
    plan_is_delta: bool = False,
    opset: int = 17,
    check: bool = True,
    atol: float = 1e-4,
    device: str = "cpu",
    ort_lib: Optional[str] = None,
):
    """Exports ``module`` (called as ``module(**example_inputs)``) to the head
    contract at ``path`` and returns the loaded :class:`cadet.Head`.

    ``example_inputs`` maps input names to batch-1 tensors, including
    ``agent_padding_mask`` (bool ``[1, N]``). The module returns the plan
    ``[B, T, 2]`` (or a tuple ``plan_modes, plan_scores``; name them with
    ``output_names``). Raises :class:`ValueError` for examples that cannot
    fit the contract, :class:`cadet.ContractError` when the exported model
    does not, and :class:`AssertionError` when ONNX Runtime's plans differ
    from torch's by more than ``atol`` metres.
    """
    if opset < 17:
        raise ValueError(f"opset {opset}: the head contract needs ONNX opset 17 or later, and the engine refuses older heads")
    try:
        import torch
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("cadet.export_head needs PyTorch: pip install torch onnx") from e
    import cadet

    names = list(example_inputs)
    if MASK not in names:
        raise ValueError(f"example_inputs has no `{MASK}` (bool [1, N], true = agent removed): the engine removes agents through it")
    mask = example_inputs[MASK]
    if mask.dtype != torch.bool or mask.dim() != 2 or mask.shape[0] != 1:
        raise ValueError(f"`{MASK}` must be a bool tensor [1, N], not {mask.dtype} {list(mask.shape)}")
    n = mask.shape[1]
    if n < 2:
        raise ValueError("export with at least two agents, so N is traced as a dimension, not a constant")
    for name, value in example_inputs.items():
        if name == MASK:
            continue
        if value.dtype not in (torch.float32, torch.int64, torch.uint8, torch.bool):
            raise ValueError(f"input `{name}` is {value.dtype}; the contract's inputs are float32, int64, uint8 or bool")
        if value.dim() == 0 or value.shape[0] != 1:
            raise ValueError(f"input `{name}` must be fed at batch 1: shape [1, ...], not {list(value.shape)}")
        if name.startswith("agent_") and (value.dim() < 2 or value.shape[1] != n):
            raise ValueError(f"per-agent input `{name}` must be [1, N, ...] with N = {n}, not {list(value.shape)}")
    output_names = output_names or ["plan"]
    module = module.eval()
    path = os.fspath(path)
    ordered = tuple(example_inputs[k] for k in names)

    class ByName(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, *args):
            return self.inner(**dict(zip(names, args)))

    # Exported and checked beside `path`, then renamed onto it: a head that
    # fails the contract or the comparison never replaces the file there.
    folder, file_name = os.path.split(path)
    staged = os.path.join(folder, f".{file_name}.tmp")
    try:
        with torch.no_grad():
            torch.onnx.export(
                ByName(module),
                ordered,
                staged,
                input_names=names,
                output_names=output_names,
                dynamic_axes=_dynamic_axes(names, output_names),
                opset_version=opset,
                dynamo=False,
            )
        import onnx

        model = onnx.load(staged)
        del model.metadata_props[:]
        entry = model.metadata_props.add()
        entry.key, entry.value = "cadet.plan_is_delta", "true" if plan_is_delta else "false"
        onnx.save(model, staged)

        try:
            cadet.Head(staged, device=device, ort_lib=ort_lib)
        except cadet.ContractError as e:
            # Named as the head the caller asked for, not the temporary.
            raise cadet.ContractError(str(e).replace(staged, f"{path} (as exported; not written)")) from None
        if check:
            _check_against_torch(module, example_inputs, staged, names, output_names, atol, ort_lib)
        os.replace(staged, path)
    finally:
        if os.path.exists(staged):
            os.remove(staged)
    return cadet.Head(path, device=device, ort_lib=ort_lib)


def _check_against_torch(module, example_inputs, path, names, output_names, atol, ort_lib):
    """ONNX Runtime's plans on a batch of masks (none removed, each agent
    removed) against torch's, row by row."""
    import onnxruntime as ort
    import torch

    n = example_inputs[MASK].shape[1]
    masks = torch.zeros((n + 1, n), dtype=torch.bool)
    for i in range(n):
        masks[i + 1, i] = True
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    feeds = {k: (masks if k == MASK else v).numpy() for k, v in example_inputs.items()}
    got = session.run(output_names, feeds)[0]
    with torch.no_grad():
        for row in range(n + 1):
            inputs = dict(example_inputs)
            inputs[MASK] = masks[row : row + 1]
            want = module(**inputs)
            want = (want[0] if isinstance(want, (tuple, list)) else want).numpy()
            err = float(np.max(np.abs(got[row : row + 1] - want)))
            # Raised, not asserted: `python -O` strips asserts, and this check is the function's promise.
            if not err <= atol:
                what = "no agent removed" if row == 0 else f"agent {row - 1} removed"
                raise AssertionError(f"row {row} ({what}): ONNX Runtime differs from torch by {err:.2e} m > {atol}")
