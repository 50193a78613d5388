// MonoEM-GS' per-frame point kernels on the CPU (slam_core/monoem): the robust Sim(3)'s moments and
// trimming (the coarse alignment, pipeline._robust_sim3), the E-step's per-pair terms and the M-step's sums
// (gmm.em_step) and the bilinear feature sampling of the observation points (features.FeatureMap.sample).
// The same formulas as the NumPy code they replaced (docs/monoem.md); each result is computed in a fixed
// order (serial sums, or per-point work in parallel with no cross-point reduction), so it is bitwise
// independent of the thread count. The rounding differs from NumPy's (its pairwise sums and einsum's
// vectorised inner loops), which is why their adoption was judged on the indoor suite.
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

// The argument check of the per-point kernels (here and in prior_cpu.cpp, which declares it).
void check_cpu(const torch::Tensor& t, const char* name, at::ScalarType type, int64_t dim) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == type && t.is_contiguous() && t.dim() == dim, name,
              " must be a contiguous CPU ", c10::toString(type), " tensor with ", dim, " dimensions");
}

namespace {

// sum of a[i]^2 in float32, grouped as NumPy's pairwise summation groups a contiguous reduction
// (np.linalg.norm's): eight running sums up to blocks of 128, halves (multiples of 8) above, so the
// norm - and the sampled features - are NumPy's to the bit.
float pairwise_sq_sum(const float* a, int64_t n) {
  if (n < 8) {
    float r = 0.f;
    for (int64_t i = 0; i < n; ++i) r += a[i] * a[i];
    return r;
  }
  if (n <= 128) {
    float r[8];
    for (int l = 0; l < 8; ++l) r[l] = a[l] * a[l];
    int64_t i = 8;
    for (; i < n - (n % 8); i += 8)
      for (int l = 0; l < 8; ++l) r[l] += a[i + l] * a[i + l];
    float res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; ++i) res += a[i] * a[i];
    return res;
  }
  int64_t n2 = n / 2;
  n2 -= n2 % 8;
  return pairwise_sq_sum(a, n2) + pairwise_sq_sum(a + n2, n - n2);
}

}  // namespace

// Umeyama's moments of the pairs src[i] -> dst[i] with keep[i]: [count, mean_src (3), mean_dst (3),
// cov (9, row-major: sum (dst - mean_dst)(src - mean_src)^T / count), var_src (sum |src - mean_src|^2 / count)].
// Two passes (the means first), as the NumPy code centred the points before summing.
torch::Tensor sim3_moments(torch::Tensor src, torch::Tensor dst, torch::Tensor keep) {
  check_cpu(src, "src", torch::kFloat64, 2);
  check_cpu(dst, "dst", torch::kFloat64, 2);
  check_cpu(keep, "keep", torch::kBool, 1);
  const int64_t n = src.size(0);
  TORCH_CHECK(src.size(1) == 3 && dst.size(0) == n && dst.size(1) == 3 && keep.size(0) == n,
              "sim3_moments: src, dst [N, 3] and keep [N]");
  const double* S = src.data_ptr<double>();
  const double* D = dst.data_ptr<double>();
  const bool* K = keep.data_ptr<bool>();
  double cnt = 0, ms[3] = {0, 0, 0}, md[3] = {0, 0, 0};
  for (int64_t i = 0; i < n; ++i) {
    if (!K[i]) continue;
    cnt += 1;
    for (int a = 0; a < 3; ++a) {
      TORCH_CHECK(std::isfinite(S[3 * i + a]) && std::isfinite(D[3 * i + a]), "sim3_moments: a non-finite point pair (row ", i, ")");
      ms[a] += S[3 * i + a];
      md[a] += D[3 * i + a];
    }
  }
  auto out = torch::zeros({17}, torch::kFloat64);
  double* o = out.data_ptr<double>();
  o[0] = cnt;
  if (cnt == 0) return out;
  for (int a = 0; a < 3; ++a) {
    ms[a] /= cnt;
    md[a] /= cnt;
  }
  double cov[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0}, var = 0;
  for (int64_t i = 0; i < n; ++i) {
    if (!K[i]) continue;
    const double xs[3] = {S[3 * i] - ms[0], S[3 * i + 1] - ms[1], S[3 * i + 2] - ms[2]};
    const double xd[3] = {D[3 * i] - md[0], D[3 * i + 1] - md[1], D[3 * i + 2] - md[2]};
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) cov[3 * a + b] += xd[a] * xs[b];
    var += xs[0] * xs[0] + xs[1] * xs[1] + xs[2] * xs[2];
  }
  for (int a = 0; a < 3; ++a) {
    o[1 + a] = ms[a];
    o[4 + a] = md[a];
  }
  for (int j = 0; j < 9; ++j) o[7 + j] = cov[j] / cnt;
  o[16] = var / cnt;
  return out;
}

