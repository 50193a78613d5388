// Coloured ICP (Park, Zhou & Koltun, "Colored Point Cloud Registration Revisited", ICCV 2017) on the CPU:
// one level of the coarse-to-fine scheme, the objective and the update as Open3D's legacy
// registration_colored_icp defines them (written from the paper and Open3D's documented behaviour):
//
//   target intensity gradient d_q per target point q (intensity = mean of RGB): least squares over
//     its (up to 29) nearest neighbours within 2 x max_dist, each projected onto q's tangent plane,
//     plus the constraint d_q . n_q = 0 weighted by the neighbour count (at least 3 neighbours);
//   residuals per correspondence (p transformed, q its nearest target point within max_dist):
//     r_G = sqrt(lambda) (p - q) . n_q,
//     r_C = sqrt(1 - lambda) (I_p - (I_q + d_q . (p' - q))),   p' = p projected onto q's tangent plane;
//   a Gauss-Newton step over the twist (omega, t), applied on the left as Rz Ry Rx and t;
//   stop when fitness and inlier RMSE both change by less than the criteria, or after max_iter.
//
// Nearest neighbours come from a uniform grid over the target's bounding box (cell = twice the search
// radius, so a query looks in at most 2 x 2 x 2 cells, read as runs of cells along x) instead of a
// KD-tree: exact within the radius, no tree to build. From the
// second iteration on, a point's search radius is its last correspondence's distance (the correspondence
// moves little between steps; every nearer point is inside it, so the result is the full search's), and
// the target gradients are made only for the points that become correspondences: the same values as
// making all of them first, at about two thirds of the searches.
//
// Determinism: the normal equations are summed per fixed block of 256 source points (in point order)
// and the blocks in block order, so the result is bitwise independent of the thread count and of
// OpenMP's schedule (Open3D's TBB reduction is not).
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <memory>
#include <numeric>
#include <utility>
#include <vector>

namespace {

constexpr int64_t BLOCK = 256;

void check_f64(const torch::Tensor& t, const char* name, int64_t cols) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == torch::kFloat64 && t.is_contiguous(), name,
              " must be a contiguous CPU float64 tensor");
  TORCH_CHECK(t.dim() == 2 && t.size(1) == cols, name, " must have ", cols, " columns");
}

