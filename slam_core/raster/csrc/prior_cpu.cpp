// The simulated geometry prior's per-pixel arithmetic on the CPU (slam_core/priors/simulated.py,
// SimulatedPrior._frame): the invalid-pixel fill and the flying pixels, the smooth warp, the depth noise,
// the confidence and the back-projection. The random draws stay in NumPy (the same generator, the same
// stream, in the same order), and so does the one transcendental function of the image size (np.exp of the
// confidence, whose SIMD implementation differs between CPUs); everything here is an IEEE-exact sequence
// of the operations NumPy performed (no contraction: the x86-64-v2 flags have no FMA), so the prediction is
// NumPy's to the bit. Each pixel is independent: the loops are parallel and the bits do not depend on the
// thread count.
#include <torch/extension.h>

#include <cmath>
#include <cstdint>

void check_cpu(const torch::Tensor& t, const char* name, at::ScalarType type, int64_t dim);  // monoem_cpu.cpp

namespace {

// np.maximum's and np.minimum's rules: a NaN operand gives NaN
inline double nan_max(double a, double b) { return (std::isnan(a) || a >= b) ? a : b; }
inline double nan_min(double a, double b) { return (std::isnan(a) || a <= b) ? a : b; }

}  // namespace

// The working depth of one prediction from the frame's true depth (float64): z = depth where depth > 0, else
// twice the farthest valid depth (10 m x 2 when none is valid); and, with rnd [H, W] (uniform draws; an empty
// tensor: no flying pixels), the flying-pixel candidates: code 1 (mixed with the pixel to the left: a horizontal jump), 2 (with the one
// above), 0 (none) where rnd < frac at a jump. Returns (z [H, W] float64, code [H, W] uint8, count).
std::tuple<torch::Tensor, torch::Tensor, int64_t> prior_base(torch::Tensor depth, torch::Tensor rnd, double frac) {
  check_cpu(depth, "depth", torch::kFloat64, 2);
  const int64_t h = depth.size(0), w = depth.size(1), n = h * w;
  const bool flying = rnd.numel() > 0;
  if (flying) {
    check_cpu(rnd, "rnd", torch::kFloat64, 2);
    TORCH_CHECK(rnd.size(0) == h && rnd.size(1) == w, "prior_base: rnd must have the depth's shape");
  }
  const double* D = depth.data_ptr<double>();
  bool any = false;
  double zmax = 0.0;  // np.max(z, where=valid, initial=0)
  for (int64_t i = 0; i < n; ++i) {
    const double z = D[i];
    if (z > 0) {
      any = true;
      if (z > zmax) zmax = z;
    }
  }
  const double fill = 2.0 * (any ? zmax : 10.0);
  auto z_t = torch::empty({h, w}, torch::kFloat64);
  auto code_t = torch::zeros({h, w}, torch::kUInt8);
  double* Z = z_t.data_ptr<double>();
  const double* R = flying ? rnd.data_ptr<double>() : nullptr;
  uint8_t* C = code_t.data_ptr<uint8_t>();
  int64_t count = 0;
#pragma omp parallel for schedule(static, 8) reduction(+ : count)
  for (int64_t y = 0; y < h; ++y) {
    // branch-free over the row so that it vectorises; the neighbours' z from their depth (z is never NaN:
    // the fill replaced NaN depths)
    const double* dr = D + y * w;
    const double* du = D + (y > 0 ? y - 1 : 0) * w;
    double* zr = Z + y * w;
    for (int64_t x = 0; x < w; ++x) zr[x] = dr[x] > 0 ? dr[x] : fill;
    if (!flying) continue;
    const double* rr = R + y * w;
    uint8_t* cr = C + y * w;
    int64_t c = 0;
    for (int64_t x = 0; x < w; ++x) {
      // at x = 0 (y = 0) the pixel is its own neighbour: no jump (z > 0, so 0 / z = 0; inf gives NaN: none)
      const double a = zr[x], dl = dr[x > 0 ? x - 1 : 0], l = dl > 0 ? dl : fill, u = du[x] > 0 ? du[x] : fill;
      const bool gx = std::fabs(a - l) / (a < l ? a : l) > 0.05;
      const bool gy = std::fabs(a - u) / (a < u ? a : u) > 0.05;
      const uint8_t k = (rr[x] < frac) & (gx | gy) ? (gx ? 1 : 2) : 0;
      cr[x] = k;
      c += k != 0;
    }
    count += c;
  }
  return {z_t, code_t, count};
}

