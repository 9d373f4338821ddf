"""The shared geometry: numpy functions against OpenCV, and their torch twins against them."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from gsdata.geometry.binding import face_frames, face_frames_torch
from gsdata.geometry.camera import pyramid_intrinsics
from gsdata.geometry.lens import distort, distort_torch, project_camera_points
from gsdata.geometry.rotation import rodrigues, rodrigues_torch, rotation_to_rvec


def _rvecs() -> np.ndarray:
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([[0.0, 1e-9, 1e-4, np.pi - 1e-7, np.pi], rng.uniform(0, np.pi, 35)])
    return axes * angles[:, None]


def test_rodrigues_twins_agree_with_opencv_and_invert() -> None:
    r = _rvecs()
    want = np.stack([cv2.Rodrigues(v)[0] for v in r])
    np.testing.assert_allclose(rodrigues(r), want, atol=1e-9)
    np.testing.assert_allclose(rodrigues_torch(torch.from_numpy(r)).numpy(), want, atol=1e-9)
    for _v, R in zip(r, want):
        np.testing.assert_allclose(rodrigues(rotation_to_rvec(R))[0], R, atol=1e-6)


def test_rodrigues_torch_gradient_is_exact_at_zero() -> None:
    r = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rodrigues_torch, (r,))
    assert torch.autograd.gradcheck(rodrigues_torch, (torch.tensor([0.3, -0.2, 0.9], dtype=torch.float64,
                                                                     requires_grad=True),))


def test_lens_twins_agree_with_opencv_projection() -> None:
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.3, 0.3, (50, 2)), rng.uniform(0.8, 1.5, 50)])
    K = np.array([[900.0, 0.0, 322.0], [0.0, 905.0, 219.0], [0.0, 0.0, 1.0]])
    for dist in (np.array([-0.2, 0.05, 1e-3, -2e-3, 0.01]),
                 np.array([-0.2, 0.05, 1e-3, -2e-3, 0.01, 0.02, -0.01, 0.005])):
        want = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, dist)[0][:, 0]
        np.testing.assert_allclose(project_camera_points(points, K, dist), want, atol=1e-8)
        xn = points[:, :2] / points[:, 2:]
        np.testing.assert_allclose(distort_torch(torch.from_numpy(xn), torch.from_numpy(dist)).numpy(),
                                   distort(xn, dist), atol=1e-12)


def test_pyramid_intrinsics_follow_area_averaging() -> None:
    K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 219.5], [0.0, 0.0, 1.0]])
    small = pyramid_intrinsics(K, 2)
    # pixel centre 319.5 of the full image is the boundary between small pixels 159 and 160
    assert small[0, 0] == 400.0 and small[0, 2] == 159.5 and small[1, 2] == 109.5
    np.testing.assert_array_equal(pyramid_intrinsics(K, 1), K)


def test_binding_frame_twins_agree_and_follow_gaussian_avatars() -> None:
    rng = np.random.default_rng(3)
    vertices = rng.normal(size=(30, 3))
    faces = rng.choice(30, size=(40, 3), replace=True)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    R, k, T = face_frames(vertices, faces)
    Rt, kt, Tt = face_frames_torch(torch.as_tensor(vertices)[None], torch.as_tensor(faces))
    assert np.allclose(Rt[0].numpy(), R) and np.allclose(kt[0].numpy(), k) and np.allclose(Tt[0].numpy(), T)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9) and np.allclose(np.linalg.det(R), 1.0)
    # a0 runs along the first edge, a1 is the face normal, k is the mean of the base and the height
    tri = np.array([[0.0, 0, 0], [2, 0, 0], [0, 4, 0]])
    R1, k1, T1 = face_frames(tri, np.array([[0, 1, 2]]))
    assert np.allclose(R1[0][:, 0], [1, 0, 0]) and np.allclose(R1[0][:, 1], [0, 0, 1]) and np.isclose(k1[0], 3.0)
    assert np.allclose(T1[0], [2 / 3, 4 / 3, 0])