// The pairs whose residual |s R src + t - dst| is at most the q-th percentile of all N residuals (NumPy's
// default "linear" percentile: the order statistics at floor / ceil of (N - 1) q / 100, interpolated).
// A = s R [3, 3] row-major, t [3]. Returns keep [N] (bool).
torch::Tensor sim3_trim(torch::Tensor src, torch::Tensor dst, torch::Tensor A, torch::Tensor t, double q) {
  check_cpu(src, "src", torch::kFloat64, 2);
  check_cpu(dst, "dst", torch::kFloat64, 2);
  check_cpu(A, "A", torch::kFloat64, 2);
  check_cpu(t, "t", torch::kFloat64, 1);
  const int64_t n = src.size(0);
  TORCH_CHECK(n > 0 && src.size(1) == 3 && dst.size(0) == n && dst.size(1) == 3 && A.size(0) == 3 &&
                  A.size(1) == 3 && t.size(0) == 3 && q >= 0 && q <= 100,
              "sim3_trim: src, dst [N > 0, 3], A [3, 3], t [3], q in [0, 100]");
  const double* S = src.data_ptr<double>();
  const double* D = dst.data_ptr<double>();
  const double* M = A.data_ptr<double>();
  const double* T = t.data_ptr<double>();
  std::vector<double> r(n);
  for (int64_t i = 0; i < n; ++i) {  // serial: ~25k residuals are less work than an OpenMP region's wake-up on a busy machine
    double e2 = 0;
    for (int a = 0; a < 3; ++a) {
      const double e = M[3 * a] * S[3 * i] + M[3 * a + 1] * S[3 * i + 1] + M[3 * a + 2] * S[3 * i + 2] + T[a] - D[3 * i + a];
      e2 += e * e;
    }
    r[i] = std::sqrt(e2);
  }
  for (int64_t i = 0; i < n; ++i)  // a NaN would leave the order statistics undefined: refused, never a silent trim
    TORCH_CHECK(std::isfinite(r[i]), "sim3_trim: a non-finite point pair (row ", i, ")");
  std::vector<double> sorted(r);
  const double h = (n - 1) * (q / 100.0);
  const int64_t lo = static_cast<int64_t>(std::floor(h));
  const int64_t hi = std::min<int64_t>(lo + 1, n - 1);
  std::nth_element(sorted.begin(), sorted.begin() + lo, sorted.end());
  const double a = sorted[lo];
  const double b = hi == lo ? a : *std::min_element(sorted.begin() + lo + 1, sorted.end());
  const double f = h - lo;
  const double thr = f >= 0.5 ? b - (b - a) * (1 - f) : a + (b - a) * f;  // NumPy's _lerp
  auto keep = torch::empty({n}, torch::kBool);
  bool* K = keep.data_ptr<bool>();
  for (int64_t i = 0; i < n; ++i) K[i] = r[i] <= thr;
  return keep;
}