// The prediction's depth from prior_base's z and flying-pixel codes: z' = t z + (1 - t) z_other at the
// candidates (z_other the left or upper neighbour's unmixed depth; t [H, W] the uniform(0.2, 0.8) draws, an
// empty tensor when there is no candidate), z elsewhere; then the warp z' *= 1 + amp (sum_k cb[k, y] ca[k, x]
// - sb[k, y] sa[k, x]) / K (K plane waves from their per-row and per-column cosines and sines; amp 0: none),
// z' *= region [H, W] (an empty tensor: none), z' += g (noise z' + noise_z2 z'^2) with g [H, W] the standard
// normal draws (an empty tensor: no noise), z' = max(z', 1e-3). Returns z' and the confidence's exponent
// -|z' - z*| / (conf_scale z') (z* the true depth where valid, z' elsewhere).
std::tuple<torch::Tensor, torch::Tensor> prior_depth(torch::Tensor z, torch::Tensor code, torch::Tensor t,
                                                     torch::Tensor depth, torch::Tensor ca, torch::Tensor sa,
                                                     torch::Tensor cb, torch::Tensor sb, double amp,
                                                     torch::Tensor region, torch::Tensor g, double noise,
                                                     double noise_z2, double conf_scale) {
  check_cpu(z, "z", torch::kFloat64, 2);
  check_cpu(depth, "depth", torch::kFloat64, 2);
  const int64_t h = z.size(0), w = z.size(1);
  TORCH_CHECK(depth.size(0) == h && depth.size(1) == w, "prior_depth: z and depth of one shape");
  const bool mix = t.numel() > 0;
  if (mix) {
    check_cpu(code, "code", torch::kUInt8, 2);
    check_cpu(t, "t", torch::kFloat64, 2);
    TORCH_CHECK(code.size(0) == h && code.size(1) == w && t.size(0) == h && t.size(1) == w,
                "prior_depth: code and t must have z's shape");
  }
  const bool warp = amp != 0.0;
  int64_t k = 0;
  if (warp) {
    check_cpu(ca, "ca", torch::kFloat64, 2);
    check_cpu(sa, "sa", torch::kFloat64, 2);
    check_cpu(cb, "cb", torch::kFloat64, 2);
    check_cpu(sb, "sb", torch::kFloat64, 2);
    k = ca.size(0);
    TORCH_CHECK(k > 0 && ca.size(1) == w && sa.size(0) == k && sa.size(1) == w && cb.size(0) == k &&
                    cb.size(1) == h && sb.size(0) == k && sb.size(1) == h,
                "prior_depth: ca, sa [K, W] and cb, sb [K, H]");
  }
  const bool has_region = region.numel() > 0, has_noise = g.numel() > 0;
  if (has_region) {
    check_cpu(region, "region", torch::kFloat64, 2);
    TORCH_CHECK(region.size(0) == h && region.size(1) == w, "prior_depth: region must have z's shape");
  }
  if (has_noise) {
    check_cpu(g, "g", torch::kFloat64, 2);
    TORCH_CHECK(g.size(0) == h && g.size(1) == w, "prior_depth: g must have z's shape");
  }
  auto out_t = torch::empty({h, w}, torch::kFloat64);
  auto e_t = torch::empty({h, w}, torch::kFloat64);
  const double* Z = z.data_ptr<double>();
  double* O = out_t.data_ptr<double>();
  const uint8_t* K = mix ? code.data_ptr<uint8_t>() : nullptr;
  const double* T = mix ? t.data_ptr<double>() : nullptr;
  const double* D = depth.data_ptr<double>();
  const double* CA = warp ? ca.data_ptr<double>() : nullptr;
  const double* SA = warp ? sa.data_ptr<double>() : nullptr;
  const double* CB = warp ? cb.data_ptr<double>() : nullptr;
  const double* SB = warp ? sb.data_ptr<double>() : nullptr;
  const double* RG = has_region ? region.data_ptr<double>() : nullptr;
  const double* G = has_noise ? g.data_ptr<double>() : nullptr;
  double* E = e_t.data_ptr<double>();
  const double kd = static_cast<double>(k);
#pragma omp parallel for schedule(static, 8)
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      const int64_t i = y * w + x;
      double z = Z[i];
      if (mix && K[i]) z = T[i] * Z[i] + (1 - T[i]) * (K[i] == 1 ? Z[i - 1] : Z[i - w]);
      if (warp) {
        double f = 0.0;
        for (int64_t j = 0; j < k; ++j) f += CB[j * h + y] * CA[j * w + x] - SB[j * h + y] * SA[j * w + x];
        f /= kd;
        f *= amp;
        f += 1.0;
        z *= f;
      }
      if (has_region) z *= RG[i];
      if (has_noise) {
        const double sd = noise_z2 != 0.0 ? noise * z + noise_z2 * z * z : noise * z;
        z += G[i] * sd;
      }
      z = nan_max(z, 1e-3);
      O[i] = z;
      const double zt = D[i];
      const double ref = zt > 0 ? zt : z;
      E[i] = -(std::fabs(z - ref) / (conf_scale * z));
    }
  return {out_t, e_t};
}

