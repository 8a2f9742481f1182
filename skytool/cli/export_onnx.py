"""``skytool export-onnx``: a fitted model.npz to one self-verified ONNX file."""

from __future__ import annotations

import click

from skytool.cli.options import FINITE, check_suffix, emit_json, refuse_overwrite
from skytool.neural.export import export_onnx as run_export
from skytool.neural.model import load_model


@click.command("export-onnx")
@click.argument("model", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output .onnx file.")
@click.option(
    "--tolerance",
    type=FINITE,
    default=1e-4,
    show_default=True,
    help="Largest relative difference onnxruntime (float32) vs the float64 model that is accepted.",
)
def export_onnx(model: str, output: str, tolerance: float) -> None:
    """Export MODEL (model.npz) to ONNX (opset 18, dynamic batch, no external data).

    The skytool header goes into the ONNX metadata_props. The export is verified with onnxruntime
    against the torch model on random and edge inputs before it is written.
    """
    check_suffix(output, ".onnx", "output")
    refuse_overwrite({"output": output}, {"MODEL": model})
    report = run_export(load_model(model), output, tolerance)
    report["output"] = output
    emit_json(report, None)
