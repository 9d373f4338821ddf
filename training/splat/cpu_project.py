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

from tracking.render.jit import numba
from training.splat.reference import Projected
from training.splat.settings import SplatSettings

njit, prange = numba.njit, numba.prange


CHUNK = 256  # Gaussians per parallel task; each task allocates its scratch matrices once


@njit(cache=True, inline="always")
def _mm(A, B, out):
    """out = A B by loops, into preallocated scratch (numba's @ allocates and calls BLAS: slow at 3x3)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc
    return out


@njit(cache=True, inline="always")
def _mmt(A, B, out):
    """out = A B^T."""
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[j, k]
            out[i, j] = acc
    return out


@njit(cache=True, inline="always")
def _mtm(A, B, out):
    """out = A^T B."""
    for i in range(A.shape[1]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[0]):
                acc += A[k, i] * B[k, j]
            out[i, j] = acc
    return out


@njit(cache=True, inline="always")
def _camera_gaussian(i, means, log_scales, quats, W, t, qn, R, M, tmp, cov_c, mc):
    """Gaussian i -> fills unit q, R, M = R S, camera covariance, camera mean; returns |q|."""
    q = quats[i]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for j in range(4):
        qn[j] = q[j] / max(norm, 1e-12)
    w, x, y, z = qn[0], qn[1], qn[2], qn[3]
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    for j in range(3):
        s = math.exp(log_scales[i, j])
        for r in range(3):
            M[r, j] = R[r, j] * s
    for r in range(3):
        mc[r] = W[r, 0] * means[i, 0] + W[r, 1] * means[i, 1] + W[r, 2] * means[i, 2] + t[r]
    _mm(W, M, tmp)        # W M
    _mmt(tmp, tmp, cov_c)  # (W M)(W M)^T = W Sigma W^T
    return norm


@njit(cache=True, inline="always")
def _jacobian(mc, fx, fy, cx, cy, width, height, J):
    """Fills the frustum-clamped perspective Jacobian (2,3); returns (x free, y free, clamped x/z, y/z)."""
    z = mc[2]
    lim_x, lim_y = 0.3 * 0.5 * width / fx, 0.3 * 0.5 * height / fy
    cxe, cye = cx + 0.5, cy + 0.5
    ux, uy = mc[0] / z, mc[1] / z
    cux = min(max(ux, -(cxe / fx + lim_x)), (width - cxe) / fx + lim_x)
    cuy = min(max(uy, -(cye / fy + lim_y)), (height - cye) / fy + lim_y)
    J[0, 0], J[0, 1], J[0, 2] = fx / z, 0.0, -fx * cux / z
    J[1, 0], J[1, 1], J[1, 2] = 0.0, fy / z, -fy * cuy / z
    return cux == ux, cuy == uy, cux, cuy


@njit(cache=True, parallel=True)
def _project(means, log_scales, quats, logits, W, t, fx, fy, cx, cy, width, height, near, far, eps2d,
             antialiased, alpha_min, extent, means2d, conics, opacities, depths, radii, visible):
    n = means.shape[0]
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        qn, mc = np.empty(4), np.empty(3)
        R, M, tmp, cov_c = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
        J, JS, cov2d = np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 2))
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            _camera_gaussian(i, means, log_scales, quats, W, t, qn, R, M, tmp, cov_c, mc)
            depth = mc[2]
            in_range = near <= depth <= far
            if not in_range:
                mc[0], mc[1], mc[2] = 0.0, 0.0, 1.0
            z = mc[2]
            _jacobian(mc, fx, fy, cx, cy, width, height, J)
            _mmt(_mm(J, cov_c, JS), J, cov2d)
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
    n = means.shape[0]
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        qn, mc, g_qn = np.empty(4), np.empty(3), np.empty(4)
        R, M, tmp, cov_c = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
        g_cov_c, g_M, tmp2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
        J, JS, g_J, GJ = np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 3))
        cov2d, conic, G, CG, g_s2, Gc = (np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2)),
                                         np.empty((2, 2)), np.empty((2, 2)))
        JtG = np.empty((3, 2))
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            norm = _camera_gaussian(i, means, log_scales, quats, W, t, qn, R, M, tmp, cov_c, mc)
            z = mc[2]
            if not near <= z <= far:
                continue  # culled: only the harmless substitute depth was used
            free_x, free_y, cux, cuy = _jacobian(mc, fx, fy, cx, cy, width, height, J)
            _mmt(_mm(J, cov_c, JS), J, cov2d)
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
            conic[0, 0], conic[0, 1], conic[1, 0], conic[1, 1] = c / det, -b / det, -b / det, a / det
            G[0, 0], G[0, 1], G[1, 0], G[1, 1] = g_conics[i, 0], 0.5 * g_conics[i, 1], 0.5 * g_conics[i,
                                                                                                      1], g_conics[i, 2]
            _mm(_mm(conic, G, CG), conic, g_s2)
            g_c00, g_c01, g_c11 = -g_s2[0, 0], -2.0 * g_s2[0, 1], -g_s2[1, 1]
            if antialiased and det_orig > 0:
                h = 0.5 * comp * g_o * sig
                g_c00 += h * (cov2d[1, 1] / det_orig - c / det)
                g_c11 += h * (cov2d[0, 0] / det_orig - a / det)
                g_c01 += h * (-2.0 * b / det_orig + 2.0 * b / det)
            Gc[0, 0], Gc[0, 1], Gc[1, 0], Gc[1, 1] = g_c00, 0.5 * g_c01, 0.5 * g_c01, g_c11
            _mm(_mtm(J, Gc, JtG), J, g_cov_c)  # J^T Gc J
            _mm(_mm(Gc, J, GJ), cov_c, g_J)    # Gc J Sigma_c (times 2 below)
            # camera-space mean, from J, means2d and depth
            x, y = mc[0], mc[1]
            gx = g_means2d[i, 0] * fx / z
            gy = g_means2d[i, 1] * fy / z
            gz = g_depths[i] - (g_means2d[i, 0] * fx * x + g_means2d[i, 1] * fy * y) / (z * z)
            gz -= 2.0 * (g_J[0, 0] * fx + g_J[1, 1] * fy) / (z * z)
            if free_x:
                gx -= 2.0 * g_J[0, 2] * fx / (z * z)
                gz += 2.0 * g_J[0, 2] * 2.0 * fx * x / (z * z * z)
            else:
                gz += 2.0 * g_J[0, 2] * fx * cux / (z * z)
            if free_y:
                gy -= 2.0 * g_J[1, 2] * fy / (z * z)
                gz += 2.0 * g_J[1, 2] * 2.0 * fy * y / (z * z * z)
            else:
                gz += 2.0 * g_J[1, 2] * fy * cuy / (z * z)
            for r in range(3):
                g_means[i, r] = W[0, r] * gx + W[1, r] * gy + W[2, r] * gz
            # Sigma = M M^T, M = R diag(s): dL/dM = 2 (W^T G_c W) M
            _mm(_mtm(W, g_cov_c, tmp), W, tmp2)
            _mm(tmp2, M, g_M)
            g_R = tmp
            for j in range(3):
                s = math.exp(log_scales[i, j])
                g_log_scales[i, j] = 2.0 * s * (g_M[0, j] * R[0, j] + g_M[1, j] * R[1, j] + g_M[2, j] * R[2, j])
                for r in range(3):
                    g_R[r, j] = 2.0 * g_M[r, j] * s
            w, qx, qy, qz = qn[0], qn[1], qn[2], qn[3]
            g_qn[0] = 2.0 * (-qz * g_R[0, 1] + qy * g_R[0, 2] + qz * g_R[1, 0] - qx * g_R[1, 2] - qy * g_R[2, 0]
                             + qx * g_R[2, 1])
            g_qn[1] = 2.0 * (qy * g_R[0, 1] + qz * g_R[0, 2] + qy * g_R[1, 0] - 2 * qx * g_R[1, 1] - w * g_R[1, 2]
                             + qz * g_R[2, 0] + w * g_R[2, 1] - 2 * qx * g_R[2, 2])
            g_qn[2] = 2.0 * (-2 * qy * g_R[0, 0] + qx * g_R[0, 1] + w * g_R[0, 2] + qx * g_R[1, 0] + qz * g_R[1, 2]
                             - w * g_R[2, 0] + qz * g_R[2, 1] - 2 * qy * g_R[2, 2])
            g_qn[3] = 2.0 * (-2 * qz * g_R[0, 0] - w * g_R[0, 1] + qx * g_R[0, 2] + w * g_R[1, 0] - 2 * qz * g_R[1, 1]
                             + qy * g_R[1, 2] + qx * g_R[2, 0] + qy * g_R[2, 1])
            dot = qn[0] * g_qn[0] + qn[1] * g_qn[1] + qn[2] * g_qn[2] + qn[3] * g_qn[3]
            for j in range(4):
                g_quats[i, j] = (g_qn[j] - qn[j] * dot) / max(norm, 1e-12)


def _camera_args(K: torch.Tensor, world_2_cam: torch.Tensor) -> tuple:
    K64, M64 = K.detach().double().cpu().numpy(), world_2_cam.detach().double().cpu().numpy()
    return (np.ascontiguousarray(M64[:3, :3]), np.ascontiguousarray(M64[:3, 3]),
            K64[0, 0], K64[1, 1], K64[0, 2], K64[1, 2])


def _f64(tensor: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(tensor.detach().double().cpu().numpy())


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, log_scales, quats, logits, K, world_2_cam, width, height, settings):
        n = means.shape[0]
        inputs = tuple(_f64(x) for x in (means, log_scales, quats, logits))
        camera = _camera_args(K, world_2_cam)
        outs = (np.zeros((n, 2)), np.zeros((n, 3)), np.zeros(n), np.zeros(n), np.zeros((n, 2), np.int32),
                np.zeros(n, np.bool_))
        _project(*inputs, *camera, width, height, settings.near_plane, settings.far_plane, settings.eps2d,
                 settings.antialiased, settings.alpha_min, settings.extent_sigma, *outs)
        ctx.state = (inputs, camera, width, height, settings)
        dtype = means.dtype
        result = [torch.from_numpy(a).to(dtype) for a in outs[:4]] + [torch.from_numpy(outs[4]),
                                                                      torch.from_numpy(outs[5])]
        ctx.mark_non_differentiable(result[4], result[5])
        return tuple(result)

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_opacities, g_depths, _radii, _visible):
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
