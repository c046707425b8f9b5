"""``flexid-export``: a trained run as a graph other tools run.

    flexid-export RUN [--format onnx] [--checkpoint best|last] [--dtype float32|float64] [--out DIR]

Writes ``<run>/export/``: ``model.onnx`` (a window model) or ``init.onnx`` and ``step.onnx`` (a
model with a state: LSTM, SUBNET, a start encoder), and ``model.json`` (flexid.export.onnx). Bad
input prints one line and exits 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexid.cli import exit_on_flexid_error

PROG = "flexid-export"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Export a trained run (ONNX, physical units).")
    parser.add_argument("run", help="a flexid-train run folder, or a checkpoint file")
    parser.add_argument("--format", choices=["onnx"], default="onnx")
    parser.add_argument("--checkpoint", choices=["best", "last"], default="best",
                        help="in a run folder: the best epoch's checkpoint (default) or the last")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32",
                        help="the graphs' arithmetic (default float32, as trained; float64 follows flexid's own "
                             "free-run beyond float32 rounding)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: <run>/export)")
    return parser


@exit_on_flexid_error(PROG)
def main(argv: list[str] | None = None) -> int:
    from flexid.data.channels import ChannelSet
    from flexid.evaluation.evaluate import resolve_checkpoint
    from flexid.export.onnx import export_onnx
    from flexid.training.run import load_checkpoint

    args = build_parser().parse_args(argv)
    checkpoint, run_dir = resolve_checkpoint(args.run, args.checkpoint)
    module = load_checkpoint(checkpoint)
    channels = ChannelSet.from_config(module.hparams["run_info"]["config"]["channels"])
    paths = export_onnx(module, channels, checkpoint, Path(args.out) if args.out else run_dir / "export", args.dtype)
    graphs = ", ".join(str(path) for name, path in paths.items() if name.endswith(".onnx"))
    kind = "window" if "model.onnx" in paths else "initialiser and step"
    print(f"{checkpoint} -> {graphs} ({kind} graphs: {len(channels.inputs)} input channels -> "
          f"{len(channels.outputs)} outputs, physical units) and {paths['model.json']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
