"""Export a ``CostmapNet`` to ONNX (and TorchScript) for deployment without the training code.

The exported graph takes what the mapping pipeline writes -- ``features`` (B, 10, H, W) raw,
``mask`` (B, 1, H, W), ``alpha`` (B, 1, H, W) and, for LinkNet, ``voxels`` -- and returns
``var`` and ``cvar`` (B, 1, H, W) (``outputs="var_cvar"``), or the head's named maps
(``outputs="maps"``), and with ``bottleneck=True`` also ``bottleneck`` (B, 2C), the features
of the unfamiliar-terrain score (``riskcvar.models.bottleneck``). The input normalisation is
inside the model, so nothing else is needed.

* ONNX uses torch's TorchScript-based exporter (``dynamo=False``): the dynamo exporter, the
  default in torch >= 2.9, needs ``onnxscript``, which this project does not install. The
  batch axis is dynamic; H, W (and the voxel grid) are fixed at export -- export at the
  deployment grid (the U-Net's padding to a multiple of 2^depth is baked in).
* The ``gaussian`` head's VaR / CVaR need the inverse normal CDF, which ONNX lacks: export it
  with ``outputs="maps"`` and apply ``riskcvar.risk.gaussian_var`` / ``gaussian_cvar`` to
  ``mu`` and ``sigma = exp(log_var / 2)`` outside.
* TorchScript is a trace of the same wrapper (``torch.jit.trace``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from riskcvar.channels import VoxelSpec, n_inputs
from riskcvar.io.files import atomic_path
from riskcvar.models.bottleneck import bottleneck_stats, capture_bottleneck
from riskcvar.models.costmap_net import CostmapNet
from riskcvar.models.heads import GaussianHead

Outputs = Literal["var_cvar", "maps"]
INPUT_NAMES = ("features", "mask", "alpha", "voxels")


class RiskMapExport(nn.Module):
    """``(features, mask, alpha[, voxels]) -> (var, cvar)`` or the head's maps in key order
    (then the bottleneck's vector, with ``bottleneck``)."""

    def __init__(
        self, model: CostmapNet, outputs: Outputs = "var_cvar", bottleneck: bool = False
    ) -> None:
        super().__init__()
        if outputs not in ("var_cvar", "maps"):
            raise ValueError(f"outputs must be 'var_cvar' or 'maps', got {outputs!r}")
        self.model, self.outputs, self.bottleneck = model, outputs, bottleneck

    @property
    def output_names(self) -> tuple[str, ...]:
        names = ("var", "cvar") if self.outputs == "var_cvar" else self.model.head.keys
        return (*names, "bottleneck") if self.bottleneck else tuple(names)

    def forward(
        self, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None = None
    ) -> tuple[Tensor, ...]:
        if not self.bottleneck:
            return self._maps(features, mask, alpha, voxels)
        with capture_bottleneck(self.model) as seen:
            maps = self._maps(features, mask, alpha, voxels)
        return (*maps, bottleneck_stats(*seen[-1]))

    def _maps(
        self, features: Tensor, mask: Tensor, alpha: Tensor, voxels: Tensor | None
    ) -> tuple[Tensor, ...]:
        if self.outputs == "var_cvar":
            return self.model.var_cvar(features, mask, alpha, voxels)
        out = self.model(features, mask, alpha, voxels)
        return tuple(out[k] for k in self.model.head.keys)


def example_inputs(
    model: CostmapNet,
    shape: tuple[int, int],
    voxel_shape: tuple[int, int] | None = None,
    batch: int = 1,
    voxels: VoxelSpec | None = None,
    seed: int = 0,
) -> tuple[Tensor, ...]:
    """Random inputs of the right shapes: (features, mask, alpha[, voxels]). ``voxel_shape``
    defaults to the costmap grid at 0.5 m when the voxel spec's size divides it (pass it)."""
    g = torch.Generator().manual_seed(seed)
    h, w = shape
    channels = n_inputs(model.handcrafted_inputs, model.handcrafted_components)
    features = torch.rand(batch, channels, h, w, generator=g) * 3.0
    mask = (torch.rand(batch, 1, h, w, generator=g) > 0.3).float()
    features = features * mask
    alpha = torch.rand(batch, 1, h, w, generator=g)
    if not model.needs_voxels:
        return features, mask, alpha
    if voxel_shape is None:
        raise ValueError("a voxel model needs voxel_shape (the voxel grid's (Hv, Wv))")
    spec = voxels or getattr(model.backbone, "voxel_spec", VoxelSpec())
    vox = torch.rand(batch, spec.n_channels, *voxel_shape, generator=g) * 4.0
    return features, mask, alpha, vox


@contextmanager
def _eval_mode(model: nn.Module) -> Iterator[None]:
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def _check_onnx_exportable(model: CostmapNet, outputs: Outputs) -> None:
    if outputs == "var_cvar" and isinstance(model.head, GaussianHead):
        raise ValueError(
            "the gaussian head's VaR/CVaR need the inverse normal CDF, which ONNX has no "
            "operator for: export with outputs='maps' and apply riskcvar.risk.gaussian_var/"
            "gaussian_cvar to mu and exp(log_var / 2)"
        )


def export_onnx(
    model: CostmapNet,
    path: str | Path,
    inputs: Sequence[Tensor],
    outputs: Outputs = "var_cvar",
    opset: int = 17,
    bottleneck: bool = False,
) -> Path:
    """Write ``model`` (in eval mode) to ``path`` as ONNX; ``inputs`` fix H, W (batch stays
    dynamic); ``bottleneck`` adds that output. Returns the path."""
    _check_onnx_exportable(model, outputs)
    path = Path(path)
    wrapper = RiskMapExport(model, outputs, bottleneck)
    names = list(INPUT_NAMES[: len(inputs)])
    dynamic = {n: {0: "batch"} for n in [*names, *wrapper.output_names]}
    with _eval_mode(model), torch.no_grad(), warnings.catch_warnings(), atomic_path(path) as tmp:
        # shape checks in forward are Python conditions on fixed shapes: expected in a trace
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        # strided mask slices (stride-2 window sums) depend on the inputs: nothing to fold
        warnings.filterwarnings("ignore", "Constant folding - Only steps=1", UserWarning)
        torch.onnx.export(
            wrapper,
            tuple(inputs),
            str(tmp),
            dynamo=False,
            input_names=names,
            output_names=list(wrapper.output_names),
            dynamic_axes=dynamic,
            opset_version=opset,
            do_constant_folding=True,
        )
    return path


def onnx_session(path: str | Path, threads: int | None = None):  # -> ort.InferenceSession
    """An onnxruntime CPU session for ``path`` (``threads`` intra-op threads; None = default).

    Idle worker threads sleep instead of spinning (onnxruntime's default is to spin): in a
    pipeline that maps, computes costs and runs the network on the same cores, spinning
    threads steal the CPU from the stages in between.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = threads
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def finite_holes(features: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``features`` with NaN set to 0 and infinities in the holes (``mask <= 0.5``) set to 0,
    as the eager model reads them; the array itself when all is finite (one check, ~0.3 ms
    at 400 x 400). Exported graphs leave this to their caller (see ``zero_holes``)."""
    bad = ~np.isfinite(features)
    if not bad.any():
        return features
    hole = np.broadcast_to(np.asarray(mask) <= 0.5, features.shape)
    return np.where(np.isnan(features) | (bad & hole), np.float32(0), features).astype(
        features.dtype
    )


def run_onnx(session, inputs: Sequence[Tensor | np.ndarray]) -> list[np.ndarray]:
    """Run an onnxruntime session on inputs in ``INPUT_NAMES`` order (unused ones dropped);
    NaN in the features and infinities in their holes become 0 first, as in eager."""
    arrays = {
        n: (x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x))
        for n, x in zip(INPUT_NAMES, inputs, strict=False)
    }
    if "features" in arrays and "mask" in arrays:
        arrays["features"] = finite_holes(arrays["features"], arrays["mask"])
    wanted = {i.name for i in session.get_inputs()}
    return session.run(None, {n: a for n, a in arrays.items() if n in wanted})


