"""``python -m c2f`` commands for data: synth, prepare (7-Scenes, Cambridge, COLMAP), reconstruct,
cluster and inspect. Each subcommand's arguments are declared by one ``_add_NAME`` function,
next to the ``_NAME`` function that runs it; :data:`DATA_COMMANDS` lists them for :mod:`c2f.cli.main`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from c2f.cli.options import add_outlier_option, int_in, labels_from_args, non_negative_int, positive_int
from c2f.clustering import fit_centroids, quantisation_error
from c2f.data.cambridge import prepare_cambridge
from c2f.data.colmap import colmap_scene_specs, prepare_colmap_scenes
from c2f.data.labels import describe_outliers, find_pose_outliers, format_scene_summary, read_labels, write_labels
from c2f.data.reconstruct import MATCHERS, extract_frames, parse_camera, reconstruct
from c2f.data.sevenscenes import prepare_7scenes
from c2f.data.synthetic import render_dataset
from c2f.errors import C2FError


def _add_synth(commands) -> None:
    synth = commands.add_parser(
        "synth",
        help="render the synthetic multi-scene data set (7-Scenes layout)",
        description="Render posed images of several synthetic scenes in the 7-Scenes layout, "
        "with train.csv / test.csv labels.",
    )
    synth.add_argument("--preset", default="tiny", help="size preset: tiny, small or bench (default tiny)")
    synth.add_argument("--out", required=True, type=Path, help="output folder")
    synth.add_argument("--seed", type=non_negative_int, default=0, help="random seed; same seed, byte-identical files")
    synth.add_argument("--scenes", type=positive_int, help="number of scenes (default: the preset's)")
    synth.add_argument("--sequences", type=positive_int, help="sequences per scene, >= 2 (default: the preset's)")
    synth.add_argument("--frames", type=positive_int, help="frames per sequence, >= 2 (default: the preset's)")
    synth.add_argument("--width", type=positive_int, help="image width in pixels (8 to 4096)")
    synth.add_argument("--height", type=positive_int, help="image height in pixels (8 to 4096)")
    synth.add_argument(
        "--frame-stride",
        type=positive_int,
        help="keep every N-th pose of a longer walk (default: the preset's, e.g. tiny 4)",
    )
    synth.add_argument("--no-photometric", action="store_true", help="turn off exposure changes, noise and vignetting")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(run=_synth)


def _synth(args) -> None:
    out = render_dataset(
        args.out,
        preset=args.preset,
        seed=args.seed,
        num_scenes=args.scenes,
        sequences=args.sequences,
        frames=args.frames,
        width=args.width,
        height=args.height,
        photometric=False if args.no_photometric else None,
        progress=not args.quiet,
        frame_stride=args.frame_stride,
    )
    print(f"rendered {args.preset} (seed {args.seed}) into {out}; labels: {out / 'train.csv'}, {out / 'test.csv'}")


def _add_prepare(commands) -> None:
    prepare = commands.add_parser(
        "prepare",
        help="raw 7-Scenes or Cambridge Landmarks folder, or a COLMAP model -> labels CSV",
        description="Write the authors' labels CSV (scene,split,seq,img_path,t1..t3,q1..q4) "
        "from a raw data set folder or from COLMAP reconstructions (c2f.data.colmap).",
    )
    prepare.add_argument("dataset", choices=["7scenes", "cambridge", "colmap"], help="layout of ROOT")
    prepare.add_argument(
        "root",
        type=Path,
        nargs="?",
        help="the data set folder (one sub-folder per scene); colmap: the model folder (e.g. sparse/0), "
        "or none with --scene NAME=MODEL_DIR:IMAGES_DIR",
    )
    prepare.add_argument("--out", required=True, type=Path, help="labels CSV to write")
    prepare.add_argument(
        "--scenes", nargs="+", help="7scenes, cambridge: only these scenes (default: every scene folder)"
    )
    _add_prepare_colmap(prepare.add_argument_group("colmap", "prepare colmap only (c2f.data.colmap)"))
    prepare.set_defaults(run=_prepare)


COLMAP_OPTIONS = ("images", "scene", "data_root", "test_every", "split_file", "scale", "scale_from", "reference")


def _add_prepare_colmap(group) -> None:
    group.add_argument(
        "--images", type=Path, help="the folder of the model's images (its image names are relative to it)"
    )
    group.add_argument(
        "--scene",
        action="append",
        default=[],
        metavar="NAME | NAME=MODEL_DIR:IMAGES_DIR",
        help="NAME: the scene of ROOT --images (default: the images folder's name); NAME=MODEL_DIR:IMAGES_DIR "
        "adds a scene (repeatable)",
    )
    group.add_argument(
        "--data-root",
        type=Path,
        help="img_path is relative to this folder (default: the images folder's parent); pass it as --data later",
    )
    group.add_argument(
        "--test-every", type=int_in(2), help="hold out every N-th registered image per scene (name order) for test"
    )
    group.add_argument(
        "--split-file", type=Path, help="text file of images or folders (sequences) to hold out for test, one a line"
    )
    group.add_argument(
        "--scale",
        action="append",
        default=[],
        metavar="[SCENE=]METRES_PER_UNIT",
        help="metres per model unit (default: positions stay in COLMAP's units, up to scale)",
    )
    group.add_argument(
        "--scale-from",
        action="append",
        default=[],
        metavar="[SCENE=]IMAGE_A,IMAGE_B,METRES",
        help="the known distance between the camera centres of two images (model names or img_paths) sets the scale",
    )
    group.add_argument(
        "--reference",
        type=Path,
        help="a labels CSV with some of the same img_paths: align the model to it by similarity (frame and metres)",
    )
    group.add_argument(
        "--pattern",
        default="**/*",
        help="glob, under the images folder, of the files that count as images when listing unregistered ones "
        "(default every .png/.jpg/.jpeg; 7-Scenes layout: '*/*.color.png')",
    )


def _prepare(args) -> None:
    if args.dataset == "colmap":
        labels = _prepare_colmap(args)
    else:
        given = [f"--{name.replace('_', '-')}" for name in COLMAP_OPTIONS if getattr(args, name) not in (None, [])]
        if given:
            raise C2FError(f"prepare {args.dataset}: {', '.join(given)} belong(s) to prepare colmap")
        if args.root is None:
            raise C2FError(f"prepare {args.dataset}: give the data set folder ROOT")
        prepare = prepare_7scenes if args.dataset == "7scenes" else prepare_cambridge
        labels = prepare(args.root, scenes=args.scenes)
    write_labels(labels, args.out)
    counts = {split: labels.split.count(split) for split in sorted(set(labels.split))}
    print(
        f"wrote {len(labels)} rows ({', '.join(f'{n} {s}' for s, n in counts.items())}) "
        f"for {len(labels.scene_names)} scene(s) {', '.join(labels.scene_names)} to {args.out}"
    )


def _prepare_colmap(args):
    if args.scenes:
        raise C2FError("prepare colmap: name scenes with --scene, not --scenes")
    specs = colmap_scene_specs(args.root, args.images, args.scene, args.scale, args.scale_from)
    labels, results = prepare_colmap_scenes(
        specs,
        data_root=args.data_root,
        test_every=args.test_every,
        split_file=args.split_file,
        reference=args.reference,
        pattern=args.pattern,
    )
    for result in results:
        print(result.summary())
    return labels


def _add_frames(commands) -> None:
    parser = commands.add_parser(
        "frames",
        help="every N-th frame of a video as numbered PNGs (a walk of your own scene, for reconstruct)",
        description="Writes frame-000000.png, frame-000001.png, ... into --out (c2f.data.reconstruct.extract_frames).",
    )
    parser.add_argument("video", type=Path, help="the video file (any format OpenCV reads)")
    parser.add_argument("--out", required=True, type=Path, help="an empty folder for the frames (one walk)")
    parser.add_argument("--every", type=positive_int, default=10, help="keep every N-th frame (default 10)")
    parser.add_argument(
        "--max-side", type=int_in(16, 100_000), help="shrink frames to this longer side in pixels (default: keep)"
    )
    parser.set_defaults(run=_frames)


def _frames(args) -> None:
    written = extract_frames(args.video, args.out, every=args.every, max_side=args.max_side)
    print(f"frames: {len(written)} written to {args.out}")


def _add_reconstruct(commands) -> None:
    parser = commands.add_parser(
        "reconstruct",
        help="Structure-from-Motion of your own images with COLMAP (CPU) -> a model for prepare colmap",
        description="SIFT features, matching and COLMAP's incremental mapper on a folder of images; the largest "
        "model is written to --out (binary), with database.db and reconstruct.json (c2f.data.reconstruct).",
    )
    parser.add_argument("images", type=Path, help="folder of the images (sub-folders included)")
    parser.add_argument("--out", required=True, type=Path, help="folder for the model, database.db, reconstruct.json")
    parser.add_argument(
        "--camera",
        help="known intrinsics held fixed: FX,FY,CX,CY in pixels (centre of the top-left pixel at 0,0, as OpenCV) "
        "or a camera.json (default: one SIMPLE_RADIAL camera, refined)",
    )
    parser.add_argument(
        "--matcher",
        choices=MATCHERS,
        default="sequential",
        help="sequential (default: one video or walk, in name order) or exhaustive (every pair: separate walks)",
    )
    parser.add_argument(
        "--pattern", default="**/*", help="glob of the images under the folder (7-Scenes layout: '*/*.color.png')"
    )
    parser.add_argument(
        "--min-inliers",
        nargs=2,
        type=positive_int,
        metavar=("FIRST_PAIR", "EACH_IMAGE"),
        help="inlier matches the mapper needs for its first image pair and for each further image "
        "(default COLMAP's 100 30; images of a few hundred pixels, like the tiny renders: 30 15)",
    )
    parser.add_argument("--threads", type=positive_int, help="CPU threads (default: every core)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="COLMAP's random seed (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no line per stage")
    parser.set_defaults(run=_reconstruct)


def _reconstruct(args) -> None:
    summary = reconstruct(
        args.images,
        args.out,
        camera=parse_camera(args.camera) if args.camera else None,
        matcher=args.matcher,
        pattern=args.pattern,
        progress=not args.quiet,
        seed=args.seed,
        num_threads=args.threads or -1,
        min_inliers=args.min_inliers,
    )
    pattern = f" --pattern '{args.pattern}'" if args.pattern != "**/*" else ""
    print(
        f"{summary['registered']} of {summary['images']} images registered, {summary['points3D']} points, "
        f"{summary['models']} model(s); labels: python -m c2f prepare colmap {args.out} --images {args.images}"
        f"{pattern} --out LABELS.csv"
    )


def _add_cluster(commands) -> None:
    cluster = commands.add_parser(
        "cluster",
        help="per-scene k-means centroids of the training rows",
        description="Fit one k-means per scene on the training positions (Kx clusters) "
        "and hemisphere-aligned orientations (Kq clusters).",
    )
    cluster.add_argument("labels", type=Path, help="labels CSV (only its 'train' rows are used)")
    cluster.add_argument("--kx", type=non_negative_int, required=True, help="position clusters per scene (0: none)")
    cluster.add_argument("--kq", type=non_negative_int, required=True, help="orientation clusters per scene (0: none)")
    cluster.add_argument("--out", required=True, type=Path, help="centroids file, .json or .npz")
    add_outlier_option(cluster)
    cluster.set_defaults(run=_cluster)


def _cluster(args) -> None:
    labels = labels_from_args(args)
    centroids = fit_centroids(labels, args.kx, args.kq)
    centroids.save(args.out)
    print(f"{len(centroids.scene_names)} scene(s), Kx={args.kx}, Kq={args.kq}: centroids written to {args.out}")
    if args.kx and args.kq:
        train_rows = labels.select(split="train")
        position, orientation = quantisation_error(train_rows, centroids)
        scene_ids = train_rows.scene_ids(centroids.scene_names)
        print(f"{'scene':<24}{'rows':>7}{'median m to centroid':>24}{'median deg':>12}")
        for s, name in enumerate(centroids.scene_names):
            rows = scene_ids == s
            print(
                f"{name:<24}{int(rows.sum()):>7}{np.median(position[rows]):>24.3f}{np.median(orientation[rows]):>12.2f}"
            )


def _add_inspect(commands) -> None:
    inspect = commands.add_parser(
        "inspect",
        help="per-scene summary of labels files, and their checks",
        description="Print rows per split, position extent, raw quaternion norms and "
        "w < 0 counts per scene, then the checks of reading (pose outliers "
        "included). A bad file exits with code 2.",
    )
    inspect.add_argument("labels", nargs="+", type=Path, help="labels CSV file(s)")
    inspect.set_defaults(run=_inspect)


def _inspect(args) -> None:
    errors = []
    for path in args.labels:
        try:
            labels = read_labels(path, outliers="keep")
        except C2FError as error:
            print(f"{path}: cannot be read (see the error below)\n")
            errors.append(str(error))
            continue
        print(format_scene_summary(labels))
        outliers = find_pose_outliers(labels)
        if outliers:
            print(f"{len(outliers)} pose outlier(s):")
            for o in outliers:
                print(
                    f"  line {o.line}  {o.scene}  {o.img_path}  {o.distance:.4g} m from the scene's median "
                    f"position (threshold {o.threshold:.1f} m)"
                )
            errors.append(describe_outliers(labels.source, outliers))
        else:
            print("no pose outliers")
        print()
    if len(errors) == 1:
        raise C2FError(errors[0])
    if errors:
        raise C2FError(f"{len(errors)} of {len(args.labels)} labels files are bad: " + " | ".join(errors))


DATA_COMMANDS = (_add_synth, _add_prepare, _add_frames, _add_reconstruct, _add_cluster, _add_inspect)
