"""Training in several processes (gloo on CPU): what DDP must preserve, and what must not hang.

The yardstick is the size of an update: how far one process's run moves the weights from where
they started. Two processes at the same global batch must land 25× closer to the one-process
run than that, and a run that does not average gradients (the test of the test) must not. (Not
closer: training runs channels-last, whose oneDNN convolutions round a batch of 2 differently
from a batch of 4, and eight steps grow that to 1.4 % of the update, measured; contiguous it
was under 1 %. The run without averaging lands 75 % of an update away.)
BatchNorm statistics are frozen in these runs (``*._bn*``): with them training, each process
would normalise by its own share of the batch, a genuine difference between 1 and 2 processes.
"""

import os
import socket
import subprocess
import sys

import pytest
import torch
from conftest import REPO_ROOT, tiny_overrides

import c2f.train as engine
from c2f.checkpoint import read_checkpoint
from c2f.data.labels import read_labels
from c2f.errors import C2FError
from c2f.train import apply_overrides, load_preset, read_metrics, start_run, train

SCRIPT = REPO_ROOT / "tests" / "distributed_run.py"
CLOSER = 25  # how many times closer to one process than an update (module docstring)
STEPS_PER_EPOCH = 4  # 16 training rows of the mini data, global batch 4
SETTINGS = tiny_overrides(
    batch_size=4,
    epochs=2,
    validate_every=2,
    lr=1e-3,
    deterministic=True,
    freeze='["*._bn*"]',
    **{"model.dropout": 0.0, "model.pretrained_backbone": True},
)
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def launch(*args, processes: int = 1, torchrun_args=(), timeout=300) -> subprocess.CompletedProcess:
    """The test script in one plain process, or under torchrun with ``processes`` per node."""
    if processes == 1 and not torchrun_args:
        command = [sys.executable, str(SCRIPT)]
    else:
        command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(processes)]
        command += list(torchrun_args) or ["--master_port", str(free_port())]
        command += [str(SCRIPT)]
    return subprocess.run(
        command + [str(a) for a in args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout, env=ENV
    )


def weights(path) -> dict:
    model = read_checkpoint(path)["model"] if str(path).endswith("last.pt") else torch.load(path, weights_only=True)
    return {k: v.double() for k, v in model.items() if v.is_floating_point()}


def distance(a: dict, b: dict) -> float:
    return sum(float((a[k] - b[k]).norm() ** 2) for k in a) ** 0.5


def logged_losses(run_dir) -> dict:
    return {m["step"]: m["total"] for m in read_metrics(run_dir) if "total" in m}


@pytest.fixture(scope="module")
def one_process(mini_data, tmp_path_factory):
    """The reference: one process, the whole run, its starting weights and its step-4 checkpoint."""
    root = tmp_path_factory.mktemp("one_process")
    result = launch(
        mini_data, root / "run", "--start", root / "start.pt", "--snapshot", STEPS_PER_EPOCH, root / "epoch1.pt",
        "--val", mini_data / "test.csv", "--settings", *SETTINGS,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    final = weights(root / "run" / "last.pt")
    update = distance(final, weights(root / "start.pt"))
    assert update > 0
    (validation,) = [m for m in read_metrics(root / "run") if "validation" in m]
    return {"root": root, "final": final, "update": update, "losses": logged_losses(root / "run"), "val": validation}


@pytest.mark.slow
def test_two_processes_land_twenty_five_times_closer_to_one_process_than_an_update(mini_data, one_process, tmp_path):
    result = launch(mini_data, tmp_path / "two", "--val", mini_data / "test.csv", "--settings", *SETTINGS, processes=2)
    assert result.returncode == 0, result.stderr[-3000:]
    gap = distance(weights(tmp_path / "two" / "last.pt"), one_process["final"])
    assert gap < one_process["update"] / CLOSER, (gap, one_process["update"])
    # the log: written once per step, by rank 0, with the loss of the whole global batch
    losses = logged_losses(tmp_path / "two")
    assert sorted(losses) == list(range(1, 2 * STEPS_PER_EPOCH + 1))
    for step, loss in losses.items():
        assert loss == pytest.approx(one_process["losses"][step], rel=1e-4), step
    assert "2 process(es) on cpu: global batch 4 = 2 × 2 per process" in result.stdout
    # validation: each process scored half of the test rows, rank 0 all of them, once
    (validation,) = [m for m in read_metrics(tmp_path / "two") if "validation" in m]
    test_rows = len(read_labels(mini_data / "test.csv"))
    assert validation["images"] == one_process["val"]["images"] == test_rows and validation["split"] == "test"
    for key, value in one_process["val"]["validation"].items():
        assert validation["validation"][key] == pytest.approx(value, rel=1e-3, abs=1e-4), key


@pytest.mark.slow
def test_the_closeness_test_fails_a_run_without_gradient_averaging(mini_data, one_process, tmp_path):
    result = launch(mini_data, tmp_path / "broken", "--no-averaging", "--settings", *SETTINGS, processes=2)
    assert result.returncode == 0, result.stderr[-3000:]
    gap = distance(weights(tmp_path / "broken" / "last.pt"), one_process["final"])
    assert gap > one_process["update"] / CLOSER, (gap, one_process["update"])  # the test above would fail it


@pytest.mark.slow
def test_resuming_on_two_nodes_continues_a_one_process_run_exactly(mini_data, one_process, tmp_path):
    """Two torchrun launches with one rendezvous (``--nnodes 2``) resume the one-process run's
    step-4 checkpoint. Node 1's ``--out`` does not exist: rank 0 reads the checkpoint and sends it."""
    node0, node1 = tmp_path / "node0", tmp_path / "node1"
    node0.mkdir()
    (node0 / "last.pt").write_bytes((one_process["root"] / "epoch1.pt").read_bytes())
    (node0 / "metrics.jsonl").write_text((one_process["root"] / "run" / "metrics.jsonl").read_text())
    port = str(free_port())
    nodes = []
    for rank, out in enumerate((node0, node1)):
        torchrun = ["--nnodes", "2", "--node_rank", str(rank), "--master_addr", "127.0.0.1", "--master_port", port]
        command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "1", *torchrun, str(SCRIPT)]
        command += [str(mini_data), str(out), "--resume", "--settings", *SETTINGS]
        nodes.append(subprocess.Popen(command, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV))
    outputs = [node.communicate(timeout=300) for node in nodes]
    for node, (_, err) in zip(nodes, outputs, strict=True):
        assert node.returncode == 0, err.decode()[-3000:]
    assert not node1.exists()  # only rank 0 touches the run folder
    gap = distance(weights(node0 / "last.pt"), one_process["final"])
    assert gap < one_process["update"] / CLOSER, (gap, one_process["update"])
    checkpoint = read_checkpoint(node0 / "last.pt")["resume"]
    assert (checkpoint["world_size"], checkpoint["global_batch"], checkpoint["step"]) == (2, 4, 2 * STEPS_PER_EPOCH)
    assert sorted(logged_losses(node0)) == list(range(1, 2 * STEPS_PER_EPOCH + 1))  # no step twice, none lost
    assert "resuming a run of 1 process(es) with 2" in outputs[0][0].decode()


@pytest.mark.slow
def test_an_unreadable_image_on_one_process_stops_every_process(mini_data, tmp_path):
    """Launched without torchrun (whose agent would kill the survivors): without the all-reduced
    failure flag the healthy process would wait in the gradient all-reduce until the timeout."""
    data = tmp_path / "data"
    subprocess.run(["cp", "-r", str(mini_data), str(data)], check=True)
    labels = (data / "train.csv").read_text().splitlines()
    broken = labels[1].split(",")[3]
    (data / broken).write_bytes(b"not an image")
    port = str(free_port())
    processes = []
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    for rank in range(2):
        env = {**ENV, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2", "LOCAL_WORLD_SIZE": "2"}
        env.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=port)
        command = [sys.executable, str(SCRIPT), str(data), str(tmp_path / "run"), "--settings", *SETTINGS]
        processes.append(subprocess.Popen(command, cwd=REPO_ROOT, env=env, **pipes))
    errors = [process.communicate(timeout=120)[1].decode() for process in processes]
    assert all(process.returncode != 0 for process in processes)
    last_lines = [error.strip().splitlines()[-1] for error in errors]
    culprit = [i for i, line in enumerate(last_lines) if "cannot read image" in line and "failed loading" not in line]
    assert len(culprit) == 1, last_lines
    other = last_lines[1 - culprit[0]]
    assert f"process {culprit[0]} of 2 failed loading the images of step" in other and broken in other


def test_a_non_finite_loss_stops_the_run_before_it_reaches_a_checkpoint(mini_data, tmp_path, monkeypatch):
    runs = []
    monkeypatch.setattr(engine, "start_run", lambda *args: runs.append(start_run(*args)) or runs[-1])

    def poison_after_step_2(step, terms):
        if step == 2:  # after the step-2 checkpoint: from step 3 on the loss is NaN
            with torch.no_grad():
                next(p for p in runs[0].module.parameters() if p.requires_grad).fill_(float("nan"))

    config = apply_overrides(load_preset("tiny"), tiny_overrides(epochs=2, checkpoint_every=2, log_every=2))
    with pytest.raises(C2FError, match="diverged between steps 3 and 4: the loss was not finite"):
        train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=None, on_step=poison_after_step_2)
    kept = read_checkpoint(tmp_path / "run" / "last.pt")
    assert kept["resume"]["step"] == 2  # the step-4 checkpoint was never written
    assert all(torch.isfinite(v).all() for v in kept["model"].values() if v.is_floating_point())


def test_a_global_batch_that_does_not_divide_among_the_processes_is_refused(mini_data, tmp_path, monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "3")  # refused before any process group is started
    config = apply_overrides(load_preset("tiny"), tiny_overrides(batch_size=4))
    with pytest.raises(C2FError, match="batch_size 4 is the global batch and does not divide among 3 processes"):
        train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=None)
