from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gsdata.geometry.pose import (
    Convention,
    Direction,
    Pose,
    PoseError,
    quaternion_from_rotation,
    rotation_from_quaternion,
)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
quaternions = arrays(np.float64, 4, elements=st.floats(-1.0, 1.0)).filter(lambda q: np.linalg.norm(q) > 0.1)
translations = arrays(np.float64, 3, elements=finite)
conventions = st.sampled_from([Convention.OPENCV, Convention.OPENGL, Convention.DIRECTX])
directions = st.sampled_from(list(Direction))


def _pose(q, t, convention=Convention.OPENCV, direction=Direction.WORLD_2_CAM) -> Pose:
    return Pose.from_rt(rotation_from_quaternion(q), t, Convention.OPENCV, direction).to(convention)


@settings(max_examples=60, deadline=None)
@given(quaternions, translations, conventions, directions, conventions)
def test_round_trips_return_the_same_pose(q, t, convention, direction, other):
    pose = _pose(q, t, convention, direction)
    assert pose.inverse().inverse().allclose(pose)
    assert pose.to(other).to(convention).allclose(pose)
    assert pose.as_cam_2_world().as_world_2_cam().allclose(pose.as_world_2_cam())
    assert np.allclose(pose.to(other).centre, pose.centre)
    opencv = pose.to(Convention.OPENCV)
    again = Pose.from_qvec_tvec(opencv.qvec, opencv.translation, Convention.OPENCV, direction)
    assert again.allclose(opencv, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(quaternions, translations, arrays(np.float64, (5, 3), elements=finite))
def test_apply_inverse_and_centre_agree(q, t, points):
    w2c = _pose(q, t)
    assert np.allclose(w2c.inverse().apply(w2c.apply(points)), points, atol=1e-9)
    assert np.allclose(w2c.apply(w2c.centre[None]), 0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(quaternions)
def test_quaternion_is_colmap_wxyz_with_non_negative_w(q):
    R = rotation_from_quaternion(q)
    qvec = quaternion_from_rotation(R)
    assert qvec[0] >= 0 and np.isclose(np.linalg.norm(qvec), 1.0)
    assert np.allclose(rotation_from_quaternion(qvec), R, atol=1e-12)
    assert np.allclose(np.abs(qvec), np.abs(q / np.linalg.norm(q)), atol=1e-9)


def test_opengl_flips_the_camera_y_and_z_axes_only():
    w2c = Pose.from_rt(np.eye(3), [0.0, 0.0, 2.0])
    gl = w2c.to(Convention.OPENGL).as_cam_2_world()
    assert np.allclose(gl.rotation, np.diag([1.0, -1.0, -1.0]))
    assert np.allclose(gl.centre, [0.0, 0.0, -2.0])
    assert Convention.BLENDER is Convention.OPENGL
    assert np.allclose(w2c.to(Convention.DIRECTX).as_cam_2_world().rotation, np.diag([1.0, -1.0, 1.0]))


def test_composition_refuses_mismatched_conventions_and_directions():
    a = Pose.from_rt(np.eye(3), [1.0, 0.0, 0.0])
    b = Pose.from_rt(np.eye(3), [0.0, 2.0, 0.0])
    assert np.allclose((a @ b).translation, [1.0, 2.0, 0.0])
    with pytest.raises(PoseError, match="opencv world_2_cam pose with a opengl world_2_cam"):
        _ = a @ b.to(Convention.OPENGL)
    with pytest.raises(PoseError, match="cam_2_world"):
        _ = a @ b.inverse()


def test_rebased_moves_the_world_not_the_camera():
    w2c = _pose(np.array([0.9, 0.1, -0.3, 0.2]), np.array([0.1, 0.2, 1.0]))
    shift = np.eye(4)
    shift[:3, 3] = [0.5, 0.0, 0.0]
    rebased = w2c.rebased(shift)
    assert np.allclose(rebased.centre, w2c.centre + [0.5, 0.0, 0.0])
    assert np.allclose(rebased.rotation, w2c.rotation)


def test_non_rigid_matrices_are_refused():
    with pytest.raises(PoseError, match="orthonormal"):
        Pose(np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(PoseError, match="last row"):
        Pose(np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]))
    with pytest.raises(PoseError, match=r"\(4, 4\)"):
        Pose(np.eye(3))
