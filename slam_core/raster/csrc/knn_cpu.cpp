// Exact k nearest neighbours of query points among a small point set on a uniform grid, for MonoEM-GS'
// E-step (each observation point's k nearest Gaussian means, gmm.em_step) and k-means' assignment (each
// point's nearest centre, gmm.kmeans). They replace SciPy's cKDTree queries: the same neighbours in the
// same order (ascending squared distance, summed x, y, z in that order as cKDTree sums them; exact ties -
// which cKDTree orders by its tree - by ascending index), no tree to build, and per-query work in
// parallel with nothing shared, so the result does not depend on the thread count.
//
// The grid: cubic cells over the points' bounding box, about CELLS_PER_POINT cells a point, each cell's
// points in increasing index order and contiguous in memory. A query visits rings of cells around its
// own (clamped to the grid) outwards and stops when it holds k candidates and the k-th is strictly
// nearer than any cell outside the rings visited can be (a margin covers the cell assignment's rounding).
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

void check_cpu(const torch::Tensor& t, const char* name, at::ScalarType type, int64_t dim);  // monoem_cpu.cpp

namespace {

constexpr double CELLS_PER_POINT = 4.0;
constexpr int64_t MAX_CELLS = int64_t(1) << 24;

struct Grid {
  double lo[3], h, inv, margin;
  int64_t n[3];
  std::vector<int64_t> start;  // [cells + 1]: cell c's points are sorted_[start[c], start[c + 1])
  std::vector<double> xyz;     // the points in cell order, 3 doubles each
  std::vector<int64_t> id;     // their indices

  Grid(const double* P, int64_t m) {
    double hi[3];
    for (int a = 0; a < 3; ++a) lo[a] = hi[a] = P[a];
    for (int64_t j = 1; j < m; ++j)
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], P[3 * j + a]);
        hi[a] = std::max(hi[a], P[3 * j + a]);
      }
    double e[3], emax = 0.0;
    for (int a = 0; a < 3; ++a) emax = std::max(emax, e[a] = hi[a] - lo[a]);
    if (!(emax > 0.0)) emax = 1.0;  // one point, or all at one place: a single cell
    // cell size from the box's volume, a thin dimension counted as 1/64 of the longest (maps are surfaces)
    double vol = 1.0;
    for (int a = 0; a < 3; ++a) vol *= std::max(e[a], emax / 64.0);
    h = std::cbrt(vol / (CELLS_PER_POINT * (double)m));
    for (;;) {
      int64_t cells = 1;
      for (int a = 0; a < 3; ++a) cells *= (n[a] = (int64_t)std::floor(e[a] / h) + 1);
      if (cells <= MAX_CELLS) break;
      h *= 1.25;
    }
    inv = 1.0 / h;
    // a point's cell comes from floor((x - lo) / h) and a cell's faces from lo + i h, both rounded: the
    // stopping bound is shrunk by more than either error
    double mag = emax;
    for (int a = 0; a < 3; ++a) mag = std::max(mag, std::abs(lo[a]) + e[a]);
    margin = 1e-9 * h + 1e-13 * mag;
    const int64_t cells = n[0] * n[1] * n[2];
    std::vector<int64_t> cell_of(m);
    start.assign(cells + 1, 0);
    for (int64_t j = 0; j < m; ++j) {
      const int64_t c = flat(P + 3 * j);
      cell_of[j] = c;
      start[c + 1]++;
    }
    for (int64_t c = 0; c < cells; ++c) start[c + 1] += start[c];
    std::vector<int64_t> fill(start.begin(), start.end() - 1);
    xyz.resize(3 * m);
    id.resize(m);
    for (int64_t j = 0; j < m; ++j) {  // increasing index within a cell
      const int64_t s = fill[cell_of[j]]++;
      id[s] = j;
      for (int a = 0; a < 3; ++a) xyz[3 * s + a] = P[3 * j + a];
    }
  }

  int64_t coord(double v, int a) const {
    const double f = std::floor((v - lo[a]) * inv);
    if (!(f >= 0.0)) return 0;  // below the box (or NaN: the caller refuses non-finite input)
    return std::min((int64_t)f, n[a] - 1);
  }
  int64_t flat(const double* p) const { return (coord(p[2], 2) * n[1] + coord(p[1], 1)) * n[0] + coord(p[0], 0); }
};

