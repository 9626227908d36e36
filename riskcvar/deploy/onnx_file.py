"""A training checkpoint -> an ONNX file that onnxruntime runs (``riskcvar-export``).

    riskcvar-export logs/train/runs/<run>/checkpoints/last.ckpt -o model.onnx
    riskcvar-export model.ckpt -o model_400.onnx --grid-size 400 --resolution 0.1

The grid (H, W are fixed in the graph) is the checkpoint's recorded mapping grid unless
``--grid-size`` / ``--resolution`` give another (the network is convolutional, but features
per cell change with the resolution: stay at the training resolution). The mapping, model and
voxel configs go into the file's metadata, so ``riskcvar-costmap --model model.onnx`` maps a
cloud exactly as the checkpoint's data were. The gaussian head's VaR / CVaR need Phi^-1, which
ONNX has no operator for: its file returns (mu, log_var) and ``riskcvar-costmap`` applies
``riskcvar.risk`` outside. After writing, onnxruntime's outputs are compared with eager
PyTorch on random inputs (``--no-check`` skips it). ``--calibration FILE``
(``riskcvar.calibrate``) records an alpha recalibration in the metadata, which
``riskcvar-costmap`` then applies. A checkpoint that carries the training feature density
(``riskcvar.unfamiliar``) gets it in the metadata (and, for a density of bottleneck features, a
``bottleneck`` output in the graph), so ``riskcvar-costmap`` scores unfamiliar scans with the
ONNX file too. The graph and every
metadata entry are under the file's checksum (``riskcvar.models.checksum``): an edited or
copied entry is refused on load.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

from riskcvar.calibrate import Calibration
from riskcvar.deploy.predictor import load_checkpoint, onnx_metadata
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_path
from riskcvar.mapping import MappingConfig
from riskcvar.mapping.features import voxel_shape
from riskcvar.models import GaussianHead
from riskcvar.models.bottleneck import has_bottleneck
from riskcvar.models.checksum import onnx_checksum
from riskcvar.models.metadata import ONNX_CALIBRATION, ONNX_CHECKSUM, ONNX_DENSITY, ModelFileError
from riskcvar.models.onnx import Outputs, example_inputs, export_onnx, onnx_parity
from riskcvar.unfamiliar import BOTTLENECK, INPUTS

log = logging.getLogger("riskcvar.deploy")
#: onnxruntime against eager PyTorch: the largest absolute difference accepted.
PARITY_TOL = 1e-4


def export_checkpoint(
    checkpoint: str | Path,
    out: str | Path,
    *,
    grid_size: int | None = None,
    resolution: float | None = None,
    mapping: MappingConfig | None = None,
    opset: int = 17,
    check: bool = True,
    calibration: Calibration | None = None,
) -> tuple[Path, float | None]:
    """Write ``checkpoint``'s network to ``out`` as ONNX for a grid of ``grid_size`` cells of
    ``resolution`` m (each defaults to the mapping's); returns the path and the parity error
    (None without ``check``). ``mapping`` overrides the recorded one; ``calibration`` (default:
    the checkpoint's own, from its validation split) goes into the metadata."""
    ckpt = load_checkpoint(checkpoint)
    mapping = ckpt.mapping_for(mapping)
    if grid_size is not None or resolution is not None:
        base = mapping.grid
        grid = GridSpec(  # 0 is a bad value, not "the default": GridSpec refuses it
            base.size if grid_size is None else grid_size,
            base.resolution if resolution is None else resolution,
        )
        if abs(grid.resolution - mapping.grid.resolution) > 1e-9:
            log.warning(
                "exporting at %g m cells; the model was trained at %g m",
                grid.resolution,
                mapping.grid.resolution,
            )
        mapping = replace(mapping, grid=grid)
    outputs: Outputs = "maps" if isinstance(ckpt.net.head, GaussianHead) else "var_cvar"
    vox = voxel_shape(mapping.grid, ckpt.voxels)[1:] if ckpt.net.needs_voxels else None
    inputs = example_inputs(ckpt.net, mapping.grid.shape, vox, voxels=ckpt.voxels)
    density = ckpt.density
    scored = density is not None and density.features == BOTTLENECK and has_bottleneck(ckpt.net)
    path = export_onnx(ckpt.net, out, inputs, outputs, opset, bottleneck=scored)
    meta = onnx_metadata(ckpt, mapping, outputs)
    calibration = calibration if calibration is not None else ckpt.calibration
    if calibration is not None:
        meta[ONNX_CALIBRATION] = calibration.to_json()
    if density is not None and (scored or density.features == INPUTS):
        meta[ONNX_DENSITY] = density.to_json()
    write_metadata(path, meta)
    g = mapping.grid
    log.info(
        "wrote %s: %s head, %s outputs, %d x %d grid at %g m",
        path,
        ckpt.model.head,
        outputs,
        g.size,
        g.size,
        g.resolution,
    )
    if not check:
        return path, None
    error = onnx_parity(ckpt.net, path, inputs, outputs, bottleneck=scored)
    log.info(
        "onnxruntime vs eager PyTorch: max |difference| %.2e (tolerance %.0e)", error, PARITY_TOL
    )
    if error > PARITY_TOL:
        raise ModelFileError(
            f"{path}: onnxruntime differs from PyTorch by {error:.2e} > {PARITY_TOL:.0e}"
        )
    return path, error


def write_metadata(path: Path, props: dict[str, str]) -> None:
    """Store ``props`` as the ONNX file's metadata (onnxruntime: ``custom_metadata_map``),
    replacing what it had, with the checksum of its graph and of every entry of ``props``
    (``riskcvar.models.checksum``): the one way riskcvar writes an ONNX file's metadata."""
    import onnx

    model = onnx.load(str(path))
    props = {k: v for k, v in props.items() if k != ONNX_CHECKSUM}
    onnx.helper.set_model_props(model, {**props, ONNX_CHECKSUM: onnx_checksum(model, props)})
    with atomic_path(path) as tmp:
        onnx.save(model, str(tmp))
