"""Reading and hand-editing an ONNX file's metadata, as an editor would (tests share these)."""

from __future__ import annotations


def onnx_props(path) -> dict[str, str]:
    """An ONNX file's metadata, as it is stored."""
    import onnx

    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def with_onnx_props(src, props: dict[str, str], dst):
    """A copy of the ONNX file ``src`` at ``dst`` whose metadata is ``props`` (set by hand, as
    an editor would: no checksum recomputed)."""
    import onnx

    model = onnx.load(str(src))
    onnx.helper.set_model_props(model, props)
    onnx.save(model, str(dst))
    return dst