// the k best candidates so far, ascending (squared distance, index)
struct TopK {
  int64_t k, count = 0;
  double* d;
  int64_t* i;
  void offer(double d2, int64_t j) {
    if (count == k && !(d2 < d[k - 1] || (d2 == d[k - 1] && j < i[k - 1]))) return;
    int64_t p = count < k ? count++ : k - 1;
    while (p > 0 && (d2 < d[p - 1] || (d2 == d[p - 1] && j < i[p - 1]))) {
      d[p] = d[p - 1];
      i[p] = i[p - 1];
      --p;
    }
    d[p] = d2;
    i[p] = j;
  }
};

}  // namespace

// idx [N, k] int64: each query's k nearest points (ascending distance, ties by ascending index).
torch::Tensor knn_query(torch::Tensor points, torch::Tensor queries, int64_t k) {
  check_cpu(points, "points", torch::kFloat64, 2);
  check_cpu(queries, "queries", torch::kFloat64, 2);
  const int64_t m = points.size(0), nq = queries.size(0);
  TORCH_CHECK(points.size(1) == 3 && queries.size(1) == 3, "knn_query: points [M, 3] and queries [N, 3]");
  TORCH_CHECK(k >= 1 && k <= m, "knn_query: k = ", k, " must be in [1, ", m, "] (the number of points)");
  const double* P = points.data_ptr<double>();
  const double* Q = queries.data_ptr<double>();
  for (int64_t j = 0; j < 3 * m; ++j) TORCH_CHECK(std::isfinite(P[j]), "knn_query: non-finite point");
  for (int64_t j = 0; j < 3 * nq; ++j) TORCH_CHECK(std::isfinite(Q[j]), "knn_query: non-finite query");
  const Grid g(P, m);
  auto out = torch::empty({nq, k}, torch::kInt64);
  int64_t* O = out.data_ptr<int64_t>();
#pragma omp parallel
  {
    std::vector<double> dbuf(k);
#pragma omp for schedule(dynamic, 256)
    for (int64_t q = 0; q < nq; ++q) {
      const double* x = Q + 3 * q;
      TopK top{k, 0, dbuf.data(), O + q * k};
      int64_t c[3];
      for (int a = 0; a < 3; ++a) c[a] = g.coord(x[a], a);
      for (int64_t r = 0;; ++r) {
        int64_t lo[3], hi[3];
        bool whole = true;
        for (int a = 0; a < 3; ++a) {
          lo[a] = std::max<int64_t>(0, c[a] - r);
          hi[a] = std::min<int64_t>(g.n[a] - 1, c[a] + r);
          whole = whole && lo[a] == 0 && hi[a] == g.n[a] - 1;
        }
        for (int64_t z = lo[2]; z <= hi[2]; ++z) {
          const bool zr = std::abs(z - c[2]) == r;
          for (int64_t y = lo[1]; y <= hi[1]; ++y) {
            const bool shell = zr || std::abs(y - c[1]) == r;
            const int64_t row = (z * g.n[1] + y) * g.n[0];
            // cells of the ring: the whole row on a face, only its two ends inside
            const int64_t step = shell ? 1 : std::max<int64_t>(1, 2 * r);
            for (int64_t xx = c[0] - r; xx <= c[0] + r; xx += step) {
              if (xx < lo[0] || xx > hi[0]) continue;
              const int64_t cell = row + xx;
              for (int64_t s = g.start[cell]; s < g.start[cell + 1]; ++s) {
                const double* p = g.xyz.data() + 3 * s;
                const double dx = x[0] - p[0], dy = x[1] - p[1], dz = x[2] - p[2];
                double d2 = 0.0;
                d2 += dx * dx;
                d2 += dy * dy;
                d2 += dz * dz;
                top.offer(d2, g.id[s]);
              }
            }
          }
        }
        if (whole) break;
        if (top.count < k) continue;
        // the nearest an unvisited cell can be: the faces of the visited box that have cells beyond them
        double b = std::numeric_limits<double>::infinity();
        for (int a = 0; a < 3; ++a) {
          if (lo[a] > 0) b = std::min(b, x[a] - (g.lo[a] + (double)lo[a] * g.h));
          if (hi[a] < g.n[a] - 1) b = std::min(b, (g.lo[a] + (double)(hi[a] + 1) * g.h) - x[a]);
        }
        b -= g.margin;
        if (b > 0.0 && top.d[k - 1] < b * b) break;
      }
    }
  }
  return out;
}

void register_knn(pybind11::module& mod) {
  mod.def("knn_query", &knn_query, "exact k nearest neighbours on a uniform grid (ascending distance)");
}