def onnx_parity(
    model: CostmapNet,
    path: str | Path,
    inputs: Sequence[Tensor],
    outputs: Outputs = "var_cvar",
    bottleneck: bool = False,
) -> float:
    """Largest absolute difference between onnxruntime's and eager outputs on ``inputs``
    (relative to the value's size for the bottleneck's unnormalised features)."""
    wrapper = RiskMapExport(model, outputs, bottleneck)
    with _eval_mode(model), torch.no_grad():
        eager = [t.numpy() for t in wrapper(*inputs)]
    got = run_onnx(onnx_session(path), inputs)
    scale = [1.0] * len(got)
    if bottleneck:
        scale[-1] = max(1.0, float(np.abs(eager[-1]).max()))
    return max(float(np.abs(a - b).max()) / s for a, b, s in zip(got, eager, scale, strict=True))


def export_torchscript(
    model: CostmapNet,
    path: str | Path,
    inputs: Sequence[Tensor],
    outputs: Outputs = "var_cvar",
) -> Path:
    """Trace the export wrapper (eval mode) and save it; load with ``torch.jit.load``."""
    path = Path(path)
    with _eval_mode(model), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(RiskMapExport(model, outputs), tuple(inputs), check_trace=False)
        with atomic_path(path) as tmp:
            traced.save(str(tmp))
    return path
