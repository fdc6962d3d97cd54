"""``python -m c2f``: argument parsing only; every command calls one library function.

A :class:`c2f.errors.C2FError` (bad path, bad file, bad option value) is printed as one line
``c2f: error: ...`` and the exit code is 2, without a traceback. Heavy imports (torch) happen
inside the commands so that ``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from c2f.errors import C2FError


def _synth(args) -> None:
    from c2f.data.synthetic import render_dataset

    out = render_dataset(args.out, preset=args.preset, seed=args.seed, num_scenes=args.scenes,
                         sequences=args.sequences, frames=args.frames, width=args.width,
                         height=args.height, photometric=False if args.no_photometric else None,
                         progress=not args.quiet)
    print(f"rendered {args.preset} (seed {args.seed}) into {out}; labels: {out / 'train.csv'}, {out / 'test.csv'}")


def _prepare(args) -> None:
    from c2f.data.labels import write_labels

    if args.dataset == "7scenes":
        from c2f.data.sevenscenes import prepare_7scenes as prepare
    else:
        from c2f.data.cambridge import prepare_cambridge as prepare
    labels = prepare(args.root, scenes=args.scenes)
    write_labels(labels, args.out)
    counts = {split: labels.split.count(split) for split in sorted(set(labels.split))}
    print(f"wrote {len(labels)} rows ({', '.join(f'{n} {s}' for s, n in counts.items())}) "
          f"for {len(labels.scene_names)} scene(s) {', '.join(labels.scene_names)} to {args.out}")


def _cluster(args) -> None:
    from c2f.clustering import fit_centroids, quantisation_error
    from c2f.data.labels import read_labels

    labels = read_labels(args.labels)
    centroids = fit_centroids(labels, args.kx, args.kq)
    centroids.save(args.out)
    print(f"{len(centroids.scene_names)} scene(s), Kx={args.kx}, Kq={args.kq}: centroids written to {args.out}")
    if args.kx and args.kq:
        import numpy as np

        train = labels.select(split="train")
        position, orientation = quantisation_error(train, centroids)
        scene_ids = train.scene_ids(centroids.scene_names)
        print(f"{'scene':<24}{'rows':>7}{'median m to centroid':>24}{'median deg':>12}")
        for s, name in enumerate(centroids.scene_names):
            rows = scene_ids == s
            print(f"{name:<24}{int(rows.sum()):>7}{np.median(position[rows]):>24.3f}{np.median(orientation[rows]):>12.2f}")


def _convert_official(args) -> None:
    from c2f.official import convert_official

    centroids = None
    if args.labels:
        from c2f.clustering import fit_centroids
        from c2f.data.labels import read_labels

        centroids = fit_centroids(read_labels(args.labels), args.kx, args.kq)
    out = convert_official(args.checkpoint, args.out, centroids=centroids)
    print(f"wrote {out}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m c2f",
        description="c2f-MS-Transformer: coarse-to-fine multi-scene absolute pose regression.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    synth = commands.add_parser("synth", help="render the synthetic multi-scene data set (7-Scenes layout)",
                                description="Render posed images of several synthetic scenes in the 7-Scenes layout, "
                                            "with train.csv / test.csv labels.")
    synth.add_argument("--preset", default="tiny", help="size preset: tiny, small or bench (default tiny)")
    synth.add_argument("--out", required=True, type=Path, help="output folder")
    synth.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives byte-identical files")
    synth.add_argument("--scenes", type=int, help="number of scenes (default: the preset's)")
    synth.add_argument("--sequences", type=int, help="sequences per scene (default: the preset's)")
    synth.add_argument("--frames", type=int, help="frames per sequence (default: the preset's)")
    synth.add_argument("--width", type=int, help="image width in pixels")
    synth.add_argument("--height", type=int, help="image height in pixels")
    synth.add_argument("--no-photometric", action="store_true", help="turn off exposure changes, noise and vignetting")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(run=_synth)

    prepare = commands.add_parser("prepare", help="raw 7-Scenes or Cambridge Landmarks folder -> labels CSV",
                                  description="Write the authors' labels CSV (scene,split,seq,img_path,t1..t3,q1..q4) "
                                              "from a raw data set folder.")
    prepare.add_argument("dataset", choices=["7scenes", "cambridge"], help="layout of ROOT")
    prepare.add_argument("root", type=Path, help="the data set folder (one sub-folder per scene)")
    prepare.add_argument("--out", required=True, type=Path, help="labels CSV to write")
    prepare.add_argument("--scenes", nargs="+", help="only these scenes (default: every scene folder)")
    prepare.set_defaults(run=_prepare)

    cluster = commands.add_parser("cluster", help="per-scene k-means centroids of the training rows",
                                  description="Fit one k-means per scene on the training positions (Kx clusters) "
                                              "and hemisphere-aligned orientations (Kq clusters).")
    cluster.add_argument("labels", type=Path, help="labels CSV (only its 'train' rows are used)")
    cluster.add_argument("--kx", type=int, required=True, help="position clusters per scene")
    cluster.add_argument("--kq", type=int, required=True, help="orientation clusters per scene")
    cluster.add_argument("--out", required=True, type=Path, help="centroids file, .json or .npz")
    cluster.set_defaults(run=_cluster)

    convert = commands.add_parser("convert-official", help="the authors' checkpoint -> a c2f checkpoint",
                                  description="Convert an authors' MS-Transformer or c2f state dict into our "
                                              "checkpoint format; centroids come from training labels when given.")
    convert.add_argument("checkpoint", type=Path, help="the authors' .pth file")
    convert.add_argument("--out", required=True, type=Path, help="our checkpoint to write")
    convert.add_argument("--labels", type=Path, help="training labels to fit centroids on (never test labels)")
    convert.add_argument("--kx", type=int, default=None, help="position clusters (default: the checkpoint's)")
    convert.add_argument("--kq", type=int, default=None, help="orientation clusters (default: the checkpoint's)")
    convert.set_defaults(run=_convert_official)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except C2FError as error:
        print(f"c2f: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("c2f: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