inline uint64_t mix(uint64_t x) {  // splitmix64's finaliser
  x ^= x >> 30; x *= 0xbf58476d1ce4e5b9ULL;
  x ^= x >> 27; x *= 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// Points binned into cubic cells over their bounding box (x fastest, then y, then z), every cell's points in
// increasing index order and the cells in that flat order in memory: the cells of one (y, z) row are one
// contiguous run, so a query reads a run per row instead of looking cells up one by one. The cell is the size
// asked for, or larger where the box would need more than max(2^12, 16 n) cells (a sparse, wide cloud): the
// search stays exact either way, only slower.
class Grid {
 public:
  Grid(const double* pts, int64_t n, double cell) {
    double hi[3] = {0, 0, 0};
    for (int a = 0; a < 3; ++a) lo_[a] = hi[a] = n > 0 ? pts[a] : 0.0;
    for (int64_t i = 1; i < n; ++i)
      for (int a = 0; a < 3; ++a) {
        lo_[a] = std::min(lo_[a], pts[3 * i + a]);
        hi[a] = std::max(hi[a], pts[3 * i + a]);
      }
    const double cap = std::max(4096.0, 16.0 * (double)n);
    double h = cell;
    for (;;) {
      double cells = 1.0;
      for (int a = 0; a < 3; ++a) cells *= std::floor((hi[a] - lo_[a]) / h) + 1.0;
      if (cells <= cap) break;
      h *= 1.25;
    }
    inv_ = 1.0 / h;
    for (int a = 0; a < 3; ++a) n_[a] = (int64_t)std::floor((hi[a] - lo_[a]) * inv_) + 1;
    const int64_t cells = n_[0] * n_[1] * n_[2];
    std::vector<int64_t> cell_of(n);
    start_.assign(cells + 1, 0);
    for (int64_t i = 0; i < n; ++i) {
      int64_t c[3];
      for (int a = 0; a < 3; ++a) c[a] = std::min(n_[a] - 1, (int64_t)std::floor((pts[3 * i + a] - lo_[a]) * inv_));
      cell_of[i] = (c[2] * n_[1] + c[1]) * n_[0] + c[0];
      start_[cell_of[i] + 1]++;
    }
    for (int64_t c = 0; c < cells; ++c) start_[c + 1] += start_[c];
    std::vector<int32_t> fill(start_.begin(), start_.end() - 1);
    order_.resize(n);
    sorted_.resize(3 * n);
    for (int64_t i = 0; i < n; ++i) {  // index order: increasing within a cell
      const int32_t k = fill[cell_of[i]]++;
      order_[k] = (int32_t)i;
      for (int a = 0; a < 3; ++a) sorted_[3 * (int64_t)k + a] = pts[3 * i + a];
    }
  }

  // Calls f(j, squared distance) for every point j with |p_j - q| < r, in no particular order (the callers'
  // results do not depend on it: nearest with ties by index, neighbours sorted by (distance, index)).
  template <class F>
  void for_each_within(const double* q, double r, F&& f) const {
    int64_t lo[3], hi[3];
    for (int a = 0; a < 3; ++a) {  // the cells the ball touches, widened by a millionth of a cell for rounding
      const double c0 = std::floor((q[a] - r - lo_[a]) * inv_ - 1e-6), c1 = std::floor((q[a] + r - lo_[a]) * inv_ + 1e-6);
      if (!(c1 >= 0.0) || !(c0 <= (double)(n_[a] - 1))) return;  // outside the box (or not finite)
      lo[a] = c0 < 0.0 ? 0 : (int64_t)c0;
      hi[a] = c1 > (double)(n_[a] - 1) ? n_[a] - 1 : (int64_t)c1;
    }
    const double r2 = r * r;
    for (int64_t z = lo[2]; z <= hi[2]; ++z)
      for (int64_t y = lo[1]; y <= hi[1]; ++y) {
        const int64_t row = (z * n_[1] + y) * n_[0];
        const int32_t e = start_[row + hi[0] + 1];
        int32_t m = start_[row + lo[0]];
        for (const double* p = sorted_.data() + 3 * (int64_t)m; m < e; ++m, p += 3) {
          const double dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
          const double d2 = dx * dx + dy * dy + dz * dz;
          if (d2 < r2) f(order_[m], d2);
        }
      }
  }

 private:
  double lo_[3], inv_;
  int64_t n_[3];
  std::vector<int32_t> start_;  // [cells + 1]: cell c's points are sorted_[start_[c], start_[c + 1])
  std::vector<int32_t> order_;  // their indices
  std::vector<double> sorted_;
};

inline double intensity(const double* c) { return (c[0] + c[1] + c[2]) / 3.0; }

// Solves the symmetric positive definite n x n system A x = b (row-major A) by Cholesky; false when A is
// not positive definite (or not finite).
template <int n>
bool solve_spd(const double* A, const double* b, double* x) {
  double L[n * n] = {0};
  for (int i = 0; i < n; ++i)
    for (int j = 0; j <= i; ++j) {
      double s = A[i * n + j];
      for (int k = 0; k < j; ++k) s -= L[i * n + k] * L[j * n + k];
      if (i == j) {
        if (!(s > 1e-300) || !std::isfinite(s)) return false;
        L[i * n + i] = std::sqrt(s);
      } else {
        L[i * n + j] = s / L[j * n + j];
      }
    }
  double y[n];
  for (int i = 0; i < n; ++i) {
    double s = b[i];
    for (int k = 0; k < i; ++k) s -= L[i * n + k] * y[k];
    y[i] = s / L[i * n + i];
  }
  for (int i = n - 1; i >= 0; --i) {
    double s = y[i];
    for (int k = i + 1; k < n; ++k) s -= L[k * n + i] * x[k];
    x[i] = s / L[i * n + i];
  }
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(x[i])) return false;
  return true;
}

// The tangent-plane intensity gradient of a target point (zero where it has fewer than 3 neighbours), made
// on first use: a level reads only the gradients of the points that become correspondences (about two thirds
// of a submap), and a point's gradient is the same whenever it is made.
class ColorGradients {
 public:
  ColorGradients(const double* P, const double* N, const double* C, int64_t m, double radius, int max_nn)
      : P_(P), N_(N), C_(C), radius_(radius), max_nn_(max_nn), grid_(P, m, 2.0 * radius), G_(3 * m, 0.0), made_(m, 0) {}

