"""Compiled per-dot loops of the scores (numba): project, look up, accumulate.

Every score evaluates hundreds of dots for tens of poses per call, thousands
of calls per pair.  In numpy each step (rotate, divide, round, look up, vote,
sum) is a pass over an (M, N) temporary, and the call overhead dominates;
here one loop per pose and dot does it all, with no temporaries.

The images are rectified (:mod:`cellctl.vision.rectify`), so a dot projects
by the pinhole model: u = fx·X/Z + cx, v = fy·Y/Z + cy, visible when Z > 1 mm
and (u, v) lies in [−0.5, w − 0.5) × [−0.5, h − 0.5).  Sub-pixel samples are
bilinear with the border replicated, as ``cv2.remap`` does.

``T`` is (M, 4, 4) float64 T_cam_model; ``points`` (N, 3) float32 in Σ_M;
``intrinsics`` = (fx, fy, cx, cy).  Compiled on first use and cached on disk
(``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MIN_DEPTH_MM = 1.0


@njit(cache=True, nogil=True, inline="always")
def _pose(T, m):
    """The 12 entries of pose m, loaded once per pose (not once per dot)."""
    return (T[m, 0, 0], T[m, 0, 1], T[m, 0, 2], T[m, 0, 3], T[m, 1, 0], T[m, 1, 1], T[m, 1, 2], T[m, 1, 3],
            T[m, 2, 0], T[m, 2, 1], T[m, 2, 2], T[m, 2, 3])


@njit(cache=True, nogil=True, inline="always")
def _project(P, px, py, pz, fx, fy, cx, cy, width, height):
    X = P[0] * px + P[1] * py + P[2] * pz + P[3]
    Y = P[4] * px + P[5] * py + P[6] * pz + P[7]
    Z = P[8] * px + P[9] * py + P[10] * pz + P[11]
    if Z <= _MIN_DEPTH_MM:
        return 0.0, 0.0, False
    inverse = 1.0 / Z
    u = fx * X * inverse + cx
    v = fy * Y * inverse + cy
    visible = (u >= -0.5) and (u < width - 0.5) and (v >= -0.5) and (v < height - 0.5)
    return u, v, visible


@njit(cache=True, nogil=True, inline="always")
def _bilinear_weights(u, v, width, height):
    """Corner indices and weights of a bilinear sample, border replicated."""
    u = min(max(u, 0.0), width - 1.0)
    v = min(max(v, 0.0), height - 1.0)
    u0 = min(int(u), width - 2) if width > 1 else 0
    v0 = min(int(v), height - 2) if height > 1 else 0
    du, dv = u - u0, v - v0
    u1 = min(u0 + 1, width - 1)
    v1 = min(v0 + 1, height - 1)
    return u0, v0, u1, v1, du, dv


@njit(cache=True, nogil=True)
def hue_votes(T, points, intrinsics, width, height, code, inner_offset, inner_table, outer_table,
              n_inner, inner_match):
    """Eqs. 6–7 summed per pose for one camera → (votes (M,), S_in dots matching (M,)).

    A dot votes the table entry for (its class, the image code at its
    nearest pixel); an invisible dot votes 0."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    M, N = T.shape[0], points.shape[0]
    total = np.zeros(M)
    matched = np.zeros(M)
    for m in range(M):
        P = _pose(T, m)
        acc = 0.0
        hits = 0.0
        for k in range(N):
            u, v, visible = _project(P, points[k, 0], points[k, 1], points[k, 2], fx, fy, cx, cy, width, height)
            if not visible:
                continue
            ui = min(max(int(u + 0.5), 0), width - 1)  # u ≥ −0.5: truncation is rounding
            vi = min(max(int(v + 0.5), 0), height - 1)
            c = code[vi * width + ui]
            if k < n_inner:
                vote = inner_table[inner_offset[k] + c]
                if vote == inner_match:
                    hits += 1.0
            else:
                vote = outer_table[c]
            acc += vote
        total[m] = acc
        matched[m] = hits
    return total, matched


