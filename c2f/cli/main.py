"""``python -m c2f``: argument parsing only; every command calls one library function.

A :class:`c2f.errors.C2FError` (bad path, bad file, bad option value) is printed as one line
``c2f: error: ...`` and the exit code is 2, without a traceback. Each subcommand's arguments
are declared by one ``_add_NAME`` function: the data commands in :mod:`c2f.cli.data` (next to
the functions that run them), the models' and benchmarks' commands here, run by the function of
the same name in :mod:`c2f.cli.commands`. That module loads torch and the library, so it is
imported only when such a command runs: parsing, and ``--help``, stay under a second.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from c2f.cli.course import COURSE_COMMANDS
from c2f.cli.data import DATA_COMMANDS
from c2f.cli.options import (
    add_inference_options,
    add_outlier_option,
    add_set_option,
    int_in,
    non_negative_int,
    positive_int,
)
from c2f.data.synthetic import SYNTH_PRESETS
from c2f.deploy import PRECISIONS, RUNTIMES
from c2f.errors import C2FError

# export: the largest pose difference (m or quaternion units) onnxruntime may show against PyTorch
EXPORT_TOLERANCE_M = 1e-3
# export --image-size: from 16, the position branch's stride (sides of 2, 4 and 7 px gave graphs that disagree
# with PyTorch), to 400, the positional tables' 50 cells at stride 8. --opset: 14 is the first with
# scaled_dot_product_attention, 20 the last that torch.onnx's TorchScript exporter (c2f.deploy.export's) writes.
EXPORT_IMAGE_SIZES, EXPORT_OPSETS = (16, 400), (14, 20)


# ---------------------------------------------------------------------- models


def _add_convert_official(commands) -> None:
    convert = commands.add_parser(
        "convert-official",
        help="the authors' checkpoint -> a c2f checkpoint",
        description="Convert an authors' MS-Transformer or c2f state dict into our "
        "checkpoint format. A c2f file needs --labels: its centroids are refitted by the authors' "
        "recipe (raw k-means, random_state 170, n_init 10, their centroid order).",
    )
    convert.add_argument("checkpoint", type=Path, help="the authors' .pth file")
    convert.add_argument("--out", required=True, type=Path, help="our checkpoint to write")
    convert.add_argument(
        "--labels",
        type=Path,
        help="the training labels the authors' k-means was fitted on (their 7scenes_all_scenes.csv, "
        "cambridge_four_scenes.csv); needed for a c2f file, refitted by their recipe",
    )
    convert.add_argument("--kx", type=non_negative_int, help="position clusters (default: the checkpoint's)")
    convert.add_argument("--kq", type=non_negative_int, help="orientation clusters (default: the checkpoint's)")
    add_outlier_option(convert)
    convert.set_defaults(run="convert_official")


def _add_train(commands) -> None:
    train_parser = commands.add_parser(
        "train",
        help="train a model from a preset",
        description="Train c2f-MS-Transformer (or MS-Transformer with Kx=Kq=0) on the 'train' rows of a labels "
        "file. Centroids are fitted on those rows and stored in the checkpoint. Runs under torchrun "
        "for several processes.",
    )
    train_parser.add_argument(
        "--preset", default="tiny", help="tiny, 7scenes, cambridge, all, or a JSON file (default tiny)"
    )
    train_parser.add_argument(
        "--data", required=True, type=Path, help="data root: image paths in the labels are relative to it"
    )
    train_parser.add_argument("--labels", required=True, type=Path, help="labels CSV; its 'train' rows are used")
    train_parser.add_argument(
        "--val", type=Path, help="labels CSV for periodic validation (see --set validate_every=N)"
    )
    train_parser.add_argument("--out", required=True, type=Path, help="run folder: last.pt, metrics.jsonl, config.json")
    add_set_option(train_parser, "override a setting, e.g. --set epochs=5 --set model.d_model=128 (repeatable)")
    train_parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    train_parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_outlier_option(train_parser)
    train_parser.set_defaults(run="train")


def _add_evaluate(commands) -> None:
    evaluate = commands.add_parser(
        "evaluate",
        help="per-scene median errors of a checkpoint",
        description="Evaluate a checkpoint on a labels file. By default the model sees only "
        "the images (it picks the scene and the clusters itself); --protocol "
        "authors measures as the paper's c2f numbers were measured.",
    )
    evaluate.add_argument("--checkpoint", required=True, type=Path, help="a c2f checkpoint (last.pt or converted)")
    evaluate.add_argument("--data", required=True, type=Path, help="data root")
    evaluate.add_argument("--labels", required=True, type=Path, help="labels CSV to evaluate (all rows unless --split)")
    evaluate.add_argument("--split", choices=["train", "val", "test"], help="only rows of this split")
    evaluate.add_argument("--out", type=Path, help="REPORT.json to write (per-image predictions go beside it)")
    evaluate.add_argument("--batch-size", type=positive_int, default=32, help="images per forward pass (default 32)")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    evaluate.add_argument(
        "--protocol",
        choices=("ours", "authors"),
        default="ours",
        help="ours (default): the image alone; authors: as the authors' test code, the true scene's "
        "centroids and the true pose's cluster (how the paper's c2f numbers were measured)",
    )
    add_inference_options(evaluate)
    add_outlier_option(evaluate)
    evaluate.set_defaults(run="evaluate")


def _add_predict(commands) -> None:
    predict = commands.add_parser(
        "predict",
        help="scene and pose of image files",
        description="Print one JSON line per image: image, scene, t [x, y, z], q [w, x, y, z].",
    )
    predict.add_argument("--checkpoint", required=True, type=Path, help="a c2f checkpoint")
    predict.add_argument("images", nargs="+", type=Path, help="image files")
    add_inference_options(predict)
    predict.set_defaults(run="predict")


def _add_export(commands) -> None:
    export = commands.add_parser(
        "export",
        help="export a checkpoint to ONNX (and OpenVINO IR) and check it against PyTorch",
        description="Export the inference model (pose, scene, log-probabilities) to ONNX "
        "with a dynamic batch size and compare onnxruntime with PyTorch (an error beyond "
        f"{EXPORT_TOLERANCE_M:g} m); --openvino also writes the OpenVINO IR (fp32, or int8 with --calibration).",
    )
    export.add_argument("--checkpoint", required=True, type=Path, help="a c2f checkpoint")
    export.add_argument("--onnx", required=True, type=Path, help="ONNX file to write")
    export.add_argument("--openvino", type=Path, metavar="DIR", help="also write the OpenVINO IR (model.xml/.bin) here")
    export.add_argument(
        "--calibration",
        type=Path,
        help="with --openvino: quantise to int8 with NNCF on this labels CSV's train rows (paths relative to "
        "the CSV's folder, or to --data)",
    )
    export.add_argument("--data", type=Path, help="data root of --calibration's image paths")
    export.add_argument(
        "--image-size", type=int_in(*EXPORT_IMAGE_SIZES), help="square input side (default: the checkpoint's crop)"
    )
    export.add_argument("--opset", type=int_in(*EXPORT_OPSETS), default=17, help="ONNX opset (default 17)")
    export.set_defaults(run="export")


# ---------------------------------------------------------------------- demo and benchmarks


def _add_demo(commands) -> None:
    demo = commands.add_parser(
        "demo",
        help="render, train, evaluate and plot on the tiny synthetic scenes",
        description="The whole method in a few CPU minutes: render the tiny synthetic scenes, "
        "train the tiny preset, evaluate on held-out sequences, write figures.",
    )
    demo.add_argument("--out", type=Path, default=Path("runs/demo"), help="run folder (default runs/demo)")
    demo.add_argument("--seed", type=non_negative_int, default=0, help="seed of the data and of training")
    add_set_option(demo, "override a tiny-preset setting")
    demo.set_defaults(run="demo")


def _add_bench(commands) -> None:
    parser = commands.add_parser(
        "bench",
        help="benchmarks: latency vs scenes, training throughput, accuracy study, SfM check of the renderer",
        description="Print (and optionally save) measured numbers; nothing is asserted. "
        "Time with fewer threads than free cores on a shared machine.",
    )
    parser.add_argument(
        "study",
        choices=["latency", "train", "accuracy", "sfm"],
        help="latency: the paper's scalability table; train: images/s at batch 8, fp32 and bf16; "
        "accuracy: the paper's claims tested on the synthetic bench scenes: c2f initialised from MS-Transformer "
        "and from scratch, K = 1, 2, 4, 8, per-scene APRs, image retrieval, both protocols (--repeats 3: "
        "the committed study; --quick: about a minute); sfm: COLMAP poses every scene of --preset from its "
        "pixels, compared to the rendered poses (c2f.study.sfm_check)",
    )
    parser.add_argument(
        "--repeats", type=positive_int, default=1, help="accuracy: seeds 0 … N-1, and their spread (default 1)"
    )
    parser.add_argument("--out", type=Path, help="JSON file for the numbers")
    parser.add_argument(
        "--rows",
        type=Path,
        help="accuracy: save each finished row in this folder and read back rows saved there with the same "
        "settings (a study continues where it stopped, also in another session)",
    )
    parser.add_argument(
        "--only-finished",
        action="store_true",
        help="accuracy: train nothing; evaluate only the runs finished in the cache (with --rows: save their rows)",
    )
    parser.add_argument("--quick", action="store_true", help="a small, fast version (for tests)")
    parser.add_argument(
        "--preset",
        choices=list(SYNTH_PRESETS),
        help="sfm: the synthetic preset (default bench); train: profile this preset's steps on its own data "
        "(loading, forward, backward, optimiser) instead of the random-image table",
    )
    parser.add_argument("--scenes", nargs="+", metavar="SCENE", help="sfm: only these scenes (default: all)")
    parser.add_argument(
        "--against",
        metavar="REV",
        help="train --preset: whole training runs of the preset by this checkout and by git revision REV, taking "
        "turns, each in its own process; images/s and their ratio (c2f.study.side_by_side)",
    )
    parser.add_argument("--rounds", type=positive_int, default=2, help="train --against: turns each (default 2)")
    parser.add_argument(
        "--data",
        type=Path,
        help="train --against: the render both versions train on (default: this checkout's render of the preset)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="train --against: a setting for both versions' runs (e.g. max_steps=200)",
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        help="torch threads (default: torch's choice); sfm: COLMAP's threads (default 1, the repeatable count)",
    )
    parser.add_argument("--device", default="cpu", help="train: cpu (default), cuda or cuda:N")
    parser.add_argument(
        "--runtime", choices=RUNTIMES, help="latency: time only this runtime in the runtimes table (default: all)"
    )
    parser.add_argument(
        "--precision", choices=PRECISIONS, help="latency: time only this precision in the runtimes table (default: all)"
    )
    parser.set_defaults(run="bench")


# ---------------------------------------------------------------------- entry point

SUBCOMMANDS = (
    *DATA_COMMANDS,
    _add_convert_official,
    _add_train,
    _add_evaluate,
    _add_predict,
    _add_demo,
    _add_bench,
    _add_export,
    *COURSE_COMMANDS,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m c2f", description="c2f-MS-Transformer: coarse-to-fine multi-scene absolute pose regression."
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in SUBCOMMANDS:
        add(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = args.run if callable(args.run) else getattr(importlib.import_module("c2f.cli.commands"), "run_" + args.run)
    try:
        run(args)
    except C2FError as error:
        print(f"c2f: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("c2f: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
