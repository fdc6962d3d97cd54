"""The c2f-MS-Transformer training loss: a weighted pose loss plus three classification terms.

Pose loss (Kendall et al.'s learned weighting, as in the paper and the authors' code):

    L_p = l_x · exp(-s_x) + s_x + l_q · exp(-s_q) + s_q
    l_x = mean_b ||x_b - x̂_b||₂                       (metres, whatever the labels' unit is)
    l_q = mean_b || q_b/||q_b|| - q̂_b/||q̂_b|| ||₂      (both quaternions unit-normalised)

Position and orientation errors live on different scales (metres against a unit-sphere
distance), so each gets a weight exp(-s); the + s terms stop the optimiser from driving the
weights to zero. With ``learnable=True`` s_x and s_q are parameters trained with the model (give
them to the optimiser: ``list(model.parameters()) + list(loss.parameters())``); the authors start
7-Scenes at s_x = 0, s_q = -3 and Cambridge at s_x = -3, s_q = -6.5.

Classification terms: the negative log-likelihood of the ground-truth scene, and, for a branch
with clusters (K > 0), of the ground-truth position / orientation cluster. The total is their
plain sum with the pose loss, as in the authors' training script.

Deviation from the authors' code: with ``learnable=False`` their loss becomes ``s_x · l_x +
s_q · l_q``, the numbers used as plain weights, so the same s values mean something else
(s_q = -3 would reward orientation error). Here the fixed variant keeps the formula above with
s_x, s_q frozen (buffers), so switching ``learnable`` only decides whether they are trained; for
fixed weights β_x, β_q of the plain kind pass s = -log β.
"""

import torch
from torch import nn
from torch.nn import functional as F


class C2FLoss(nn.Module):
    """``C2FLoss(s_x=0.0, s_q=-3.0, learnable=True)``; see the module docstring.

    ``forward(outputs, pose, scene, position_cluster=None, orientation_cluster=None)``:
    ``outputs`` is what :class:`c2f.model.C2FMSTransformer` returns, ``pose`` the (B, 7)
    ground truth, ``scene`` (and the cluster ids, required when the model has clusters) (B,) ids.
    Returns a dict of 0-d tensors: ``total`` (backpropagate this), ``pose``, ``position`` (l_x),
    ``orientation`` (l_q), ``scene_nll``, ``position_cluster_nll``,
    ``orientation_cluster_nll`` (0 when K = 0) and the current ``s_x``, ``s_q`` (detached).
    """

    def __init__(self, s_x=0.0, s_q=-3.0, learnable=True):
        super().__init__()
        self.learnable = learnable
        for name, value in (("s_x", s_x), ("s_q", s_q)):
            tensor = torch.tensor(float(value))
            if learnable:
                setattr(self, name, nn.Parameter(tensor))
            else:
                self.register_buffer(name, tensor)

    @staticmethod
    def _cluster_nll(log_probs, cluster, name):
        if log_probs.shape[1] == 0:
            return log_probs.new_zeros(())
        if cluster is None:
            raise ValueError(
                f"the model has {log_probs.shape[1]} {name} clusters: pass the ground-truth {name}_cluster ids"
            )
        return F.nll_loss(log_probs, torch.as_tensor(cluster, device=log_probs.device).long())

    def forward(self, outputs, pose, scene, position_cluster=None, orientation_cluster=None):
        estimate = outputs["pose"]
        pose = torch.as_tensor(pose, dtype=estimate.dtype, device=estimate.device)
        position = torch.linalg.vector_norm(pose[:, :3] - estimate[:, :3], dim=1).mean()
        orientation = torch.linalg.vector_norm(
            F.normalize(pose[:, 3:], dim=1) - F.normalize(estimate[:, 3:], dim=1), dim=1
        ).mean()
        pose_loss = position * torch.exp(-self.s_x) + self.s_x + orientation * torch.exp(-self.s_q) + self.s_q
        scene_log_probs = outputs["scene_log_probs"]
        scene_nll = F.nll_loss(scene_log_probs, torch.as_tensor(scene, device=scene_log_probs.device).long())
        position_cluster_nll = self._cluster_nll(outputs["position_cluster_log_probs"], position_cluster, "position")
        orientation_cluster_nll = self._cluster_nll(
            outputs["orientation_cluster_log_probs"], orientation_cluster, "orientation"
        )
        return {
            "total": pose_loss + scene_nll + position_cluster_nll + orientation_cluster_nll,
            "pose": pose_loss,
            "position": position,
            "orientation": orientation,
            "scene_nll": scene_nll,
            "position_cluster_nll": position_cluster_nll,
            "orientation_cluster_nll": orientation_cluster_nll,
            "s_x": self.s_x.detach().clone(),
            "s_q": self.s_q.detach().clone(),
        }
