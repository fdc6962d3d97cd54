"""One training process for tests/test_distributed.py, started by python or by torchrun.

    python distributed_run.py DATA OUT [--resume] [--start FILE] [--snapshot STEP FILE] [--no-averaging] [--val LABELS]
        --settings FIELD=VALUE ...

The backbone's drop-connect (stochastic depth) is switched off, as the tests switch dropout off:
each process draws its own masks, so with them on two processes could not match one.
``--start FILE``: save the model's starting weights first (one process only). ``--snapshot STEP
FILE``: copy ``last.pt`` after that step's checkpoint. ``--no-averaging``: replace DDP by a
wrapper that averages nothing, so each process trains on its own share (the broken run that
the test of the test must catch).
"""

import argparse
import os
import shutil
import sys
from pathlib import Path

import torch

import c2f.backbone
from c2f.train import apply_overrides, load_preset, start_run, train


class NoAveraging(torch.nn.Module):
    """Stands in for DistributedDataParallel and leaves every process's gradients its own."""

    def __init__(self, module, device_ids=None):
        super().__init__()
        self.module = module

    def forward(self, *args, **kwargs):
        return self.module(*args, **kwargs)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("data", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--start", type=Path)
    parser.add_argument("--snapshot", nargs=2)
    parser.add_argument("--no-averaging", action="store_true")
    parser.add_argument("--val", type=Path)
    parser.add_argument("--settings", nargs="*", default=[])
    args = parser.parse_args()
    torch.set_num_threads(1)
    c2f.backbone.drop_connect = lambda x, rate, training: x
    config = apply_overrides(load_preset("tiny"), args.settings)
    labels = args.data / "train.csv"
    if args.start is not None:
        run = start_run(config, args.data, labels, args.out.parent / (args.out.name + "-start"), False, None)
        torch.save(run.module.model.state_dict(), args.start)
    if args.no_averaging:
        torch.nn.parallel.DistributedDataParallel = NoAveraging  # c2f.engine.run wraps the module in it

    def on_step(step, terms):
        if args.snapshot and step == int(args.snapshot[0]) and int(os.environ.get("RANK", 0)) == 0:
            shutil.copy(args.out / "last.pt", args.snapshot[1])

    train(config, args.data, labels, args.out, args.val, resume=args.resume, on_step=on_step, log=print)


if __name__ == "__main__":
    sys.exit(main())
