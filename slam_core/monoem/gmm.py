"""The MonoEM-GS map operations: k-means initialisation, the E-step / online M-step, and the
rasterization refinement. Definitions: docs/monoem.md."""

from __future__ import annotations

import numpy as np
import torch

from slam_core.gaussians import GaussianMap
from slam_core.monoem.config import EMParams, RasterRefineParams
from slam_core.raster._ext import load
from slam_core.geometry.rotations import quat_wxyz_from_matrix
from slam_core.slam.points import Observation
from slam_core.utils.arrays import row_max, row_min

CHI2_3_99 = 11.34


def _t(a, dtype=None) -> torch.Tensor:
    """A contiguous CPU tensor sharing ``a``'s memory where it already has the type (the extension's inputs)."""
    return torch.from_numpy(np.ascontiguousarray(a, dtype))


def nearest(points: np.ndarray, queries: np.ndarray, k: int) -> np.ndarray:
    """Each query's ``k`` nearest points [N, k] (int64; ascending distance, exact ties by ascending index): the
    compiled extension's grid search (csrc/knn_cpu.cpp), exact, float64, independent of the thread count. SciPy's
    cKDTree gives the same except on exact ties, where it follows its tree (on real sensor depth: docs/monoem.md)."""
    return load().knn_query(_t(np.reshape(points, (-1, 3)), np.float64), _t(np.reshape(queries, (-1, 3)), np.float64),
                            int(k)).numpy()


def kmeans(points: np.ndarray, k: int, iters: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd's k-means: each point to its exactly nearest centre (:func:`nearest`, float64; the queries are
    independent, so any thread count gives the same labels), centres the mean of their points
    (an empty cluster keeps its centre); stops early once no label changes (later rounds would repeat it).
    Initial centres: ``k`` points drawn by ``seed``. Returns (centres [k, 3], labels [N])."""
    X = np.ascontiguousarray(points, np.float64)
    k = max(1, min(k, len(X)))
    C = X[torch.randperm(len(X), generator=torch.Generator().manual_seed(seed))[:k].numpy()].copy()
    labels = None
    for _ in range(max(1, iters)):  # at least one assignment
        new = nearest(C, X, 1)[:, 0]
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        cnt = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, X[:, a], minlength=k) for a in range(3)], 1)
        C = np.where(cnt[:, None] > 0, sums / np.maximum(cnt, 1)[:, None], C)
    return C, labels


def _cov_to_scale_rot(S: np.ndarray, min_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Covariances [N, 3, 3] -> scales [N, 3] (std devs) and quaternions [N, 4] (w first)."""
    w, V = np.linalg.eigh(S)
    w = np.maximum(w, min_scale**2)
    det = np.linalg.det(V)
    V[det < 0, :, 0] *= -1  # a proper rotation
    return np.sqrt(w), quat_wxyz_from_matrix(V)