@njit(cache=True, nogil=True, fastmath=True)
def colour_ncc(T, points, intrinsics, blurred, colours, min_weight, noise_variance):
    """Per pose for one camera: the mean over B, G, R of the weighted NCC of
    model colours and image colours, times the fraction of dots in view (M,).

    ``blurred`` is (H, W, 4) uint8; weights are its 4th channel / 255 (0 on
    glints and off the sensor) for visible dots, 0 otherwise; a pose with less weight than
    ``min_weight`` scores 0.  Sums in float64 (no cancellation).

    ``noise_variance`` (3,) DN² is taken off the image colours' variance
    (Spearman's correction for attenuation: sensor noise lowers an NCC by
    sqrt(signal / (signal + noise)), most in a dim image), at most down to a
    quarter of it, so the score is at most doubled; zeros give the plain NCC."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    height, width = blurred.shape[0], blurred.shape[1]
    M, N = T.shape[0], points.shape[0]
    out = np.zeros(M)
    sums = np.zeros(15)  # Σ w a, Σ w b, Σ w a², Σ w b², Σ w a b, each for B, G, R
    for m in range(M):
        P = _pose(T, m)
        # Scalars, unrolled over the three channels: numba keeps them in registers.
        sa0 = sa1 = sa2 = sb0 = sb1 = sb2 = 0.0
        saa0 = saa1 = saa2 = sbb0 = sbb1 = sbb2 = 0.0
        sab0 = sab1 = sab2 = 0.0
        n = 0.0
        seen = 0
        for k in range(N):
            u, v, visible = _project(P, points[k, 0], points[k, 1], points[k, 2], fx, fy, cx, cy, width, height)
            if not visible:
                continue
            seen += 1
            u0, v0, u1, v1, du, dv = _bilinear_weights(u, v, width, height)
            w00, w01 = (1.0 - du) * (1.0 - dv), du * (1.0 - dv)
            w10, w11 = (1.0 - du) * dv, du * dv
            weight = (w00 * blurred[v0, u0, 3] + w01 * blurred[v0, u1, 3] + w10 * blurred[v1, u0, 3]
                      + w11 * blurred[v1, u1, 3]) * (1.0 / 255.0)
            if weight <= 0.0:
                continue
            b0 = (w00 * blurred[v0, u0, 0] + w01 * blurred[v0, u1, 0] + w10 * blurred[v1, u0, 0]
                  + w11 * blurred[v1, u1, 0])
            b1 = (w00 * blurred[v0, u0, 1] + w01 * blurred[v0, u1, 1] + w10 * blurred[v1, u0, 1]
                  + w11 * blurred[v1, u1, 1])
            b2 = (w00 * blurred[v0, u0, 2] + w01 * blurred[v0, u1, 2] + w10 * blurred[v1, u0, 2]
                  + w11 * blurred[v1, u1, 2])
            a0, a1, a2 = colours[k, 0], colours[k, 1], colours[k, 2]
            n += weight
            wa0, wa1, wa2 = weight * a0, weight * a1, weight * a2
            wb0, wb1, wb2 = weight * b0, weight * b1, weight * b2
            sa0 += wa0
            sa1 += wa1
            sa2 += wa2
            sb0 += wb0
            sb1 += wb1
            sb2 += wb2
            saa0 += wa0 * a0
            saa1 += wa1 * a1
            saa2 += wa2 * a2
            sbb0 += wb0 * b0
            sbb1 += wb1 * b1
            sbb2 += wb2 * b2
            sab0 += wa0 * b0
            sab1 += wa1 * b1
            sab2 += wa2 * b2
        if n < min_weight:
            continue
        sums[0], sums[1], sums[2], sums[3], sums[4] = sa0, sb0, saa0, sbb0, sab0
        sums[5], sums[6], sums[7], sums[8], sums[9] = sa1, sb1, saa1, sbb1, sab1
        sums[10], sums[11], sums[12], sums[13], sums[14] = sa2, sb2, saa2, sbb2, sab2
        ncc = 0.0
        for c in range(3):
            s_a, s_b, s_aa, s_bb, s_ab = sums[5 * c], sums[5 * c + 1], sums[5 * c + 2], sums[5 * c + 3], sums[5 * c + 4]
            cov = s_ab - s_a * s_b / n
            var_b = max(s_bb - s_b * s_b / n, 0.0)
            var_b = max(var_b - n * noise_variance[c], 0.25 * var_b)
            var = max(s_aa - s_a * s_a / n, 0.0) * var_b
            r = cov / (np.sqrt(var) + 1e-6)
            ncc += min(max(r, -1.0), 1.0)
        out[m] = ncc / 3.0 * seen / N
    return out


@njit(cache=True, nogil=True)
def outline_chamfer(T, points, intrinsics, distance, cap):
    """Per pose for one camera: the mean of ``distance`` (H, W) sampled at the
    projected outline points, ``cap`` for points out of view (M,)."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    height, width = distance.shape[0], distance.shape[1]
    M, N = T.shape[0], points.shape[0]
    out = np.zeros(M)
    for m in range(M):
        P = _pose(T, m)
        acc = 0.0
        for k in range(N):
            u, v, visible = _project(P, points[k, 0], points[k, 1], points[k, 2], fx, fy, cx, cy, width, height)
            if not visible:
                acc += cap
                continue
            u0, v0, u1, v1, du, dv = _bilinear_weights(u, v, width, height)
            acc += ((1.0 - du) * (1.0 - dv) * distance[v0, u0] + du * (1.0 - dv) * distance[v0, u1]
                    + (1.0 - du) * dv * distance[v1, u0] + du * dv * distance[v1, u1])
        out[m] = acc / max(N, 1)
    return out
