"""Linear blend skinning for FLAME-layout models in torch: batched, differentiable.

The standard SMPL / FLAME forward: blendshapes, joint regression, pose correctives from
(R - I) of the non-root joints, a kinematic chain, then skinning.
:mod:`tracking.flame.reference` is an independent numpy version the tests compare against.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from gsdata.geometry.rotation import rodrigues_torch


def blend_shapes(coeffs: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """(B, K) coefficients, (V, 3, K) directions -> (B, V, 3) offsets."""
    return torch.einsum("bk,vdk->bvd", coeffs, dirs)


def pose_feature(rot_mats: torch.Tensor) -> torch.Tensor:
    """(B, J, 3, 3) joint rotations -> (B, 9 * (J - 1)) flattened (R_j - I) of joints 1..J-1."""
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).flatten(1)


def regress_joints(j_regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """(J, V) regressor, (B, V, 3) vertices -> (B, J, 3) joints."""
    return torch.einsum("jv,bvd->bjd", j_regressor, vertices)


def rigid_transforms(
    rot_mats: torch.Tensor, joints: torch.Tensor, parents: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward kinematics.

    rot_mats (B, J, 3, 3) local rotations, joints (B, J, 3) rest joints, parents (J,) with -1
    for the root and parents before children -> posed joints (B, J, 3) and (B, J, 4, 4)
    transforms that carry a rest-pose point to its posed place for each joint.
    """
    batch, n_joints = joints.shape[:2]
    rel = joints.clone()
    parent_ids = list(parents[1:])
    rel[:, 1:] = joints[:, 1:] - joints[:, parent_ids]
    local = torch.zeros(batch, n_joints, 4, 4, dtype=joints.dtype, device=joints.device)
    local[:, :, :3, :3] = rot_mats
    local[:, :, :3, 3] = rel
    local[:, :, 3, 3] = 1.0
    chain = [local[:, 0]]
    for j in range(1, n_joints):
        chain.append(chain[parents[j]] @ local[:, j])
    world = torch.stack(chain, dim=1)
    posed_joints = world[:, :, :3, 3]
    # Subtract the rotated rest joint so the transform applies to rest-pose coordinates.
    offset = (world[:, :, :3, :3] @ joints[..., None])[..., 0]
    skinning = world.clone()
    skinning[:, :, :3, 3] = posed_joints - offset
    return posed_joints, skinning


def skin(vertices: torch.Tensor, transforms: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """(B, V, 3) rest vertices, (B, J, 4, 4) transforms, (V, J) weights -> (B, V, 3) posed."""
    blended = torch.einsum("vj,bjmn->bvmn", weights, transforms)
    return (blended[..., :3, :3] @ vertices[..., None])[..., 0] + blended[..., :3, 3]


@dataclass(frozen=True)
class LbsResult:
    vertices: torch.Tensor
    """(B, V, 3) posed vertices."""
    joints: torch.Tensor
    """(B, J, 3) posed joints."""


def lbs(
    full_pose: torch.Tensor,
    v_shaped: torch.Tensor,
    posedirs: torch.Tensor,
    j_regressor: torch.Tensor,
    parents: Sequence[int],
    weights: torch.Tensor,
) -> LbsResult:
    """Pose a shaped mesh.

    full_pose (B, 3 J) axis-angle per joint, v_shaped (B, V, 3) template plus shape / expression
    (and any static offset), posedirs (V, 3, 9 (J - 1)), j_regressor (J, V), weights (V, J).
    Joints are regressed from ``v_shaped``, so offsets added before this call move them.
    """
    batch = full_pose.shape[0]
    rot_mats = rodrigues_torch(full_pose.reshape(batch, -1, 3))
    joints = regress_joints(j_regressor, v_shaped)
    v_posed = v_shaped + blend_shapes(pose_feature(rot_mats), posedirs)
    posed_joints, transforms = rigid_transforms(rot_mats, joints, parents)
    return LbsResult(vertices=skin(v_posed, transforms, weights), joints=posed_joints)


def face_points(
    vertices: torch.Tensor, faces: torch.Tensor, faces_idx: torch.Tensor, bary: torch.Tensor
) -> torch.Tensor:
    """Barycentric points on faces (landmarks).

    vertices (B, V, 3), faces (F, 3) long, faces_idx (L,) long, bary (L, 3) -> (B, L, 3).
    """
    corners = vertices[:, faces[faces_idx]]
    return (corners * bary[None, :, :, None]).sum(dim=2)
