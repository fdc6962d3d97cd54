"""Options that several ``python -m c2f`` commands share, and the argparse types that check numbers.

A bad number is an argparse usage error that names the option (``argument --frames: must be at
least 1, got 0``); everything else a user can get wrong is a :class:`c2f.errors.C2FError`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from c2f.data.labels import describe_dropped, read_labels
from c2f.deploy import PRECISIONS, RUNTIMES


def int_in(low: int, high: int | None = None):
    """An argparse type: an integer from ``low`` to ``high`` (None: unbounded); argparse names the option."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
        if value < low or (high is not None and value > high):
            bounds = f"at least {low}" if high is None else f"from {low} to {high}"
            raise argparse.ArgumentTypeError(f"must be {bounds}, got {value}")
        return value

    return parse


positive_int, non_negative_int = int_in(1), int_in(0)


def add_inference_options(parser) -> None:
    """``--runtime``, ``--precision``, ``--calibration``, ``--device``: how
    :meth:`c2f.predictor.Predictor.from_checkpoint` runs the model (:func:`predictor_options`)."""
    parser.add_argument(
        "--runtime",
        choices=("eager", *RUNTIMES),
        default="eager",
        help="eager (default): the model as trained; torch: BatchNorm folded, channels-last (bf16 with "
        "--precision bf16); onnxruntime, openvino: our ONNX export, on the CPU",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="fp32",
        help="fp32 (default), bf16 (torch, openvino: native bf16 CPUs and GPUs) or int8 (openvino, NNCF; "
        "needs --calibration)",
    )
    parser.add_argument(
        "--calibration",
        type=Path,
        help="int8: a labels CSV whose train rows calibrate the quantiser (image paths relative to --data, "
        "or to the CSV's folder for predict)",
    )
    parser.add_argument("--device", default="auto", help="auto (default: cuda if available, else cpu), cpu, cuda[:N]")


def predictor_options(args, data_root=None) -> dict:
    """The keywords of :meth:`c2f.predictor.Predictor.from_checkpoint` from
    :func:`add_inference_options`' options; ``--calibration``'s image paths are relative to
    ``data_root`` (default: the CSV's folder)."""
    calibration = None
    if args.calibration is not None:
        calibration = (data_root or args.calibration.parent, args.calibration)
    return {"runtime": args.runtime, "precision": args.precision, "calibration": calibration, "device": args.device}


def add_outlier_option(parser) -> None:
    parser.add_argument(
        "--drop-outliers",
        action="store_true",
        help="drop rows whose position lies far outside their scene (default: such rows are an error)",
    )


def labels_from_args(args):
    """``args.labels`` read as ``--drop-outliers`` asks, printing the rows it dropped."""
    labels = read_labels(args.labels, outliers="drop" if args.drop_outliers else "error")
    if labels.dropped_outliers:
        print(describe_dropped(labels))
    return labels


def add_set_option(parser, help_text: str) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help=help_text)