// The E-step's terms for every (point i, candidate c) pair, nn[i, c] a Gaussian's row in the map and at[i, c]
// its row in the candidate arrays:
//   d2[i, c]   = sum_a ((R_j^T (x_i - mu_j))_a)^2 / (lam_ja + sig2_i)   (Mahalanobis, Sigma_j + sig2_i I)
//   ncos[i, c] = n_i . n_j
//   fcos[i, c] = f_i . F_j (float32) for pairs with d2 < gate_chi2 and ncos > cos_gate, else 0; only where
//                features are given (feats_obs [N, D], feats_map [M, D]; empty tensors: no features).
// pts, nrm_obs [N, 3], sig2 [N]; mu [M, 3] (the map's means); rot [C, 3, 3], lam [C, 3], nrm [C, 3] (candidates).
std::vector<torch::Tensor> em_pairs(torch::Tensor pts, torch::Tensor nrm_obs, torch::Tensor sig2, torch::Tensor nn,
                                    torch::Tensor at, torch::Tensor mu, torch::Tensor rot, torch::Tensor lam,
                                    torch::Tensor nrm, torch::Tensor feats_obs, torch::Tensor feats_map,
                                    double gate_chi2, double cos_gate) {
  check_cpu(pts, "pts", torch::kFloat64, 2);
  check_cpu(nrm_obs, "nrm_obs", torch::kFloat64, 2);
  check_cpu(sig2, "sig2", torch::kFloat64, 1);
  check_cpu(nn, "nn", torch::kInt64, 2);
  check_cpu(at, "at", torch::kInt64, 2);
  check_cpu(mu, "mu", torch::kFloat64, 2);
  check_cpu(rot, "rot", torch::kFloat64, 3);
  check_cpu(lam, "lam", torch::kFloat64, 2);
  check_cpu(nrm, "nrm", torch::kFloat64, 2);
  const int64_t n = pts.size(0), k = nn.size(1), m = mu.size(0), c = rot.size(0);
  TORCH_CHECK(pts.size(1) == 3 && nrm_obs.size(0) == n && sig2.size(0) == n && nn.size(0) == n && at.size(0) == n &&
                  at.size(1) == k && mu.size(1) == 3 && rot.size(1) == 3 && rot.size(2) == 3 && lam.size(0) == c &&
                  nrm.size(0) == c,
              "em_pairs: mismatched shapes");
  const bool feats = feats_obs.numel() > 0;
  int64_t dim = 0;
  if (feats) {
    check_cpu(feats_obs, "feats_obs", torch::kFloat32, 2);
    check_cpu(feats_map, "feats_map", torch::kFloat32, 2);
    dim = feats_obs.size(1);
    TORCH_CHECK(feats_obs.size(0) == n && feats_map.size(0) == m && feats_map.size(1) == dim,
                "em_pairs: features [N, D] and [M, D]");
  }
  const double* P = pts.data_ptr<double>();
  const double* NO = nrm_obs.data_ptr<double>();
  const double* S2 = sig2.data_ptr<double>();
  const int64_t* NN = nn.data_ptr<int64_t>();
  const int64_t* AT = at.data_ptr<int64_t>();
  const double* MU = mu.data_ptr<double>();
  const double* R = rot.data_ptr<double>();
  const double* L = lam.data_ptr<double>();
  const double* NR = nrm.data_ptr<double>();
  const float* FO = feats ? feats_obs.data_ptr<float>() : nullptr;
  const float* FM = feats ? feats_map.data_ptr<float>() : nullptr;
  auto d2_t = torch::empty({n, k}, torch::kFloat64);
  auto ncos_t = torch::empty({n, k}, torch::kFloat64);
  auto fcos_t = torch::zeros({n, k}, torch::kFloat32);
  double* D2 = d2_t.data_ptr<double>();
  double* NC = ncos_t.data_ptr<double>();
  float* FC = fcos_t.data_ptr<float>();
  for (int64_t i = 0; i < n * k; ++i)  // checked here: no exception may leave the parallel loop
    TORCH_CHECK(NN[i] >= 0 && NN[i] < m && AT[i] >= 0 && AT[i] < c, "em_pairs: index out of range");
#pragma omp parallel for schedule(static, 256)
  for (int64_t i = 0; i < n; ++i) {
    for (int64_t q = 0; q < k; ++q) {
      const int64_t j = NN[i * k + q], a = AT[i * k + q];
      const double d[3] = {P[3 * i] - MU[3 * j], P[3 * i + 1] - MU[3 * j + 1], P[3 * i + 2] - MU[3 * j + 2]};
      const double* Rj = R + 9 * a;
      double dist = 0;
      for (int e = 0; e < 3; ++e) {  // (R^T d)_e = sum_r R[r, e] d[r]
        const double v = Rj[e] * d[0] + Rj[3 + e] * d[1] + Rj[6 + e] * d[2];
        dist += v * v / (L[3 * a + e] + S2[i]);
      }
      const double nc = NO[3 * i] * NR[3 * a] + NO[3 * i + 1] * NR[3 * a + 1] + NO[3 * i + 2] * NR[3 * a + 2];
      D2[i * k + q] = dist;
      NC[i * k + q] = nc;
      if (feats && dist < gate_chi2 && nc > cos_gate) {
        const float* fo = FO + i * dim;
        const float* fm = FM + j * dim;
        float acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};  // eight running sums (they vectorise), added in a fixed order
        int64_t e = 0;
        for (; e + 8 <= dim; e += 8)
          for (int l = 0; l < 8; ++l) acc[l] += fo[e + l] * fm[e + l];
        float s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
        for (; e < dim; ++e) s += fo[e] * fm[e];
        FC[i * k + q] = s;
      }
    }
  }
  return {d2_t, ncos_t, fcos_t};
}