  // Makes the gradients of the listed points not made yet (ids may repeat; -1: none).
  void make(const std::vector<int32_t>& ids) {
    todo_.clear();
    for (int32_t k : ids)
      if (k >= 0 && !made_[k]) {
        made_[k] = 1;
        todo_.push_back(k);
      }
    const int64_t t = (int64_t)todo_.size();
#pragma omp parallel
    {
      std::vector<std::pair<double, int32_t>> nb;
#pragma omp for schedule(static)
      for (int64_t i = 0; i < t; ++i) one(todo_[i], nb);
    }
  }

  const double* operator[](int32_t k) const { return G_.data() + 3 * (int64_t)k; }

 private:
  void one(int32_t k, std::vector<std::pair<double, int32_t>>& nb) {
    const double* P = P_;
    const double* N = N_;
    const double* C = C_;
    nb.clear();
    grid_.for_each_within(P + 3 * (int64_t)k, radius_, [&](int32_t j, double d2) {
      if (j != k) nb.emplace_back(d2, j);
    });
    const size_t keep = std::min(nb.size(), (size_t)(max_nn_ - 1));  // the point itself is one of max_nn
    if (keep < 3) return;
    // the keep nearest in ascending (distance, index): the order the sums below run in
    if (keep < nb.size()) std::nth_element(nb.begin(), nb.begin() + keep, nb.end());
    std::sort(nb.begin(), nb.begin() + keep);
    const double* vt = P + 3 * (int64_t)k;
    const double* nt = N + 3 * (int64_t)k;
    const double it = intensity(C + 3 * (int64_t)k);
    double A[9] = {0}, b[3] = {0};
    for (size_t i = 0; i < keep; ++i) {
      const double* va = P + 3 * (int64_t)nb[i].second;
      const double dn = (va[0] - vt[0]) * nt[0] + (va[1] - vt[1]) * nt[1] + (va[2] - vt[2]) * nt[2];
      const double a[3] = {va[0] - dn * nt[0] - vt[0], va[1] - dn * nt[1] - vt[1], va[2] - dn * nt[2] - vt[2]};
      const double di = intensity(C + 3 * (int64_t)nb[i].second) - it;
      for (int r = 0; r < 3; ++r) {
        b[r] += a[r] * di;
        for (int c = 0; c < 3; ++c) A[3 * r + c] += a[r] * a[c];
      }
    }
    const double w2 = (double)keep * (double)keep;  // the orthogonality row, weighted by the neighbour count
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) A[3 * r + c] += w2 * nt[r] * nt[c];
    double x[3];
    if (solve_spd<3>(A, b, x))
      for (int r = 0; r < 3; ++r) G_[3 * (int64_t)k + r] = x[r];
  }

  const double *P_, *N_, *C_;
  double radius_;
  int max_nn_;
  Grid grid_;
  std::vector<double> G_;
  std::vector<uint8_t> made_;
  std::vector<int32_t> todo_;
};

// Per block: the normal equations' upper triangle (21), J^T r (6), correspondences, squared distances.
struct BlockSums {
  double jtj[21];
  double jtr[6];
  double err2;
  int64_t count;
};

inline void add_row(BlockSums& s, const double* J, double r) {
  int u = 0;
  for (int i = 0; i < 6; ++i) {
    s.jtr[i] += J[i] * r;
    for (int j = i; j < 6; ++j) s.jtj[u++] += J[i] * J[j];
  }
}

}  // namespace