// The prediction's outputs from z and the confidence (c = exp of prior_depth's exponent, g its standard
// normal draws): conf = max(clip(c (1 + 0.1 g), 0, 1), 1e-3), 0.05 where the true depth is invalid (float32);
// depth = float32(s z); pts = the depth back-projected through (fx, fy, cx, cy) (float32 [H, W, 3]).
std::tuple<torch::Tensor, torch::Tensor, torch::Tensor> prior_outputs(torch::Tensor z, torch::Tensor c, torch::Tensor g,
                                                                      torch::Tensor depth, double s, double fx,
                                                                      double fy, double cx, double cy) {
  check_cpu(z, "z", torch::kFloat64, 2);
  check_cpu(c, "c", torch::kFloat64, 2);
  check_cpu(g, "g", torch::kFloat64, 2);
  check_cpu(depth, "depth", torch::kFloat64, 2);
  const int64_t h = z.size(0), w = z.size(1);
  TORCH_CHECK(c.size(0) == h && c.size(1) == w && g.size(0) == h && g.size(1) == w && depth.size(0) == h &&
                  depth.size(1) == w,
              "prior_outputs: z, c, g and depth of one shape");
  auto conf_t = torch::empty({h, w}, torch::kFloat32);
  auto out_t = torch::empty({h, w}, torch::kFloat32);
  auto pts_t = torch::empty({h, w, 3}, torch::kFloat32);
  const double* Z = z.data_ptr<double>();
  const double* C = c.data_ptr<double>();
  const double* G = g.data_ptr<double>();
  const double* D = depth.data_ptr<double>();
  float* CF = conf_t.data_ptr<float>();
  float* O = out_t.data_ptr<float>();
  float* P = pts_t.data_ptr<float>();
#pragma omp parallel for schedule(static, 8)
  for (int64_t y = 0; y < h; ++y) {
    const double ry = (static_cast<double>(y) - cy) / fy;
    for (int64_t x = 0; x < w; ++x) {
      const int64_t i = y * w + x;
      double q = G[i] * 0.1;
      q += 1;
      double cf = C[i] * q;
      cf = nan_min(nan_max(cf, 0.0), 1.0);  // np.clip
      cf = nan_max(cf, 1e-3);
      CF[i] = D[i] > 0 ? static_cast<float>(cf) : 0.05f;
      const float d = static_cast<float>(s * Z[i]);
      O[i] = d;
      const double dd = d;
      P[3 * i] = static_cast<float>((static_cast<double>(x) - cx) / fx * dd);
      P[3 * i + 1] = static_cast<float>(ry * dd);
      P[3 * i + 2] = d;
    }
  }
  return {out_t, pts_t, conf_t};
}

void register_prior(pybind11::module& mod) {
  mod.def("prior_base", &prior_base, "the simulated prior's working depth and flying-pixel candidates");
  mod.def("prior_depth", &prior_depth, "the simulated prior's flying pixels, warp, region error and noise; the confidence's exponent");
  mod.def("prior_outputs", &prior_outputs, "the simulated prior's depth, points and confidence");
}