// Bilinear features at pixels uv [N, 2] (float64) from a grid [h, w, D] (float32) of cell centres
// u = offset + stride * j, v = offset + stride * i, each row re-normalised: FeatureMap.sample's formulas
// and its float32 operations in its order (the corner weights from float64 fractions, clamped to the grid;
// the norm summed as NumPy sums it), so the result is the NumPy code's bit for bit; parallel over points.
torch::Tensor feature_sample(torch::Tensor grid, torch::Tensor uv, double stride, double offset) {
  check_cpu(grid, "grid", torch::kFloat32, 3);
  check_cpu(uv, "uv", torch::kFloat64, 2);
  TORCH_CHECK(uv.size(1) == 2 && stride > 0, "feature_sample: uv [N, 2], stride > 0");
  const int64_t h = grid.size(0), w = grid.size(1), dim = grid.size(2), n = uv.size(0);
  TORCH_CHECK(h > 0 && w > 0, "feature_sample: an empty grid");
  const float* G = grid.data_ptr<float>();
  const double* UV = uv.data_ptr<double>();
  for (int64_t i = 0; i < 2 * n; ++i)  // checked here: no exception may leave the parallel loop
    TORCH_CHECK(std::isfinite(UV[i]), "feature_sample: a non-finite pixel coordinate (row ", i / 2, ")");
  auto out = torch::empty({n, dim}, torch::kFloat32);
  float* O = out.data_ptr<float>();
#pragma omp parallel for schedule(static, 64)
  for (int64_t i = 0; i < n; ++i) {
    const double x = std::min(std::max((UV[2 * i] - offset) / stride, 0.0), double(w - 1));
    const double y = std::min(std::max((UV[2 * i + 1] - offset) / stride, 0.0), double(h - 1));
    const int64_t x0 = std::min<int64_t>(int64_t(std::floor(x)), w > 1 ? w - 2 : 0);
    const int64_t y0 = std::min<int64_t>(int64_t(std::floor(y)), h > 1 ? h - 2 : 0);
    const int64_t x1 = std::min<int64_t>(x0 + 1, w - 1), y1 = std::min<int64_t>(y0 + 1, h - 1);
    const float a = float(x - x0), b = float(y - y0);
    const float w00 = (1 - a) * (1 - b), w01 = a * (1 - b), w10 = (1 - a) * b, w11 = a * b;
    const float* g00 = G + (y0 * w + x0) * dim;
    const float* g01 = G + (y0 * w + x1) * dim;
    const float* g10 = G + (y1 * w + x0) * dim;
    const float* g11 = G + (y1 * w + x1) * dim;
    float* o = O + i * dim;
    for (int64_t e = 0; e < dim; ++e) o[e] = ((g00[e] * w00 + g01[e] * w01) + g10[e] * w10) + g11[e] * w11;
    const float s2 = pairwise_sq_sum(o, dim);
    const float norm = std::max(std::sqrt(s2), 1e-12f);
    for (int64_t f = 0; f < dim; ++f) o[f] /= norm;
  }
  return out;
}