// One coloured-ICP level. Source points / colours [N, 3]; target points, unit normals, colours [M, 3];
// init [4, 4] (T_target_source). Returns (T [4, 4], fitness, inlier RMSE, correspondences, iterations):
// the last correspondence set's figures, as Open3D reports them (fitness = matched fraction of the
// source, RMSE over matched pairs' distances). Zero correspondences at any step: correspondences 0 and
// the transformation reached so far (the caller reports "no overlap").
std::vector<torch::Tensor> colored_icp_level(torch::Tensor src_pts, torch::Tensor src_col, torch::Tensor tgt_pts,
                                             torch::Tensor tgt_nrm, torch::Tensor tgt_col, torch::Tensor init,
                                             double max_dist, int64_t max_iter, double lambda_geometric,
                                             double rel_fitness, double rel_rmse) {
  check_f64(src_pts, "src_pts", 3);
  check_f64(src_col, "src_col", 3);
  check_f64(tgt_pts, "tgt_pts", 3);
  check_f64(tgt_nrm, "tgt_nrm", 3);
  check_f64(tgt_col, "tgt_col", 3);
  check_f64(init, "init", 4);
  const int64_t n = src_pts.size(0), m = tgt_pts.size(0);
  TORCH_CHECK(src_col.size(0) == n && tgt_nrm.size(0) == m && tgt_col.size(0) == m && init.size(0) == 4,
              "coloured ICP: mismatched point, normal and colour counts");
  TORCH_CHECK(max_dist > 0 && lambda_geometric >= 0 && lambda_geometric <= 1, "coloured ICP: bad max_dist / lambda");
  const double* S = src_pts.data_ptr<double>();
  const double* SC = src_col.data_ptr<double>();
  const double* P = tgt_pts.data_ptr<double>();
  const double* NT = tgt_nrm.data_ptr<double>();
  const double* CT = tgt_col.data_ptr<double>();

  // lambda_geometric = 1: point-to-plane ICP (Open3D's registration_icp with TransformationEstimationPointToPlane),
  // no photometric rows and no gradients to make
  const bool photometric = lambda_geometric < 1.0;
  std::unique_ptr<ColorGradients> G;
  if (photometric) G = std::make_unique<ColorGradients>(P, NT, CT, m, 2.0 * max_dist, 30);
  const Grid grid(P, m, 2.0 * max_dist);
  const double sg = std::sqrt(lambda_geometric), sp = std::sqrt(1.0 - lambda_geometric);

  double T[16];
  const double* ini = init.data_ptr<double>();
  std::copy(ini, ini + 16, T);
  std::vector<double> X(3 * n);  // the source placed by T
  auto place = [&]() {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < n; ++i)
      for (int r = 0; r < 3; ++r)
        X[3 * i + r] = T[4 * r] * S[3 * i] + T[4 * r + 1] * S[3 * i + 1] + T[4 * r + 2] * S[3 * i + 2] + T[4 * r + 3];
  };
  const int64_t nblocks = (n + BLOCK - 1) / BLOCK;
  std::vector<BlockSums> blocks(nblocks);
  BlockSums total;
  std::vector<int32_t> prev(n, -1);  // each source point's last correspondence
  const double max_d2 = max_dist * max_dist;
  // correspondences of the placed source and, from them, the normal equations of the next step
  std::vector<double> near_d2(n);
  auto associate = [&]() {
    // the correspondences (each point's nearest target within max_dist, or -1)
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < n; ++i) {
        const double* vs = X.data() + 3 * i;
        int32_t best = -1;
        double best_d2 = 0.0;
        // the last correspondence, still within range, bounds the search: every point at least as near is
        // inside the smaller radius, so the nearest one (ties: the lowest index) is the full search's
        double r = max_dist;
        if (prev[i] >= 0) {
          const double* q = P + 3 * prev[i];
          const double dx = q[0] - vs[0], dy = q[1] - vs[1], dz = q[2] - vs[2];
          const double d2 = dx * dx + dy * dy + dz * dz;
          if (d2 < max_d2) r = std::min(max_dist, std::sqrt(d2) * (1.0 + 1e-9) + 1e-12);
        }
        grid.for_each_within(vs, r, [&](int32_t j, double d2) {
          if (best < 0 || d2 < best_d2 || (d2 == best_d2 && j < best)) { best = j; best_d2 = d2; }
        });
        prev[i] = best;
        near_d2[i] = best_d2;
    }
    if (photometric) G->make(prev);  // the gradients the correspondences read
    // their normal equations