def _normals_from_cov(S: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """The axis of least spread of each covariance [N, 3, 3], signed to agree with ``hint`` [N, 3]."""
    _, V = np.linalg.eigh(S)
    n = V[:, :, 0]
    n = n * np.sign(np.sum(n * hint, axis=1, keepdims=True) + 1e-12)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def gaussians_from_clusters(obs: Observation, labels: np.ndarray, centres: np.ndarray, min_scale: float,
                            kf: int) -> GaussianMap:
    """One Gaussian per cluster of at least 3 points: the mean, covariance (+ min_scale^2 I), colour and normal
    of its points, and the feature of the member closest (cosine) to the members' average weighted by their
    Mahalanobis kernel exp(-d^2 / 2) (the first such member on a tie). Vectorised over clusters (segment sums
    over the points sorted by cluster)."""
    k = len(centres)
    order = np.argsort(labels, kind="stable")
    lab = labels[order]
    cnt = np.bincount(lab, minlength=k)
    keep = cnt >= 3
    if not keep.any():
        return None
    o = order[keep[lab]]                         # the kept clusters' points, cluster by cluster
    g = (np.cumsum(keep) - 1)[labels[o]]         # their cluster's row among the kept ones (ascending)
    n_j = cnt[keep]
    starts = np.concatenate([[0], np.cumsum(n_j)[:-1]])
    seg = lambda a: np.add.reduceat(a, starts, axis=0)  # noqa: E731  (per-cluster sums; no segment is empty)
    P = obs.pts[o]
    means = seg(P) / n_j[:, None]
    D = P - means[g]
    covs = seg(D[:, :, None] * D[:, None, :]) / n_j[:, None, None] + np.eye(3) * min_scale**2
    colors = seg(obs.colors[o]) / n_j[:, None]
    nsum = seg(obs.normals[o])
    normals = nsum / np.maximum(np.linalg.norm(nsum, axis=1, keepdims=True), 1e-12)
    feats = None
    if obs.feats is not None:  # the feature rule: Mahalanobis kernel weights of the members, the choice compiled
        wk = np.exp(-0.5 * np.einsum("ni,nij,nj->n", D, np.linalg.inv(covs)[g], D))
        pos = load().feature_choice(_t(obs.feats, np.float32), _t(o, np.int64), _t(wk, np.float64), _t(starts, np.int64),
                                    _t(n_j, np.int64)).numpy()
        feats = obs.feats[o[pos]]
    scales, quats = _cov_to_scale_rot(covs, min_scale)
    normals = _normals_from_cov(covs, normals)
    gm = GaussianMap.create(
        torch.tensor(means, dtype=torch.float32), scales=torch.tensor(scales, dtype=torch.float32),
        rotations=torch.tensor(quats, dtype=torch.float32), colors=torch.tensor(colors, dtype=torch.float32),
        opacities=torch.full((len(means),), 0.95), normals=torch.tensor(normals, dtype=torch.float32),
        features=torch.tensor(np.asarray(feats), dtype=torch.float32) if feats is not None else None, kf_birth=kf)
    gm.weight += torch.tensor(n_j, dtype=torch.float32)
    gm.n_obs += 1
    return gm


def em_step(gm: GaussianMap, obs: Observation, params: EMParams) -> tuple[GaussianMap, np.ndarray, dict]:
    """One E-step and online M-step of the observation (world frame) against the map.

    Returns the updated map, a mask of the points no Gaussian explains (candidates for new Gaussians),
    and statistics.
    """
    n = len(obs)
    if n == 0 or len(gm) == 0:
        return gm, np.ones(n, bool), {"fused": 0}
    from slam_core.geometry.rotations import matrix_from_quat_wxyz as quat_to_rotmat

    mu = gm.means.double().numpy()
    k = min(params.em_knn, len(gm))
    nn = nearest(mu, obs.pts, k)  # queries are independent: any thread count, same result
    # only the candidates' rows are read (and only the touched ones written back): no whole-map copies
    seen = np.zeros(len(gm), bool)
    seen[nn.ravel()] = True
    cand = np.flatnonzero(seen)                              # np.unique(nn) without the sort
    at = (np.cumsum(seen) - 1)[nn]                           # nn as positions in cand
    Rg = quat_to_rotmat(gm.rotations[torch.from_numpy(cand)].double()).numpy()  # Sigma_j = R_j diag(s_j^2) R_j^T
    lam, nrm = gm.rows(cand, "scales", "normals")
    lam = lam ** 2
    z = obs.z if obs.z is not None else np.ones(n)
    sig2 = (params.point_sigma_rel * z) ** 2 + params.min_scale**2  # measurement noise grows with depth
    # per pair (compiled, csrc/monoem_cpu.cpp): the Mahalanobis distance under (Sigma_j + sigma_i^2 I), in
    # Sigma_j's eigenbasis d^2 = sum_c (R_j^T d)_c^2 / (s_jc^2 + sigma_i^2); the normals' cosine; and the
    # features' cosine where both gates pass (the only pairs whose score reads it)
    use_feats = obs.feats is not None and gm.features is not None
    f64 = lambda a: _t(a, np.float64)  # noqa: E731
    empty = torch.empty(0, dtype=torch.float32)
    cos_gate = float(np.cos(np.radians(params.gate_normal_deg)))
    ext = load()
    pts_t, mu_t = f64(obs.pts), f64(mu)
    nn_t = _t(nn, np.int64)
    d2, ncos, fcos = (t.numpy() for t in ext.em_pairs(
        pts_t, f64(obs.normals), f64(sig2), nn_t, _t(at, np.int64), mu_t,
        f64(Rg), f64(lam), f64(nrm), _t(obs.feats, np.float32) if use_feats else empty,
        gm.features.detach().float().contiguous() if use_feats else empty, float(params.gate_chi2), cos_gate))
    gate = (d2 < params.gate_chi2) & (ncos > cos_gate)
    score = -0.5 * d2 + params.w_normal * ncos
    if use_feats:
        score = score + params.w_feature * fcos
    score = np.where(gate, score, -np.inf)
    best = row_max(score)
    has = np.isfinite(best)
    # responsibilities: a softmax per point over its gated candidates; a point with none keeps zeros (exp(-inf)),
    # its sum replaced by 1 (the rows with candidates are computed as on their own: no masked copies)
    r = np.exp(score - np.where(has, best, 0.0)[:, None])
    r /= np.where(has, r.sum(1), 1.0)[:, None]
    # quality: how well the best candidate explains the point (1 at the mean, exp(-d2/2) falling)
    q = np.where(has, np.exp(-0.5 * row_min(np.where(gate, d2, np.inf))), 0.0)
    fuse = has & (q >= params.min_quality)
    unexplained = ~has
    # the weighted sums per Gaussian over the fused points' pairs, w = r conf (compiled, csrc/monoem_cpu.cpp: the
    # np.bincount scatters of every sum in one pass, to the bit)
    m = len(gm)
    sums = ext.em_accumulate(pts_t, f64(obs.colors), f64(obs.normals), f64(obs.conf),
                             _t(fuse), nn_t, f64(r), mu_t).numpy()
    R = sums[:, 0]
    touched = R > 1e-9
    if not touched.any():
        return gm, unexplained, {"fused": 0}
    xbar = sums[touched, 1:4] / R[touched, None]
    # scatter of the assigned points around the current mean (tangential isotropy comes from it)
    Sx = sums[:, 4:10][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(m, 3, 3)
    Sx = Sx[touched] / R[touched, None, None]
    rows_t = np.nonzero(touched)[0]
    at_t = np.searchsorted(cand, rows_t)                     # touched rows are candidates
    S_t = np.einsum("nij,nj,nkj->nik", Rg[at_t], lam[at_t], Rg[at_t])
    n_t = nrm[at_t]
    # isotropy: ratio of the two tangential eigenvalues of the support (1 = evenly spread around the mean)
    Pt = np.eye(3) - n_t[:, :, None] * n_t[:, None, :]
    St = Pt @ Sx @ Pt
    ev = np.linalg.eigvalsh(St)[:, 1:]  # the two non-zero (tangential) eigenvalues
    iso = np.clip(ev[:, 0] / np.maximum(ev[:, 1], 1e-12), 0, 1)
    col_t, Nj = gm.rows(rows_t, "colors", "weight")
    eta = np.clip(iso * R[touched] / (Nj + R[touched]), params.eta_min, params.eta_max)
    new_mu = (1 - eta)[:, None] * mu[touched] + eta[:, None] * xbar
    Dn = xbar - mu[touched]
    Sc = Sx - np.einsum("ni,nj->nij", Dn, Dn)  # scatter around xbar
    new_S = (1 - eta)[:, None, None] * S_t + eta[:, None, None] * (Sc + params.min_scale**2 * np.eye(3))
    cbar = sums[touched, 10:13] / R[touched, None]
    nbar = sums[touched, 13:16] / R[touched, None]
    new_c = (1 - eta)[:, None] * col_t + eta[:, None] * cbar
    new_n = (1 - eta)[:, None] * n_t + eta[:, None] * nbar
    new_n = _normals_from_cov(new_S, new_n)  # the flat axis of the updated covariance
    scales, quats = _cov_to_scale_rot(new_S, params.min_scale)
    gm.update_rows(rows_t, means=new_mu, scales=scales, rotations=quats, colors=np.clip(new_c, 0, 1), normals=new_n,
                   add={"weight": R[touched], "n_obs": 1})
    return gm, unexplained, {"fused": int(fuse.sum()), "unexplained": int(unexplained.sum()),
                             "suppressed": int((has & ~fuse).sum()), "updated": int(touched.sum()),
                             "mean_eta": float(eta.mean())}


def voxel_clusters(pts: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Labels grouping points by voxel, and the voxel centroids."""
    keys = np.floor(pts / voxel).astype(np.int64)
    _, labels = np.unique(keys, axis=0, return_inverse=True)
    labels = labels.ravel()
    k = labels.max() + 1 if len(labels) else 0
    cnt = np.bincount(labels, minlength=k)
    cen = np.stack([np.bincount(labels, pts[:, c], minlength=k) for c in range(3)], 1) / np.maximum(cnt, 1)[:, None]
    return labels, cen


def raster_refine(gm: GaussianMap, obs: Observation, unexplained: np.ndarray, camera, T_world_cam: np.ndarray,
                  params: RasterRefineParams, kf: int) -> tuple[GaussianMap, dict]:
    """Image-space step for the points EM left unexplained: render the map from the current pose;
    where the map has no opacity the points make new Gaussians (voxel clusters); where it has, each
    point merges into up to k of the pixel's top contributors that pass a 2D Mahalanobis test and
    depth ordering, with a confidence weight; points failing both become new Gaussians too."""
    cand = obs.select(unexplained)
    stats = {"new": 0, "merged": 0}
    if len(cand) == 0:
        return gm, stats
    T = torch.from_numpy(T_world_cam).float()
    if len(gm):
        u = np.clip(np.round(cand.uv[:, 0]).astype(int), 0, camera.width - 1)
        v = np.clip(np.round(cand.uv[:, 1]).astype(int), 0, camera.height - 1)
        need = np.zeros((camera.height, camera.width), bool)
        need[v, u] = True  # only the candidates' pixels are read: the rasterizer composites only those
        out = gm.render(camera, T, topk=params.merge_k, pixels=torch.from_numpy(need))
        alpha = out.alpha.numpy()[v, u]
        covered = alpha >= params.coverage_alpha
        merged = np.zeros(len(cand), bool)
        if covered.any():
            ids = out.topk_ids.numpy()[v[covered], u[covered]]          # [M, k]
            m2d = out.projected.means2d.detach().numpy()
            con = out.projected.conics.detach().numpy()
            zg = out.projected.depths.detach().numpy()
            safe = np.maximum(ids, 0)
            # a frustum-culled render's projected rows are out.index's Gaussians (ids are the map's)
            pos = safe if out.index is None else np.searchsorted(out.index.numpy(), safe)
            m2d, con, zg = m2d[pos], con[pos], zg[pos]
            uv = cand.uv[covered]
            zp = cand.z[covered] if cand.z is not None else np.linalg.norm(cand.pts[covered] - T_world_cam[:3, 3], axis=1)
            ok = ids >= 0
            du = uv[:, None, 0] - m2d[..., 0]    # m2d, con, zg: [M, k], those of each pixel's contributors
            dv = uv[:, None, 1] - m2d[..., 1]
            d2 = con[..., 0] * du * du + 2 * con[..., 1] * du * dv + con[..., 2] * dv * dv
            dz = np.abs(zp[:, None] - zg)
            passed = ok & (d2 < params.merge_chi2_2d) & (dz < params.merge_depth_rel * zp[:, None] + params.min_scale)
            rows = np.nonzero(passed.any(1))[0]
            if len(rows):
                cov_idx = np.nonzero(covered)[0]
                P = cand.pts[cov_idx[rows]]
                conf = cand.conf[cov_idx[rows]]
                g_ids = np.where(passed[rows], ids[rows], -1)
                # per Gaussian, the sums over (contributor column, point) in that order: np.add.at's order column
                # by column, as one bincount each (the same sequential float64 sums)
                C = cand.colors[cov_idx[rows]]
                sel = [g_ids[:, c] >= 0 for c in range(g_ids.shape[1])]
                gi = np.concatenate([g_ids[m, c] for c, m in enumerate(sel)])
                w = np.concatenate([conf[m] for m in sel]).astype(np.float64)
                wx = np.concatenate([conf[m, None] * P[m] for m in sel])
                wc = np.concatenate([conf[m, None] * C[m] for m in sel])
                acc = lambda v: np.bincount(gi, v, minlength=len(gm))  # noqa: E731
                acc_w = acc(w)
                acc_x = np.stack([acc(wx[:, a]) for a in range(3)], 1)
                acc_c = np.stack([acc(wc[:, a]) for a in range(3)], 1)
                t = acc_w > 0
                ti = np.nonzero(t)[0]
                mu, col, Wn = gm.rows(ti, "means", "colors", "weight")  # only the rows merged into
                eta = np.clip(acc_w[t] / (Wn + acc_w[t]), params.eta_min, params.eta_max)
                mu = (1 - eta)[:, None] * mu + eta[:, None] * (acc_x[t] / acc_w[t, None])
                col = (1 - eta)[:, None] * col + eta[:, None] * (acc_c[t] / acc_w[t, None])
                gm.update_rows(ti, means=mu, colors=np.clip(col, 0, 1), add={"weight": acc_w[t]})
                merged[cov_idx[rows]] = True
                stats["merged"] = int(len(rows))
        new_mask = ~merged
    else:
        new_mask = np.ones(len(cand), bool)
    newp = cand.select(new_mask)
    if len(newp) >= 3:
        labels, cen = voxel_clusters(newp.pts, params.new_voxel)
        add = gaussians_from_clusters(newp, labels, cen, params.min_scale, kf)
        if add is not None:
            if gm.features is None and add.features is not None:
                add.features = None
            if gm.features is not None and add.features is None:
                raise ValueError("map has features, new points have none")
            gm = gm.concat(add) if len(gm) else add
            stats["new"] = len(add)
    return gm, stats
