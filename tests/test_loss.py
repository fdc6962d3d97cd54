"""C2FLoss against a hand computation in numpy."""

import numpy as np
import pytest
import torch

from c2f.loss import C2FLoss


def log_softmax(logits):
    shifted = logits - logits.max(axis=1, keepdims=True)
    return shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True))


def fake_outputs(batch=4, scenes=3, kx=2, kq=4, seed=0):
    """Model-shaped outputs (numpy) and ground truth; quaternions deliberately not unit length."""
    rng = np.random.default_rng(seed)
    outputs = {
        "pose": rng.normal(size=(batch, 7)),
        "scene_log_probs": log_softmax(rng.normal(size=(batch, scenes))),
        "position_cluster_log_probs": log_softmax(rng.normal(size=(batch, kx))) if kx else np.zeros((batch, 0)),
        "orientation_cluster_log_probs": log_softmax(rng.normal(size=(batch, kq))) if kq else np.zeros((batch, 0)),
    }
    truth = {
        "pose": rng.normal(size=(batch, 7)),
        "scene": rng.integers(0, scenes, batch),
        "position_cluster": rng.integers(0, max(kx, 1), batch),
        "orientation_cluster": rng.integers(0, max(kq, 1), batch),
    }
    return outputs, truth


def as_torch(outputs):
    return {name: torch.tensor(value, dtype=torch.float64) for name, value in outputs.items()}


def hand_loss(outputs, truth, s_x, s_q):
    estimate, pose = outputs["pose"], truth["pose"]
    position = np.mean([np.sqrt(np.sum((pose[b, :3] - estimate[b, :3]) ** 2)) for b in range(len(pose))])
    orientation = np.mean(
        [
            np.sqrt(
                np.sum(
                    (pose[b, 3:] / np.linalg.norm(pose[b, 3:]) - estimate[b, 3:] / np.linalg.norm(estimate[b, 3:])) ** 2
                )
            )
            for b in range(len(pose))
        ]
    )
    pose_loss = position * np.exp(-s_x) + s_x + orientation * np.exp(-s_q) + s_q
    rows = np.arange(len(pose))
    scene_nll = -np.mean(outputs["scene_log_probs"][rows, truth["scene"]])
    terms = {"position": position, "orientation": orientation, "pose": pose_loss, "scene_nll": scene_nll}
    for name in ("position_cluster", "orientation_cluster"):
        log_probs = outputs[f"{name}_log_probs"]
        terms[f"{name}_nll"] = -np.mean(log_probs[rows, truth[name]]) if log_probs.shape[1] else 0.0
    terms["total"] = pose_loss + scene_nll + terms["position_cluster_nll"] + terms["orientation_cluster_nll"]
    return terms


@pytest.mark.parametrize("learnable", [True, False])
@pytest.mark.parametrize("s_x,s_q", [(0.0, -3.0), (-3.0, -6.5)])
def test_every_term_equals_the_hand_computation(learnable, s_x, s_q):
    outputs, truth = fake_outputs()
    loss = C2FLoss(s_x, s_q, learnable=learnable).double()
    terms = loss(
        as_torch(outputs),
        torch.tensor(truth["pose"]),
        torch.tensor(truth["scene"]),
        torch.tensor(truth["position_cluster"]),
        torch.tensor(truth["orientation_cluster"]),
    )
    expected = hand_loss(outputs, truth, s_x, s_q)
    for name, value in expected.items():
        np.testing.assert_allclose(terms[name].item(), value, rtol=1e-10, atol=1e-12, err_msg=name)
    assert terms["s_x"].item() == s_x and terms["s_q"].item() == s_q


def test_learnable_weights_are_parameters_with_the_analytic_gradient():
    outputs, truth = fake_outputs()
    loss = C2FLoss(s_x=0.5, s_q=-2.0).double()
    assert {name for name, _ in loss.named_parameters()} == {"s_x", "s_q"}
    terms = loss(
        as_torch(outputs),
        torch.tensor(truth["pose"]),
        torch.tensor(truth["scene"]),
        truth["position_cluster"],
        truth["orientation_cluster"],
    )
    terms["total"].backward()
    expected = hand_loss(outputs, truth, 0.5, -2.0)
    # d/ds (l * exp(-s) + s) = 1 - l * exp(-s)
    np.testing.assert_allclose(loss.s_x.grad.item(), 1 - expected["position"] * np.exp(-0.5), rtol=1e-10)
    np.testing.assert_allclose(loss.s_q.grad.item(), 1 - expected["orientation"] * np.exp(2.0), rtol=1e-10)


def test_fixed_weights_are_buffers_that_receive_no_gradient():
    loss = C2FLoss(s_x=0.0, s_q=-3.0, learnable=False)
    assert list(loss.parameters()) == []
    assert set(loss.state_dict()) == {"s_x", "s_q"}
    outputs, truth = fake_outputs()
    estimate = torch.tensor(outputs["pose"], dtype=torch.float32, requires_grad=True)
    terms = loss(
        {**as_torch(outputs), "pose": estimate},
        torch.tensor(truth["pose"]),
        torch.tensor(truth["scene"]),
        truth["position_cluster"],
        truth["orientation_cluster"],
    )
    terms["total"].backward()
    assert estimate.grad.abs().max() > 0 and loss.s_x.grad is None


def test_orientation_term_ignores_quaternion_scale_of_both_estimate_and_truth():
    outputs, truth = fake_outputs()
    loss = C2FLoss()
    args = (torch.tensor(truth["scene"]), truth["position_cluster"], truth["orientation_cluster"])
    base = loss(as_torch(outputs), torch.tensor(truth["pose"]), *args)
    scaled_outputs = {**outputs, "pose": outputs["pose"] * np.r_[1, 1, 1, 2.5, 2.5, 2.5, 2.5]}
    scaled_truth = truth["pose"] * np.r_[1, 1, 1, 0.3, 0.3, 0.3, 0.3]
    scaled = loss(as_torch(scaled_outputs), torch.tensor(scaled_truth), *args)
    torch.testing.assert_close(scaled["orientation"], base["orientation"])
    torch.testing.assert_close(scaled["position"], base["position"])


def test_exact_pose_gives_zero_distances_and_only_the_weight_terms():
    outputs, truth = fake_outputs()
    outputs["pose"] = truth["pose"].copy()
    terms = C2FLoss(s_x=0.0, s_q=-3.0)(
        as_torch(outputs),
        torch.tensor(truth["pose"]),
        torch.tensor(truth["scene"]),
        truth["position_cluster"],
        truth["orientation_cluster"],
    )
    assert terms["position"].item() == pytest.approx(0, abs=1e-12)
    assert terms["orientation"].item() == pytest.approx(0, abs=1e-7)
    assert terms["pose"].item() == pytest.approx(-3.0, abs=1e-6)


def test_no_clusters_means_no_cluster_terms_and_missing_ids_raise_when_there_are_clusters():
    outputs, truth = fake_outputs(kx=0, kq=0)
    terms = C2FLoss()(as_torch(outputs), torch.tensor(truth["pose"]), torch.tensor(truth["scene"]))
    assert terms["position_cluster_nll"] == 0 and terms["orientation_cluster_nll"] == 0
    torch.testing.assert_close(terms["total"], terms["pose"] + terms["scene_nll"])
    outputs, truth = fake_outputs(kx=0, kq=2)
    with pytest.raises(ValueError, match="orientation_cluster"):
        C2FLoss()(as_torch(outputs), torch.tensor(truth["pose"]), torch.tensor(truth["scene"]))