#pragma omp parallel for schedule(static)
    for (int64_t b = 0; b < nblocks; ++b) {
      BlockSums s{};
      for (int64_t i = b * BLOCK; i < std::min(n, (b + 1) * BLOCK); ++i) {
        const int32_t best = prev[i];
        if (best < 0) continue;
        const double* vs = X.data() + 3 * i;
        const double best_d2 = near_d2[i];
        s.count++;
        s.err2 += best_d2;
        const double* vt = P + 3 * best;
        const double* nt = NT + 3 * best;
        const double d[3] = {vs[0] - vt[0], vs[1] - vt[1], vs[2] - vt[2]};
        const double dn = d[0] * nt[0] + d[1] * nt[1] + d[2] * nt[2];
        double J[6];
        J[0] = sg * (vs[1] * nt[2] - vs[2] * nt[1]);
        J[1] = sg * (vs[2] * nt[0] - vs[0] * nt[2]);
        J[2] = sg * (vs[0] * nt[1] - vs[1] * nt[0]);
        J[3] = sg * nt[0]; J[4] = sg * nt[1]; J[5] = sg * nt[2];
        add_row(s, J, sg * dn);
        if (!photometric) continue;
        // photometric: the target's intensity extrapolated to p projected onto the tangent plane
        const double* dit = (*G)[best];
        const double proj[3] = {d[0] - dn * nt[0], d[1] - dn * nt[1], d[2] - dn * nt[2]};  // p' - q
        const double it0 = intensity(CT + 3 * best) + dit[0] * proj[0] + dit[1] * proj[1] + dit[2] * proj[2];
        const double gn = dit[0] * nt[0] + dit[1] * nt[1] + dit[2] * nt[2];
        const double g[3] = {-(dit[0] - gn * nt[0]), -(dit[1] - gn * nt[1]), -(dit[2] - gn * nt[2])};  // -(I - n n^T) d
        J[0] = sp * (vs[1] * g[2] - vs[2] * g[1]);
        J[1] = sp * (vs[2] * g[0] - vs[0] * g[2]);
        J[2] = sp * (vs[0] * g[1] - vs[1] * g[0]);
        J[3] = sp * g[0]; J[4] = sp * g[1]; J[5] = sp * g[2];
        add_row(s, J, sp * (intensity(SC + 3 * i) - it0));
      }
      blocks[b] = s;
    }
    total = BlockSums{};
    for (const BlockSums& s : blocks) {  // block order: deterministic
      for (int k = 0; k < 21; ++k) total.jtj[k] += s.jtj[k];
      for (int k = 0; k < 6; ++k) total.jtr[k] += s.jtr[k];
      total.err2 += s.err2;
      total.count += s.count;
    }
  };
  auto fitness = [&]() { return n > 0 ? (double)total.count / (double)n : 0.0; };
  auto rmse = [&]() { return total.count > 0 ? std::sqrt(total.err2 / (double)total.count) : 0.0; };

  place();
  associate();
  int64_t it = 0;
  for (; it < max_iter && total.count > 0; ++it) {
    double A[36], b[6], x[6];
    int u = 0;
    for (int i = 0; i < 6; ++i)
      for (int j = i; j < 6; ++j) A[6 * i + j] = A[6 * j + i] = total.jtj[u++];
    for (int i = 0; i < 6; ++i) b[i] = -total.jtr[i];
    double U[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    if (solve_spd<6>(A, b, x)) {  // Rz(x2) Ry(x1) Rx(x0), then the translation
      const double ca = std::cos(x[0]), sa = std::sin(x[0]), cb = std::cos(x[1]), sb = std::sin(x[1]);
      const double cc = std::cos(x[2]), sc = std::sin(x[2]);
      const double R[9] = {cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa,
                           sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa,
                           -sb, cb * sa, cb * ca};
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) U[4 * r + c] = R[3 * r + c];
        U[4 * r + 3] = x[3 + r];
      }
    }
    double Tn[16];
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) {
        double s = 0.0;
        for (int k = 0; k < 4; ++k) s += U[4 * r + k] * T[4 * k + c];
        Tn[4 * r + c] = s;
      }
    std::copy(Tn, Tn + 16, T);
    const double f0 = fitness(), r0 = rmse();
    place();
    associate();
    if (std::abs(f0 - fitness()) < rel_fitness && std::abs(r0 - rmse()) < rel_rmse) {
      ++it;
      break;
    }
  }
  auto out = torch::empty({4, 4}, torch::dtype(torch::kFloat64));
  std::copy(T, T + 16, out.data_ptr<double>());
  auto stats = torch::tensor({fitness(), rmse(), (double)total.count, (double)it}, torch::dtype(torch::kFloat64));
  return {out, stats};
}

// Voxel-grid downsampling as Open3D's voxel_down_sample groups points: voxel = floor((p - (min - v/2)) / v),
// the points, normals and colours of a voxel averaged (normals not renormalised). Output voxels in
// lexicographic (x, y, z) order. normals / colours may be empty tensors (then empty outputs).
std::vector<torch::Tensor> voxel_downsample(torch::Tensor pts, torch::Tensor nrm, torch::Tensor col, double voxel) {
  check_f64(pts, "pts", 3);
  const int64_t n = pts.size(0);
  const bool has_n = nrm.numel() > 0, has_c = col.numel() > 0;
  if (has_n) check_f64(nrm, "normals", 3);
  if (has_c) check_f64(col, "colors", 3);
  TORCH_CHECK((!has_n || nrm.size(0) == n) && (!has_c || col.size(0) == n), "voxel_downsample: mismatched rows");
  TORCH_CHECK(voxel > 0, "voxel_downsample: the voxel size must be positive");
  const double* P = pts.data_ptr<double>();
  double lo[3] = {INFINITY, INFINITY, INFINITY};
  for (int64_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], P[3 * i + a]);
  for (int a = 0; a < 3; ++a) lo[a] -= voxel * 0.5;
  std::vector<int64_t> key(n);
  bool ok = true;
