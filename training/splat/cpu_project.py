"""`reference.project` as numba kernels with a hand-written backward, for the cpu backend.

The same maths, per Gaussian in float64 (a few hundred flops each, so a 30k-Gaussian view costs about
a millisecond instead of torch's hundreds of small batched ops). Backward, by the chain rule through
conic = inverse(cov2d + eps2d I), the antialiasing compensation, cov2d = J W Sigma W^T J^T with
the frustum-clamped Jacobian, Sigma = (R S)(R S)^T, R(q / |q|), and means2d = pinhole(W mu + t).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from training.splat.reference import Projected
from training.splat.settings import SplatSettings
from tracking.render.jit import numba

njit, prange = numba.njit, numba.prange


@njit(cache=True, inline="always")
def _mm(A, B):
    """Small dense matrix product by loops (numba's @ goes through BLAS, slow for 3x3)."""
    out = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            for j in range(B.shape[1]):
                out[i, j] += A[i, k] * B[k, j]
    return out


@njit(cache=True, inline="always")
def _mv(A, v):
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            out[i] += A[i, k] * v[k]
    return out


@njit(cache=True, fastmath=False)
def _rotation(qw, qx, qy, qz):
    return np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                     [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                     [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])


@njit(cache=True)
def _camera_gaussian(i, means, log_scales, quats, W, t):
    """Gaussian i -> (camera-space mean (3,), camera covariance (3,3), M = R S (3,3), R, unit q, |q|)."""
    q = quats[i]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    qn = q / max(norm, 1e-12)
    R = _rotation(qn[0], qn[1], qn[2], qn[3])
    M = R * np.exp(log_scales[i])[None, :]
    mc = _mv(W, means[i]) + t
    cov_c = _mm(_mm(W, _mm(M, M.T)), W.T)
    return mc, cov_c, M, R, qn, norm


@njit(cache=True)
def _jacobian(mc, fx, fy, cx, cy, width, height):
    """Frustum-clamped perspective Jacobian (2,3) and whether x/z, y/z were inside the clamp."""
    z = mc[2]
    lim_x, lim_y = 0.3 * 0.5 * width / fx, 0.3 * 0.5 * height / fy
    cxe, cye = cx + 0.5, cy + 0.5
    ux, uy = mc[0] / z, mc[1] / z
    cux = min(max(ux, -(cxe / fx + lim_x)), (width - cxe) / fx + lim_x)
    cuy = min(max(uy, -(cye / fy + lim_y)), (height - cye) / fy + lim_y)
    J = np.array([[fx / z, 0.0, -fx * cux / z], [0.0, fy / z, -fy * cuy / z]])
    return J, cux == ux, cuy == uy, cux, cuy


@njit(cache=True, parallel=True)
def _project(means, log_scales, quats, logits, W, t, fx, fy, cx, cy, width, height, near, far, eps2d,
             antialiased, alpha_min, extent, means2d, conics, opacities, depths, radii, visible):
    for i in prange(means.shape[0]):
        mc, cov_c, M, R, qn, norm = _camera_gaussian(i, means, log_scales, quats, W, t)
        z = depth = mc[2]
        in_range = near <= z <= far
        if not in_range:
            mc = np.array([0.0, 0.0, 1.0])
            z = 1.0
        J, _, _, _, _ = _jacobian(mc, fx, fy, cx, cy, width, height)
        cov2d = _mm(_mm(J, cov_c), J.T)
        a, b, c = cov2d[0, 0] + eps2d, cov2d[0, 1], cov2d[1, 1] + eps2d
        det_orig = cov2d[0, 0] * cov2d[1, 1] - b * b
        det = a * c - b * b
        o = 1.0 / (1.0 + math.exp(-logits[i]))
        if antialiased:
            o *= math.sqrt(max(det_orig / det, 1e-30)) if det > 0 and det_orig > 0 else 0.0
        means2d[i, 0], means2d[i, 1] = fx * mc[0] / z + cx, fy * mc[1] / z + cy
        if det > 0:
            conics[i, 0], conics[i, 1], conics[i, 2] = c / det, -b / det, a / det
        else:
            conics[i, 0], conics[i, 1], conics[i, 2] = 0.0, 0.0, 0.0
        opacities[i], depths[i] = o, depth
        k = min(extent, math.sqrt(2.0 * math.log(max(o, alpha_min) / alpha_min)))
        rx, ry = math.ceil(k * math.sqrt(max(a, 0.0))), math.ceil(k * math.sqrt(max(c, 0.0)))
        u, v = means2d[i, 0] + 0.5, means2d[i, 1] + 0.5
        on_screen = u + rx > 0 and u - rx < width and v + ry > 0 and v - ry < height
        vis = in_range and det > 0 and o >= alpha_min and (rx > 0 or ry > 0) and on_screen
        visible[i] = vis
        radii[i, 0], radii[i, 1] = (int(rx), int(ry)) if vis else (0, 0)


@njit(cache=True, parallel=True)
def _project_backward(means, log_scales, quats, logits, W, t, fx, fy, cx, cy, width, height, near, far, eps2d,
                      antialiased, g_means2d, g_conics, g_opacities, g_depths,
                      g_means, g_log_scales, g_quats, g_logits):
    for i in prange(means.shape[0]):
        mc, cov_c, M, R, qn, norm = _camera_gaussian(i, means, log_scales, quats, W, t)
        z = mc[2]
        if not near <= z <= far:
            continue  # culled: only the harmless substitute depth was used
        J, free_x, free_y, cux, cuy = _jacobian(mc, fx, fy, cx, cy, width, height)
        cov2d = _mm(_mm(J, cov_c), J.T)
        a, b, c = cov2d[0, 0] + eps2d, cov2d[0, 1], cov2d[1, 1] + eps2d
        det_orig = cov2d[0, 0] * cov2d[1, 1] - b * b
        det = a * c - b * b
        if det <= 0:
            continue
        sig = 1.0 / (1.0 + math.exp(-logits[i]))
        comp = math.sqrt(max(det_orig / det, 1e-30)) if det_orig > 0 else 0.0
        # opacity = sigmoid(logit) [* compensation]
        g_o = g_opacities[i]
        g_logits[i] = g_o * (comp if antialiased else 1.0) * sig * (1.0 - sig)
        # conic = inverse(Sigma2): dL/dSigma2 = -conic G conic, G the symmetric gradient of the conic
        conic = np.array([[c, -b], [-b, a]]) / det
        G = np.array([[g_conics[i, 0], 0.5 * g_conics[i, 1]], [0.5 * g_conics[i, 1], g_conics[i, 2]]])
        g_s2 = -_mm(_mm(conic, G), conic)
        g_c00, g_c01, g_c11 = g_s2[0, 0], 2.0 * g_s2[0, 1], g_s2[1, 1]
        if antialiased and det_orig > 0:
            g_comp = g_o * sig
            h = 0.5 * comp * g_comp
            g_c00 += h * (cov2d[1, 1] / det_orig - c / det)
            g_c11 += h * (cov2d[0, 0] / det_orig - a / det)
            g_c01 += h * (-2.0 * b / det_orig + 2.0 * b / det)
        Gc = np.array([[g_c00, 0.5 * g_c01], [0.5 * g_c01, g_c11]])
        g_cov_c = _mm(_mm(J.T, Gc), J)
        g_J = 2.0 * _mm(_mm(Gc, J), cov_c)
        # camera-space mean, from J, means2d and depth
        x, y = mc[0], mc[1]
        gx = g_means2d[i, 0] * fx / z
        gy = g_means2d[i, 1] * fy / z
        gz = g_depths[i] - (g_means2d[i, 0] * fx * x + g_means2d[i, 1] * fy * y) / (z * z)
        gz -= (g_J[0, 0] * fx + g_J[1, 1] * fy) / (z * z)
        if free_x:
            gx -= g_J[0, 2] * fx / (z * z)
            gz += g_J[0, 2] * 2.0 * fx * x / (z * z * z)
        else:
            gz += g_J[0, 2] * fx * cux / (z * z)
        if free_y:
            gy -= g_J[1, 2] * fy / (z * z)
            gz += g_J[1, 2] * 2.0 * fy * y / (z * z * z)
        else:
            gz += g_J[1, 2] * fy * cuy / (z * z)
        g_means[i] = _mv(W.T, np.array([gx, gy, gz]))
        # Sigma = M M^T, M = R diag(s)
        g_M = 2.0 * _mm(_mm(_mm(W.T, g_cov_c), W), M)
        s = np.exp(log_scales[i])
        g_R = np.empty((3, 3))
        for j in range(3):
            g_R[:, j] = g_M[:, j] * s[j]
            g_log_scales[i, j] = s[j] * (g_M[0, j] * R[0, j] + g_M[1, j] * R[1, j] + g_M[2, j] * R[2, j])
        w, qx, qy, qz = qn[0], qn[1], qn[2], qn[3]
        g_qn = 2.0 * np.array([
            -qz * g_R[0, 1] + qy * g_R[0, 2] + qz * g_R[1, 0] - qx * g_R[1, 2] - qy * g_R[2, 0] + qx * g_R[2, 1],
            qy * g_R[0, 1] + qz * g_R[0, 2] + qy * g_R[1, 0] - 2 * qx * g_R[1, 1] - w * g_R[1, 2] + qz * g_R[2, 0]
            + w * g_R[2, 1] - 2 * qx * g_R[2, 2],
            -2 * qy * g_R[0, 0] + qx * g_R[0, 1] + w * g_R[0, 2] + qx * g_R[1, 0] + qz * g_R[1, 2] - w * g_R[2, 0]
            + qz * g_R[2, 1] - 2 * qy * g_R[2, 2],
            -2 * qz * g_R[0, 0] - w * g_R[0, 1] + qx * g_R[0, 2] + w * g_R[1, 0] - 2 * qz * g_R[1, 1] + qy * g_R[1, 2]
            + qx * g_R[2, 0] + qy * g_R[2, 1]])
        g_quats[i] = (g_qn - qn * np.sum(qn * g_qn)) / max(norm, 1e-12)


def _camera_args(K: torch.Tensor, world_2_cam: torch.Tensor) -> tuple:
    K64, M64 = K.detach().double().cpu().numpy(), world_2_cam.detach().double().cpu().numpy()
    return (np.ascontiguousarray(M64[:3, :3]), np.ascontiguousarray(M64[:3, 3]),
            K64[0, 0], K64[1, 1], K64[0, 2], K64[1, 2])


def _f64(tensor: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(tensor.detach().double().cpu().numpy())


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, log_scales, quats, logits, K, world_2_cam, width, height, settings):  # noqa: ANN001
        n = means.shape[0]
        inputs = tuple(_f64(x) for x in (means, log_scales, quats, logits))
        camera = _camera_args(K, world_2_cam)
        outs = (np.zeros((n, 2)), np.zeros((n, 3)), np.zeros(n), np.zeros(n), np.zeros((n, 2), np.int32),
                np.zeros(n, np.bool_))
        _project(*inputs, *camera, width, height, settings.near_plane, settings.far_plane, settings.eps2d,
                 settings.antialiased, settings.alpha_min, settings.extent_sigma, *outs)
        ctx.state = (inputs, camera, width, height, settings)
        dtype = means.dtype
        result = [torch.from_numpy(a).to(dtype) for a in outs[:4]] + [torch.from_numpy(outs[4]), torch.from_numpy(outs[5])]
        ctx.mark_non_differentiable(result[4], result[5])
        return tuple(result)

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_opacities, g_depths, _radii, _visible):  # noqa: ANN001
        inputs, camera, width, height, settings = ctx.state
        grads = tuple(np.zeros_like(x) for x in inputs)
        _project_backward(*inputs, *camera, width, height, settings.near_plane, settings.far_plane, settings.eps2d,
                          settings.antialiased, *(_f64(g) for g in (g_means2d, g_conics, g_opacities, g_depths)),
                          *grads)
        dtype = g_means2d.dtype
        return tuple(torch.from_numpy(g).to(dtype) for g in grads) + (None,) * 5


def project_cpu(means: torch.Tensor, log_scales: torch.Tensor, quats: torch.Tensor, opacity_logits: torch.Tensor,
                K: torch.Tensor, world_2_cam: torch.Tensor, width: int, height: int,
                settings: SplatSettings) -> Projected:
    """Same as `reference.project`, by the numba kernels (float64 inside)."""
    means2d, conics, opacities, depths, radii, visible = _Project.apply(
        means, log_scales, quats, opacity_logits, K, world_2_cam, width, height, settings)
    return Projected(means2d=means2d, conics=conics, opacities=opacities, depths=depths, radii=radii, visible=visible)
