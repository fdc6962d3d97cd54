"""What the model and benchmark commands of ``python -m c2f`` run, one function a command, named
as the command (:mod:`c2f.cli.main` declares their arguments and imports this module only when one
of them runs, since it loads torch)."""

from __future__ import annotations

import json

import torch

from c2f.checkpoint import load_file
from c2f.cli import demo
from c2f.cli.main import EXPORT_TOLERANCE_M
from c2f.cli.options import labels_from_args, predictor_options
from c2f.config import apply_overrides, load_preset
from c2f.deploy import PRECISIONS, RUNTIMES
from c2f.deploy.export import check_onnx, export_onnx
from c2f.deploy.runtime import export_openvino
from c2f.errors import C2FError
from c2f.evaluate import evaluate_predictor, format_report
from c2f.files import write_json
from c2f.official import convert_official, official_state_dict
from c2f.predictor import Predictor
from c2f.study import bench
from c2f.study.accuracy import run_accuracy
from c2f.study.accuracy_report import format_accuracy
from c2f.study.runtimes import QUICK_RUNTIMES, format_runtimes, reference_set, runtime_study
from c2f.study.sfm_check import DETERMINISTIC_THREADS, format_sfm_check, sfm_check
from c2f.study.side_by_side import compare_training_speed, format_side_by_side
from c2f.study.train_profile import format_profile, profile_training
from c2f.train import train


def run_convert_official(args) -> None:
    weights = load_file(args.checkpoint, "checkpoint")  # read once, for the check and the conversion
    config = official_state_dict(weights, source=args.checkpoint)[0]
    labels = None
    if args.labels:
        kx = config.position_clusters if args.kx is None else args.kx
        kq = config.orientation_clusters if args.kq is None else args.kq
        if (kx, kq) != (config.position_clusters, config.orientation_clusters):
            raise C2FError(
                f"{args.checkpoint}: the checkpoint has Kx={config.position_clusters}, "
                f"Kq={config.orientation_clusters}; --kx {kx} --kq {kq} do not fit it"
            )
        labels = labels_from_args(args)
        if set(labels.split) - {"train"}:
            print(f"note: only the 'train' rows of {args.labels} are used for the centroids")
    elif args.kx is not None or args.kq is not None:
        raise C2FError("--kx / --kq need --labels (the training labels the centroids are fitted on)")
    out = convert_official(weights, args.out, labels=labels, source=args.checkpoint)
    clusters = config.position_clusters or config.orientation_clusters
    note = " (centroids: the authors' k-means recipe on the training rows)" if clusters else " (MS-Transformer)"
    print(f"wrote {out}{note}")


def run_train(args) -> None:
    config = apply_overrides(load_preset(args.preset), args.set)
    if args.no_progress:
        config.progress = False
    if args.drop_outliers:
        config.drop_outliers = True
    checkpoint = train(config, args.data, args.labels, args.out, val_labels_path=args.val, resume=args.resume)
    print(f"checkpoint: {checkpoint}; metrics: {args.out / 'metrics.jsonl'}")


def run_evaluate(args) -> None:
    labels = labels_from_args(args) if args.drop_outliers else args.labels  # evaluate_predictor reads a path itself
    predictor = Predictor.from_checkpoint(args.checkpoint, **predictor_options(args, args.data))
    report = evaluate_predictor(
        predictor,
        args.data,
        labels,
        args.out,
        batch_size=args.batch_size,
        split=args.split,
        progress=not args.no_progress,
        protocol=args.protocol,
    )
    print(format_report(report))
    if args.out:
        print(f"report: {args.out}; per-image predictions: {args.out.with_suffix('.predictions.csv')}")


def run_predict(args) -> None:
    predictor = Predictor.from_checkpoint(args.checkpoint, **predictor_options(args))
    for result in predictor.predict_files(args.images):
        print(json.dumps(result))


def run_export(args) -> None:
    predictor = Predictor.from_checkpoint(args.checkpoint, device="cpu")  # onnxruntime checks it on the CPU
    size = args.image_size or predictor.transform.crop
    path = export_onnx(predictor.model, args.onnx, image_size=size, opset=args.opset)
    difference = check_onnx(predictor.model, path, torch.randn(2, 3, size, size))
    if not difference <= EXPORT_TOLERANCE_M:
        raise C2FError(
            f"{path}: onnxruntime's pose differs from PyTorch's by {difference:.2e} (tolerance "
            f"{EXPORT_TOLERANCE_M:g}): the exported graph does not compute the model"
        )
    print(f"wrote {path}; onnxruntime vs PyTorch on random images: max pose difference {difference:.2e}")
    if args.calibration is not None and args.openvino is None:
        raise C2FError("--calibration quantises the OpenVINO IR: give --openvino DIR too")
    if args.openvino is not None:
        calibration = None
        if args.calibration is not None:
            calibration = predictor.calibration_images(args.data or args.calibration.parent, args.calibration)
        xml = export_openvino(path, args.openvino, calibration)
        print(f"wrote {xml} ({'int8, NNCF' if calibration is not None else 'fp32'})")


def run_demo(args) -> None:
    demo.run_demo(args.out, overrides=args.set, seed=args.seed)


def run_bench(args) -> None:
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.study == "latency":
        study = bench.run_latency(quick=args.quick, threads=args.threads, log=None)
        print(bench.format_latency(study))
        study["runtimes"] = runtime_study(
            reference_set(log=print),
            runtimes=[args.runtime] if args.runtime else RUNTIMES,
            precisions=[args.precision] if args.precision else PRECISIONS,
            threads=args.threads,
            log=None,
            **(QUICK_RUNTIMES if args.quick else {}),
        )
        print(format_runtimes(study["runtimes"]))
        if args.out:
            write_json(args.out, study, indent=2)
    elif args.study == "accuracy":
        study = run_accuracy(
            out=args.out,
            quick=args.quick,
            repeats=args.repeats,
            log=print,
            rows_dir=args.rows,
            train=not args.only_finished,
        )
        if study.get("partial"):
            print(
                f"partial study, not saved to --out: {len(study['missing'])} run(s) missing: "
                + "; ".join(study["missing"])
            )
            return
        print(format_accuracy(study))
    elif args.study == "sfm":
        study = sfm_check(
            args.preset or "bench", scenes=args.scenes, num_threads=args.threads or DETERMINISTIC_THREADS, log=print
        )
        print(format_sfm_check(study))
        if args.out:
            write_json(args.out, study, indent=2)
    elif args.preset and args.against:
        study = compare_training_speed(
            args.preset, args.against, rounds=args.rounds, overrides=args.set, data=args.data
        )
        print(format_side_by_side(study))
        if args.out:
            write_json(args.out, study, indent=2)
    elif args.preset:
        study = profile_training(args.preset, steps=3 if args.quick else 20, warmup=1 if args.quick else 3)
        print(format_profile(study))
        if args.out:
            write_json(args.out, study, indent=2)
    else:
        study = bench.run_train(out=args.out, quick=args.quick, log=None, device=args.device)
        print(bench.format_train(study))
    if args.out:
        print(f"written to {args.out}")