#pragma omp parallel for schedule(static) reduction(&& : ok)
  for (int64_t i = 0; i < n; ++i) {
    int64_t c[3] = {0, 0, 0};
    for (int a = 0; a < 3; ++a) {
      const double f = std::floor((P[3 * i + a] - lo[a]) / voxel);
      if (f >= 0 && f < (double)(int64_t(1) << 21)) c[a] = (int64_t)f;
      else ok = false;
    }
    key[i] = (c[0] << 42) | (c[1] << 21) | c[2];
  }
  TORCH_CHECK(ok, "voxel_downsample: the cloud spans more than 2^21 voxels along an axis (voxel ", voxel, " m)");
  // each point's voxel slot (slots numbered in order of first appearance) through an open-addressing table,
  // then the voxels ranked by key: the sums below run over a voxel's points in index order, as a stable sort
  // by key would visit them, so the averages are the same bits
  uint64_t size = 16;
  while (size < 2 * (uint64_t)n) size <<= 1;
  const uint64_t mask = size - 1;
  std::vector<int64_t> table_key(size, -1);
  std::vector<int32_t> table_slot(size, 0), slot(n);
  std::vector<int64_t> slot_key;
  for (int64_t i = 0; i < n; ++i) {
    uint64_t h = mix((uint64_t)key[i]) & mask;
    while (table_key[h] != -1 && table_key[h] != key[i]) h = (h + 1) & mask;
    if (table_key[h] == -1) {
      table_key[h] = key[i];
      table_slot[h] = (int32_t)slot_key.size();
      slot_key.push_back(key[i]);
    }
    slot[i] = table_slot[h];
  }
  const int64_t m = (int64_t)slot_key.size();
  std::vector<int32_t> by_key(m), rank(m);
  std::iota(by_key.begin(), by_key.end(), 0);
  std::sort(by_key.begin(), by_key.end(), [&slot_key](int32_t a, int32_t b) { return slot_key[a] < slot_key[b]; });
  for (int64_t r = 0; r < m; ++r) rank[by_key[r]] = (int32_t)r;
  auto out_p = torch::zeros({m, 3}, torch::dtype(torch::kFloat64));
  auto out_n = torch::zeros({has_n ? m : 0, 3}, torch::dtype(torch::kFloat64));
  auto out_c = torch::zeros({has_c ? m : 0, 3}, torch::dtype(torch::kFloat64));
  double* op = out_p.data_ptr<double>();
  double* on = has_n ? out_n.data_ptr<double>() : nullptr;
  double* oc = has_c ? out_c.data_ptr<double>() : nullptr;
  const double* N = has_n ? nrm.data_ptr<double>() : nullptr;
  const double* C = has_c ? col.data_ptr<double>() : nullptr;
  std::vector<int64_t> cnt(m, 0);
  for (int64_t i = 0; i < n; ++i) {
    const int64_t v = rank[slot[i]];
    ++cnt[v];
    for (int a = 0; a < 3; ++a) {
      op[3 * v + a] += P[3 * i + a];
      if (on) on[3 * v + a] += N[3 * i + a];
      if (oc) oc[3 * v + a] += C[3 * i + a];
    }
  }
  for (int64_t v = 0; v < m; ++v)
    for (int a = 0; a < 3; ++a) {
      op[3 * v + a] /= (double)cnt[v];
      if (on) on[3 * v + a] /= (double)cnt[v];
      if (oc) oc[3 * v + a] /= (double)cnt[v];
    }
  return {out_p, out_n, out_c};
}

void register_icp(pybind11::module& mod) {
  mod.def("colored_icp_level", &colored_icp_level, "one level of coloured ICP (Park et al. 2017)");
  mod.def("voxel_downsample", &voxel_downsample, "voxel-grid downsampling (Open3D's grouping, averaged)");
}