// The online M-step's weighted sums per Gaussian over the fused points' pairs, w = r[i, c] conf[i] for
// every point i with fuse[i] and its candidates c (Gaussian nn[i, c]), in point then candidate order, each
// product formed as gmm.em_step's NumPy code forms it, so every sum is np.bincount's to the bit:
//   [R, sum w x (3), sum w (x - mu_j)_a (x - mu_j)_b (6: xx xy xz yy yz zz), sum w colour (3), sum w n (3)].
// Returns [M, 16] (float64); serial (a scatter: a fixed order without per-thread copies of the map).
torch::Tensor em_accumulate(torch::Tensor pts, torch::Tensor colors, torch::Tensor normals, torch::Tensor conf,
                            torch::Tensor fuse, torch::Tensor nn, torch::Tensor r, torch::Tensor mu) {
  check_cpu(pts, "pts", torch::kFloat64, 2);
  check_cpu(colors, "colors", torch::kFloat64, 2);
  check_cpu(normals, "normals", torch::kFloat64, 2);
  check_cpu(conf, "conf", torch::kFloat64, 1);
  check_cpu(fuse, "fuse", torch::kBool, 1);
  check_cpu(nn, "nn", torch::kInt64, 2);
  check_cpu(r, "r", torch::kFloat64, 2);
  check_cpu(mu, "mu", torch::kFloat64, 2);
  const int64_t n = pts.size(0), k = nn.size(1), m = mu.size(0);
  TORCH_CHECK(pts.size(1) == 3 && colors.size(0) == n && normals.size(0) == n && conf.size(0) == n &&
                  fuse.size(0) == n && nn.size(0) == n && r.size(0) == n && r.size(1) == k && mu.size(1) == 3,
              "em_accumulate: mismatched shapes");
  const double* P = pts.data_ptr<double>();
  const double* C = colors.data_ptr<double>();
  const double* N = normals.data_ptr<double>();
  const double* Q = conf.data_ptr<double>();
  const bool* F = fuse.data_ptr<bool>();
  const int64_t* NN = nn.data_ptr<int64_t>();
  const double* W = r.data_ptr<double>();
  const double* MU = mu.data_ptr<double>();
  auto out = torch::zeros({m, 16}, torch::kFloat64);
  double* O = out.data_ptr<double>();
  static const int AB[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
  for (int64_t i = 0; i < n; ++i) {
    if (!F[i]) continue;
    for (int64_t c = 0; c < k; ++c) {
      const int64_t j = NN[i * k + c];
      TORCH_CHECK(j >= 0 && j < m, "em_accumulate: index out of range");
      const double w = W[i * k + c] * Q[i];
      double* o = O + 16 * j;
      const double dx[3] = {P[3 * i] - MU[3 * j], P[3 * i + 1] - MU[3 * j + 1], P[3 * i + 2] - MU[3 * j + 2]};
      o[0] += w;
      for (int a = 0; a < 3; ++a) o[1 + a] += w * P[3 * i + a];
      for (int e = 0; e < 6; ++e) o[4 + e] += w * dx[AB[e][0]] * dx[AB[e][1]];
      for (int a = 0; a < 3; ++a) o[10 + a] += w * C[3 * i + a];
      for (int a = 0; a < 3; ++a) o[13 + a] += w * N[3 * i + a];
    }
  }
  return out;
}

// The feature rule of gmm.gaussians_from_clusters: per cluster (members rows[starts[c] ... + counts[c]) of
// feats, the points sorted by cluster), the member whose feature is closest (largest dot product) to the
// members' average weighted by wk (their Mahalanobis kernels), the first such member on a tie; returns
// each cluster's chosen position in rows. The average is not normalised (a positive factor leaves the
// choice unchanged); the sums are float64 in member order, where NumPy used reduceat and einsum, so the
// choice is NumPy's except where two members' scores agree to rounding (tests/test_monoem.py compares).
torch::Tensor feature_choice(torch::Tensor feats, torch::Tensor rows, torch::Tensor wk, torch::Tensor starts,
                             torch::Tensor counts) {
  check_cpu(feats, "feats", torch::kFloat32, 2);
  check_cpu(rows, "rows", torch::kInt64, 1);
  check_cpu(wk, "wk", torch::kFloat64, 1);
  check_cpu(starts, "starts", torch::kInt64, 1);
  check_cpu(counts, "counts", torch::kInt64, 1);
  const int64_t n = rows.size(0), nf = feats.size(0), dim = feats.size(1), k = starts.size(0);
  TORCH_CHECK(wk.size(0) == n && counts.size(0) == k, "feature_choice: rows / wk and starts / counts differ in length");
  const float* F = feats.data_ptr<float>();
  const int64_t* R = rows.data_ptr<int64_t>();
  const double* W = wk.data_ptr<double>();
  const int64_t* S = starts.data_ptr<int64_t>();
  const int64_t* C = counts.data_ptr<int64_t>();
  for (int64_t c = 0; c < k; ++c)
    TORCH_CHECK(C[c] > 0 && S[c] >= 0 && S[c] + C[c] <= n, "feature_choice: cluster ", c, " lies outside rows");
  for (int64_t i = 0; i < n; ++i) TORCH_CHECK(R[i] >= 0 && R[i] < nf, "feature_choice: row out of range");
  auto out = torch::empty({k}, torch::kInt64);
  int64_t* O = out.data_ptr<int64_t>();
#pragma omp parallel
  {
    std::vector<double> avg(dim);
#pragma omp for schedule(dynamic, 4)
    for (int64_t c = 0; c < k; ++c) {
      std::fill(avg.begin(), avg.end(), 0.0);
      for (int64_t i = S[c]; i < S[c] + C[c]; ++i) {
        const float* f = F + R[i] * dim;
        const double w = W[i];
        for (int64_t d = 0; d < dim; ++d) avg[d] += w * (double)f[d];
      }
      int64_t best = S[c];
      double best_s = -std::numeric_limits<double>::infinity();
      for (int64_t i = S[c]; i < S[c] + C[c]; ++i) {
        const float* f = F + R[i] * dim;
        double sc = 0.0;
        for (int64_t d = 0; d < dim; ++d) sc += (double)f[d] * avg[d];
        if (sc > best_s) { best_s = sc; best = i; }
      }
      O[c] = best;
    }
  }
  return out;
}

void register_monoem(pybind11::module& mod) {
  mod.def("sim3_moments", &sim3_moments, "Umeyama's moments of the kept point pairs");
  mod.def("sim3_trim", &sim3_trim, "the pairs within the q-th percentile of the Sim(3) residuals");
  mod.def("em_pairs", &em_pairs, "MonoEM-GS' E-step terms per (point, candidate) pair");
  mod.def("em_accumulate", &em_accumulate, "the online M-step's weighted sums per Gaussian");
  mod.def("feature_sample", &feature_sample, "bilinear, re-normalised features at pixels");
  mod.def("feature_choice", &feature_choice, "each cluster's member nearest its kernel-weighted average feature");
}
