// Tile-based alpha compositing of projected 2D Gaussians on the CPU (OpenMP over 16x16 tiles).
//
// The projection (3D -> 2D means, conics, depths, radii) is done in torch by the caller; this file
// only bins Gaussians into tiles, sorts each tile's list front to back and composites, forward and
// backward. Semantics follow 3D Gaussian Splatting: alpha = min(0.99, o * exp(power)), Gaussians with
// alpha < 1/255 are skipped, a pixel stops before the Gaussian that would bring its transmittance
// below 1e-4. Pixel (u, v) has its centre at integer coordinates (OpenCV convention).
//
// Determinism: every output is bitwise reproducible and independent of the number of threads and of
// how OpenMP hands tiles to them. Binning is serial, each tile's list is stably sorted (equal depths
// keep increasing index), a pixel is only ever written by the one tile that holds it, and the
// backward pass writes each (tile, Gaussian) pair's gradient into its own row and then sums each
// Gaussian's rows in increasing tile order (no per-thread partial sums, no atomics).
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <climits>
#include <cstdint>
#include <cstring>
#include <memory>
#include <numeric>
#include <vector>

namespace {

constexpr int TILE = 16;
constexpr int LANES = 4;  // SSE floats: compositing rows go in groups of this many pixels
constexpr float ALPHA_MIN = 1.0f / 255.0f;
constexpr float ALPHA_MAX = 0.99f;
constexpr float T_MIN = 1e-4f;

void check_cpu_f32(const torch::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, name, " must be float32");
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

// log(ALPHA_MIN / o) minus a margin: power below this gives alpha < 1/255 whatever rounding exp does,
// so the exp is skipped; near the threshold the exact test below still decides.
std::vector<float> power_floor(const float* op, int64_t N) {
  std::vector<float> p(N);
  for (int64_t i = 0; i < N; ++i) p[i] = op[i] > 0.0f ? std::log(ALPHA_MIN / op[i]) - 1e-3f : 1.0f;
  return p;
}

// exp(x) for the compositing loops: 2^n p(r), n = round(x / ln 2), r = x - n ln 2 (Cody-Waite split),
// p Cephes' degree-7 expf polynomial. Within 1 ulp of glibc's expf for every float in [-87, 0] (equal on
// 99.2% of them), branch-free so that a row's exps vectorise (the build's -fno-trapping-math lets the
// clamp if-convert); x < -87 gives exp(-87) (~1.6e-38, far below anything alpha keeps). NaN stays NaN.
inline float fexp(float x) {
  x = x < -87.0f ? -87.0f : x;
  const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;  // round to nearest (1.5 x 2^23)
  const float r = (x - n * 0.693359375f) + n * 2.12194440e-4f;
  const float r2 = r * r;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r2 + r + 1.0f;
  const uint32_t bits = (uint32_t)((int32_t)n + 127) << 23;
  float s;
  std::memcpy(&s, &bits, sizeof s);
  return p * s;
}

// power and exp(power) of the n pixels (x0 + i, row offset dy) of a Gaussian's row span, the power
// exactly as the compositing loops define it (one loop without branches: it vectorises).
inline void row_exp(float ca, float cb, float cc, float mx, float dy, int x0, int n, float* pw, float* gs) {
  for (int i = 0; i < n; ++i) {
    const float dx = (float)(x0 + i) - mx;
    const float p = -0.5f * (ca * dx * dx + cc * dy * dy) - cb * dx * dy;
    pw[i] = p;
    gs[i] = fexp(p < 0.0f ? p : 0.0f);
  }
}

// Where a Gaussian can reach alpha >= 1/255 inside its 3-sigma box. The per-pixel test skips every
// pixel whose power is below pmin, and power >= pmin is the ellipse d^T Q d <= q (Q = [[a, b], [b, c]],
// the conic; q = -2 pmin), here widened by a bound on the rounding of the float power (and a pixel of
// slack) so that no pixel the exact test would take falls outside it. Binning, both compositing loops
// and the backward's row layout use only this box and these rows: the tiles and pixels they leave out
// are exactly ones the per-pixel test skips, so images, ids and gradients are bitwise those of the
// whole 3-sigma box (only fewer pairs are visited). A degenerate conic keeps the whole box.
struct Reach {
  float hx, hy;   // half-widths of the box the Gaussian is binned and evaluated over (<= its radius)
  double q, det;  // the ellipse's bound and det Q; det <= 0: no ellipse, the 3-sigma box alone
  double qa, b_a, inv_a;  // q a, b / a, 1 / a (a row's chord without divisions)
};

std::vector<Reach> reach(const float* cn, const float* pmin, const int32_t* rad, int64_t N) {
  std::vector<Reach> e(N);
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < N; ++i) {
    const double a = cn[3 * i], b = cn[3 * i + 1], c = cn[3 * i + 2], r = rad[i];
    Reach& x = e[i];
    x.hx = x.hy = (float)rad[i];
    x.q = x.det = x.qa = x.b_a = x.inv_a = 0.0;
    if (rad[i] <= 0) continue;
    // |float power - exact power| <= ~7 u (|a| + |b| + |c|) R^2 anywhere in the box (R = r + 1); 4x that
    const double err = 2e-6 * (std::fabs(a) + std::fabs(c) + 2.0 * std::fabs(b)) * (r + 2.0) * (r + 2.0);
    const double q = -2.0 * ((double)pmin[i] - err), det = a * c - b * b;
    if (!(q > 0.0) || !(det > 0.0) || !(a > 0.0) || !(c > 0.0) || !std::isfinite(q) || !std::isfinite(det)) continue;
    const double hx = std::sqrt(q * c / det), hy = std::sqrt(q * a / det);
    if (!std::isfinite(hx) || !std::isfinite(hy)) continue;
    x.q = q;
    x.det = det;
    x.qa = q * a;
    x.inv_a = 1.0 / a;
    x.b_a = b / a;
    x.hx = std::min(x.hx, (float)(hx * (1.0 + 1e-6) + 1e-3));
    x.hy = std::min(x.hy, (float)(hy * (1.0 + 1e-6) + 1e-3));
  }
  return e;
}

// The tiles [x0, x1) x [y0, y1) a Gaussian is binned to: those its reach box touches (empty when
// r <= 0). The backward pass recomputes it to find a (tile, Gaussian) pair's gradient row, so both
// passes must use this one function.
inline void tile_rect(float mx, float my, int32_t r, const Reach& e, int tx, int ty, int& x0, int& x1, int& y0,
                      int& y1) {
  x0 = x1 = y0 = y1 = 0;
  if (r <= 0) return;
  x0 = std::min(tx, std::max(0, (int)std::floor((mx - e.hx) / TILE)));
  x1 = std::min(tx, std::max(0, (int)std::floor((mx + e.hx) / TILE) + 1));
  y0 = std::min(ty, std::max(0, (int)std::floor((my - e.hy) / TILE)));
  y1 = std::min(ty, std::max(0, (int)std::floor((my + e.hy) / TILE) + 1));
}

// Pixels of the tile inside the Gaussian's reach box |u - mx| <= hx, |v - my| <= hy, as local
// [x0, x1) x [y0, y1) (within the 3-sigma box |u - mx| <= r: beyond it a Gaussian is not evaluated,
// the reference does the same).
inline void pixel_box(float mx, float my, const Reach& e, int bx, int by, int tw, int th, int& x0, int& x1,
                      int& y0, int& y1) {
  x0 = std::max(0, (int)std::ceil(mx - e.hx) - bx);
  x1 = std::min(tw, (int)std::floor(mx + e.hx) - bx + 1);
  y0 = std::max(0, (int)std::ceil(my - e.hy) - by);
  y1 = std::min(th, (int)std::floor(my + e.hy) - by + 1);
}

// Narrow a row's local columns [x0, x1) to the ellipse's chord at row offset dy (one pixel of slack
// each side); an empty range where the row misses it.
inline void row_span(const Reach& e, float mx, float dy, int bx, int& x0, int& x1) {
  if (e.det <= 0.0) return;
  const double D = e.qa - e.det * (double)dy * (double)dy;
  if (D < 0.0) {
    x1 = x0;
    return;
  }
  const double h = std::sqrt(D) * e.inv_a, c = (double)mx - e.b_a * (double)dy;  // chord: c -/+ h
  x0 = std::max(x0, (int)std::ceil(std::max(-1e9, c - h)) - bx - 1);
  x1 = std::min(x1, (int)std::floor(std::min(1e9, c + h)) - bx + 2);
}

}  // namespace

// Bin Gaussians into tiles and sort every tile's list by depth (ties by index, so results are
// deterministic). Returns (tile_ranges [n_tiles, 2] int32, sorted_ids [M] int32).
std::vector<torch::Tensor> bin_and_sort(torch::Tensor means2d, torch::Tensor conics, torch::Tensor opacities,
                                        torch::Tensor depths, torch::Tensor radii, int64_t width, int64_t height) {
  check_cpu_f32(means2d, "means2d");
  check_cpu_f32(conics, "conics");
  check_cpu_f32(opacities, "opacities");
  check_cpu_f32(depths, "depths");
  TORCH_CHECK(radii.scalar_type() == torch::kInt32 && radii.is_contiguous(), "radii must be contiguous int32");
  const int64_t N = means2d.size(0);
  const int tx = (width + TILE - 1) / TILE, ty = (height + TILE - 1) / TILE, n_tiles = tx * ty;
  const float* m = means2d.data_ptr<float>();
  const int32_t* r = radii.data_ptr<int32_t>();
  const std::vector<Reach> ev = reach(conics.data_ptr<float>(), power_floor(opacities.data_ptr<float>(), N).data(), r, N);
  std::vector<int32_t> rect(4 * N);
  std::vector<int64_t> counts(n_tiles + 1, 0);
  for (int64_t i = 0; i < N; ++i) {
    int x0, x1, y0, y1;
    tile_rect(m[2 * i], m[2 * i + 1], r[i], ev[i], tx, ty, x0, x1, y0, y1);
    rect[4 * i] = x0; rect[4 * i + 1] = x1; rect[4 * i + 2] = y0; rect[4 * i + 3] = y1;
    for (int y = y0; y < y1; ++y)
      for (int x = x0; x < x1; ++x) counts[y * tx + x + 1]++;
  }
  for (int t = 0; t < n_tiles; ++t) counts[t + 1] += counts[t];
  const int64_t M = counts[n_tiles];
  auto sorted = torch::empty({M}, torch::dtype(torch::kInt32));
  auto ranges = torch::empty({n_tiles, 2}, torch::dtype(torch::kInt32));
  int32_t* ids = sorted.data_ptr<int32_t>();
  int32_t* rg = ranges.data_ptr<int32_t>();
  std::vector<int64_t> fill(counts.begin(), counts.end() - 1);
  for (int64_t i = 0; i < N; ++i)
    for (int y = rect[4 * i + 2]; y < rect[4 * i + 3]; ++y)
      for (int x = rect[4 * i]; x < rect[4 * i + 1]; ++x) ids[fill[y * tx + x]++] = (int32_t)i;
  const float* d = depths.data_ptr<float>();
#pragma omp parallel for schedule(dynamic, 4)
  for (int t = 0; t < n_tiles; ++t) {
    rg[2 * t] = (int32_t)counts[t];
    rg[2 * t + 1] = (int32_t)counts[t + 1];
    std::stable_sort(ids + counts[t], ids + counts[t + 1], [d](int32_t a, int32_t b) { return d[a] < d[b]; });
  }
  return {ranges, sorted};
}

// Forward compositing. feats [N, C]; bg [C]. Returns
// (out [H, W, C], alpha [H, W], final_T [H, W], n_contrib [H, W] int32, topk_ids [H, W, K] int32,
//  topk_w [H, W, K]).
std::vector<torch::Tensor> rasterize_forward(torch::Tensor means2d, torch::Tensor conics, torch::Tensor opacities,
                                             torch::Tensor feats, torch::Tensor radii, torch::Tensor bg,
                                             torch::Tensor tile_ranges,
                                             torch::Tensor sorted_ids, int64_t width, int64_t height, int64_t topk,
                                             torch::Tensor pixel_mask) {
  check_cpu_f32(means2d, "means2d");
  check_cpu_f32(conics, "conics");
  check_cpu_f32(opacities, "opacities");
  check_cpu_f32(feats, "feats");
  check_cpu_f32(bg, "bg");
  const int C = feats.size(1);
  const int K = (int)topk;
  TORCH_CHECK(C >= 1 && C <= 64, "feats must have 1..64 channels");
  TORCH_CHECK(K >= 0 && K <= 32, "topk must be 0..32");
  const int tx = (width + TILE - 1) / TILE, ty = (height + TILE - 1) / TILE;
  auto out = torch::empty({height, width, C}, torch::dtype(torch::kFloat32));
  auto alpha_img = torch::empty({height, width}, torch::dtype(torch::kFloat32));
  auto finalT = torch::empty({height, width}, torch::dtype(torch::kFloat32));
  auto ncon = torch::empty({height, width}, torch::dtype(torch::kInt32));
  auto tk_ids = torch::empty({height, width, std::max(K, 1)}, torch::dtype(torch::kInt32));
  auto tk_w = torch::empty({height, width, std::max(K, 1)}, torch::dtype(torch::kFloat32));
  const float *m = means2d.data_ptr<float>(), *cn = conics.data_ptr<float>(), *op = opacities.data_ptr<float>();
  const float *f = feats.data_ptr<float>(), *bgp = bg.data_ptr<float>();
  const int32_t* rad = radii.data_ptr<int32_t>();
  const int32_t *rg = tile_ranges.data_ptr<int32_t>(), *ids = sorted_ids.data_ptr<int32_t>();
  float *o = out.data_ptr<float>(), *a_img = alpha_img.data_ptr<float>(), *fT = finalT.data_ptr<float>();
  int32_t *nc = ncon.data_ptr<int32_t>(), *tki = tk_ids.data_ptr<int32_t>();
  float* tkw = tk_w.data_ptr<float>();
  const int KS = std::max(K, 1);
  // pixel_mask [H, W] uint8 (or empty: every pixel): only the pixels set are composited; the others start
  // done and come out empty (alpha 0, no contributor). A pixel's result never depends on another pixel's,
  // so the pixels set get the bits a full render gives them; a tile stops once its pixels set are done.
  const bool masked = pixel_mask.numel() > 0;
  if (masked)
    TORCH_CHECK(pixel_mask.device().is_cpu() && pixel_mask.scalar_type() == torch::kUInt8 && pixel_mask.is_contiguous() &&
                pixel_mask.dim() == 2 && pixel_mask.size(0) == height && pixel_mask.size(1) == width,
                "pixel_mask must be a contiguous CPU uint8 [H, W] tensor (or empty)");
  const uint8_t* pmask = masked ? pixel_mask.data_ptr<uint8_t>() : nullptr;
  const std::vector<float> pminv = power_floor(op, means2d.size(0));
  const float* pmin = pminv.data();
  const std::vector<Reach> ev = reach(cn, pmin, rad, means2d.size(0));
  // Gaussian-major within a tile: each Gaussian's parameters are read once per tile and every pixel
  // of the tile is updated in order; per pixel this is exactly the front-to-back loop of 3DGS.
#pragma omp parallel
  {
    constexpr int TT = TILE * TILE;
    // per pixel of the tile: transmittance, done flag, one past its last composited entry; the
    // accumulated features channel-major (acc[c * TT + k]) so that a row's update vectorises
    // (+ LANES: a row is processed in whole groups of LANES pixels, the lanes past its end masked)
    std::vector<float> Tpx(TT + LANES), acc((size_t)TT * C + LANES), lkw((size_t)TT * KS);
    std::vector<int32_t> last(TT + LANES), lki((size_t)TT * KS), done(TT + LANES), live(TILE);
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < tx * ty; ++t) {
      float pw[TILE], gs[TILE], wv[TILE];
      int32_t cv[TILE];
      const int bx = (t % tx) * TILE, by = (t / tx) * TILE;
      const int tw = std::min<int>(TILE, width - bx), th = std::min<int>(TILE, height - by);
      const int npx = tw * th;
      const int s0 = rg[2 * t], s1 = rg[2 * t + 1];
      std::fill(Tpx.begin(), Tpx.begin() + npx, 1.0f);
      std::fill(acc.begin(), acc.end(), 0.0f);
      std::fill(last.begin(), last.begin() + npx, s0);
      std::fill(done.begin(), done.begin() + npx, 0);
      std::fill(lkw.begin(), lkw.begin() + (size_t)npx * KS, 0.0f);
      std::fill(lki.begin(), lki.begin() + (size_t)npx * KS, -1);
      int active = npx;
      for (int ly = 0; ly < th; ++ly) live[ly] = tw;  // pixels of the row not done yet
      if (masked) {
        active = 0;
        for (int ly = 0; ly < th; ++ly) {
          live[ly] = 0;
          for (int lx = 0; lx < tw; ++lx) {
            const int on = pmask[(int64_t)(by + ly) * width + bx + lx] != 0;
            done[ly * tw + lx] = !on;
            live[ly] += on;
          }
          active += live[ly];
        }
      }
      for (int j = s0; j < s1 && active > 0; ++j) {
        const int g = ids[j];
        const float mx = m[2 * g], my = m[2 * g + 1];
        const float ca = cn[3 * g], cb = cn[3 * g + 1], cc = cn[3 * g + 2], og = op[g], pm = pmin[g];
        const float* fg = f + (int64_t)g * C;
        int lx0, lx1, ly0, ly1;
        pixel_box(mx, my, ev[g], bx, by, tw, th, lx0, lx1, ly0, ly1);
        for (int ly = ly0; ly < ly1; ++ly) {
          if (live[ly] == 0) continue;  // every pixel of the row done: nothing would change
          const float dy = (float)(by + ly) - my;
          int sx0 = lx0, sx1 = lx1;
          row_span(ev[g], mx, dy, bx, sx0, sx1);
          if (sx0 >= sx1) continue;
          const int n = sx1 - sx0, k0 = ly * tw + sx0, n4 = (n + LANES - 1) / LANES * LANES;
          row_exp(ca, cb, cc, mx, dy, bx + sx0, n4, pw, gs);
          // each pixel of the row, branch-free (it vectorises): a pixel not done takes the Gaussian
          // where power >= pmin and alpha >= 1/255; one whose transmittance would drop below T_MIN
          // is done instead (3DGS' rule: it stops before that Gaussian)
          int ended = 0, taken = 0;
#pragma omp simd reduction(+ : ended) reduction(| : taken)
          for (int i = 0; i < n4; ++i) {
            const int k = k0 + i;
            const float power = pw[i];
            const float alpha = std::min(ALPHA_MAX, og * gs[i]);
            const float T = Tpx[k], test_T = T * (1.0f - alpha);
            const int take = (i < n) & (done[k] == 0) & !(power > 0.0f) & !(power < pm) & !(alpha < ALPHA_MIN);
            const int end = take & (test_T < T_MIN);
            const int add = take & (test_T >= T_MIN);
            done[k] |= end;
            ended += end;
            taken |= add;
            wv[i] = alpha * T;
            cv[i] = add;
            Tpx[k] = add ? test_T : T;
            last[k] = add ? j + 1 : last[k];
          }
          active -= ended;
          live[ly] -= ended;
          if (!taken) continue;
          for (int c = 0; c < C; ++c) {
            const float fc = fg[c];
            float* a = acc.data() + (size_t)c * TT + k0;
            for (int i = 0; i < n4; ++i) a[i] = cv[i] ? a[i] + wv[i] * fc : a[i];  // padded lanes: cv = 0
          }
          if (K > 0) {
            for (int i = 0; i < n; ++i) {
              if (!cv[i]) continue;
              const float w = wv[i];
              int32_t* pk_i = lki.data() + (size_t)(k0 + i) * KS;
              float* pk_w = lkw.data() + (size_t)(k0 + i) * KS;
              if (w > pk_w[K - 1]) {  // keep the K largest weights, sorted descending
                int q = K - 1;
                while (q > 0 && pk_w[q - 1] < w) { pk_w[q] = pk_w[q - 1]; pk_i[q] = pk_i[q - 1]; --q; }
                pk_w[q] = w; pk_i[q] = g;
              }
            }
          }
        }
      }
      for (int ly = 0; ly < th; ++ly) {
        for (int lx = 0; lx < tw; ++lx) {
          const int k = ly * tw + lx;
          const int64_t pix = (int64_t)(by + ly) * width + bx + lx;
          float* op_px = o + pix * C;
          for (int c = 0; c < C; ++c) op_px[c] = acc[(size_t)c * TT + k] + Tpx[k] * bgp[c];
          a_img[pix] = 1.0f - Tpx[k];
          fT[pix] = Tpx[k];
          nc[pix] = last[k];
          if (K > 0) {
            std::copy(lkw.begin() + (size_t)k * KS, lkw.begin() + (size_t)(k + 1) * KS, tkw + pix * KS);
            std::copy(lki.begin() + (size_t)k * KS, lki.begin() + (size_t)(k + 1) * KS, tki + pix * KS);
          }
        }
      }
    }
  }
  if (K == 0) {
    tk_ids = tk_ids.narrow(2, 0, 0);
    tk_w = tk_w.narrow(2, 0, 0);
  }
  return {out, alpha_img, finalT, ncon, tk_ids, tk_w};
}

// Backward. grad_out [H, W, C], grad_alpha [H, W]. Returns grads of
// (means2d [N, 2], conics [N, 3], opacities [N], feats [N, C]).
std::vector<torch::Tensor> rasterize_backward(torch::Tensor means2d, torch::Tensor conics, torch::Tensor opacities,
                                              torch::Tensor feats, torch::Tensor radii, torch::Tensor bg,
                                              torch::Tensor tile_ranges,
                                              torch::Tensor sorted_ids, torch::Tensor finalT, torch::Tensor ncon,
                                              torch::Tensor grad_out, torch::Tensor grad_alpha, int64_t width,
                                              int64_t height) {
  check_cpu_f32(grad_out, "grad_out");
  check_cpu_f32(grad_alpha, "grad_alpha");
  const int64_t N = means2d.size(0);
  const int C = feats.size(1);
  const int tx = (width + TILE - 1) / TILE, ty = (height + TILE - 1) / TILE;
  const int P = 6 + C;  // per-Gaussian grad slots: mean(2) conic(3) opacity(1) feats(C)
  const int64_t M = sorted_ids.size(0);
  const float* m = means2d.data_ptr<float>();
  const int32_t* rad = radii.data_ptr<int32_t>();
  const float *cn = conics.data_ptr<float>(), *op = opacities.data_ptr<float>();
  const std::vector<float> pminv = power_floor(op, N);
  const float* pmin = pminv.data();
  const std::vector<Reach> ev = reach(cn, pmin, rad, N);
  // One row of P gradient slots per (tile, Gaussian) pair, Gaussian-major: Gaussian g's rows start at
  // at[g].first, one per tile of its tile_rect in row-major (= increasing tile) order. A pair's row is
  // written only by the one thread that runs its tile, whatever the schedule, and only where the
  // pair contributes (hit = 1); rows with hit = 0 are never read, so the rows need no initialisation.
  TORCH_CHECK(M < INT32_MAX, "too many (tile, Gaussian) pairs");
  struct Rows { int32_t first, x0, y0, w; };  // w = x1 - x0 of the Gaussian's tile_rect
  std::vector<Rows> at(N + 1);
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < N; ++i) {
    int x0, x1, y0, y1;
    tile_rect(m[2 * i], m[2 * i + 1], rad[i], ev[i], tx, ty, x0, x1, y0, y1);
    at[i] = {(x1 - x0) * (y1 - y0), x0, y0, x1 - x0};
  }
  int64_t n_rows = 0;  // areas to offsets (serial: integers, any order would do)
  for (int64_t i = 0; i < N; ++i) {
    const int32_t area = at[i].first;
    at[i].first = (int32_t)n_rows;
    n_rows += area;
  }
  at[N] = {(int32_t)n_rows, 0, 0, 0};
  TORCH_CHECK(n_rows == M, "sorted_ids does not come from bin_and_sort of these means2d / radii");
  std::unique_ptr<float[]> rows(new float[(size_t)std::max<int64_t>(M, 1) * P]);
  float* E = rows.get();
  std::vector<uint8_t> hit(std::max<int64_t>(M, 1), 0);
  // the row index of Gaussian g in tile (cx, cy)
  auto row = [&](int g, int cx, int cy) {
    const Rows& a = at[g];
    return (int64_t)a.first + (int64_t)(cy - a.y0) * a.w + (cx - a.x0);
  };
  const float *f = feats.data_ptr<float>(), *bgp = bg.data_ptr<float>();
  const int32_t *rg = tile_ranges.data_ptr<int32_t>(), *ids = sorted_ids.data_ptr<int32_t>();
  const float *fT = finalT.data_ptr<float>(), *go = grad_out.data_ptr<float>(), *ga = grad_alpha.data_ptr<float>();
  const int32_t* nc = ncon.data_ptr<int32_t>();
#pragma omp parallel
  {
    std::vector<float> Tpx(TILE * TILE), behind((size_t)TILE * TILE * C), behind_a(TILE * TILE), gl(P);
    std::vector<int32_t> ncl(TILE * TILE);
    float pw[TILE], gs[TILE];
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < tx * ty; ++t) {
      const int cx = t % tx, cy = t / tx, bx = cx * TILE, by = cy * TILE;
      const int tw = std::min<int>(TILE, width - bx), th = std::min<int>(TILE, height - by);
      const int s0 = rg[2 * t];
      int jmax = s0;
      for (int ly = 0; ly < th; ++ly)
        for (int lx = 0; lx < tw; ++lx) {
          const int k = ly * tw + lx;
          const int64_t pix = (int64_t)(by + ly) * width + bx + lx;
          Tpx[k] = fT[pix];
          ncl[k] = nc[pix];
          jmax = std::max(jmax, ncl[k]);
          for (int c = 0; c < C; ++c) behind[(size_t)k * C + c] = bgp[c];
          behind_a[k] = 0.0f;
        }
      // back to front: each pixel sees the Gaussians it composited, in reverse order (the entries
      // behind every pixel's last one get no gradient and keep hit = 0)
      for (int j = jmax - 1; j >= s0; --j) {
        const int g = ids[j];
        const float mx = m[2 * g], my = m[2 * g + 1];
        const float ca = cn[3 * g], cb = cn[3 * g + 1], cc = cn[3 * g + 2], og = op[g], pm = pmin[g];
        const float* fg = f + (int64_t)g * C;
        std::fill(gl.begin(), gl.end(), 0.0f);
        bool touched = false;
        int lx0, lx1, ly0, ly1;
        pixel_box(mx, my, ev[g], bx, by, tw, th, lx0, lx1, ly0, ly1);
        for (int ly = ly0; ly < ly1; ++ly) {
          const float dy = (float)(by + ly) - my;
          int sx0 = lx0, sx1 = lx1;
          row_span(ev[g], mx, dy, bx, sx0, sx1);
          if (sx0 >= sx1) continue;
          row_exp(ca, cb, cc, mx, dy, bx + sx0, sx1 - sx0, pw, gs);
          for (int lx = sx0; lx < sx1; ++lx) {
            const int k = ly * tw + lx;
            if (j >= ncl[k]) continue;
            const float dx = (float)(bx + lx) - mx;
            const float power = pw[lx - sx0];
            if (power > 0.0f || power < pm) continue;
            const float Gs = gs[lx - sx0];
            const float raw = og * Gs;
            const float alpha = std::min(ALPHA_MAX, raw);
            if (alpha < ALPHA_MIN) continue;
            touched = true;
            const int64_t pix = (int64_t)(by + ly) * width + bx + lx;
            const float* dout = go + pix * C;
            float T = Tpx[k] / (1.0f - alpha);
            Tpx[k] = T;
            const float w = alpha * T;
            float* bk = behind.data() + (size_t)k * C;
            float dalpha = 0.0f;
            for (int c = 0; c < C; ++c) {
              gl[6 + c] += w * dout[c];
              dalpha += (fg[c] - bk[c]) * dout[c];
              bk[c] = alpha * fg[c] + (1.0f - alpha) * bk[c];
            }
            dalpha += (1.0f - behind_a[k]) * ga[pix];
            behind_a[k] = alpha + (1.0f - alpha) * behind_a[k];
            dalpha *= T;
            if (raw >= ALPHA_MAX) continue;  // clamped: no gradient to opacity or shape
            gl[5] += Gs * dalpha;
            const float dpow = raw * dalpha;
            gl[0] += dpow * (ca * dx + cb * dy);
            gl[1] += dpow * (cb * dx + cc * dy);
            gl[2] += dpow * (-0.5f * dx * dx);
            gl[3] += dpow * (-dx * dy);
            gl[4] += dpow * (-0.5f * dy * dy);
          }
        }
        if (touched) {
          const int64_t k = row(g, cx, cy);
          std::copy(gl.begin(), gl.end(), E + (size_t)k * P);
          hit[k] = 1;
        }
      }
    }
  }
  // each Gaussian's hit rows, summed in increasing tile order, in parallel over Gaussians
  auto gm = torch::empty({N, 2}, torch::dtype(torch::kFloat32));
  auto gc = torch::empty({N, 3}, torch::dtype(torch::kFloat32));
  auto gop = torch::empty({N}, torch::dtype(torch::kFloat32));
  auto gf = torch::empty({N, C}, torch::dtype(torch::kFloat32));
  float *pm = gm.data_ptr<float>(), *pc = gc.data_ptr<float>(), *po = gop.data_ptr<float>(), *pf = gf.data_ptr<float>();
#pragma omp parallel
  {
    std::vector<float> acc(P);
#pragma omp for schedule(static)
    for (int64_t i = 0; i < N; ++i) {
      std::fill(acc.begin(), acc.end(), 0.0f);
      for (int64_t k = at[i].first; k < at[i + 1].first; ++k) {
        if (!hit[k]) continue;
        const float* Gk = E + (size_t)k * P;
        for (int q = 0; q < P; ++q) acc[q] += Gk[q];
      }
      pm[2 * i] = acc[0]; pm[2 * i + 1] = acc[1];
      pc[3 * i] = acc[2]; pc[3 * i + 1] = acc[3]; pc[3 * i + 2] = acc[4];
      po[i] = acc[5];
      for (int c = 0; c < C; ++c) pf[i * C + c] = acc[6 + c];
    }
  }
  return {gm, gc, gop, gf};
}

void register_icp(pybind11::module& mod);      // icp_cpu.cpp
void register_project(pybind11::module& mod);  // project_cpu.cpp
void register_monoem(pybind11::module& mod);   // monoem_cpu.cpp
void register_prior(pybind11::module& mod);    // prior_cpu.cpp
void register_knn(pybind11::module& mod);      // knn_cpu.cpp

PYBIND11_MODULE(TORCH_EXTENSION_NAME, mod) {
  mod.def("bin_and_sort", &bin_and_sort, "bin Gaussians into 16x16 tiles, sort each tile by depth");
  mod.def("rasterize_forward", &rasterize_forward, "tile-based alpha compositing, forward");
  mod.def("rasterize_backward", &rasterize_backward, "tile-based alpha compositing, backward");
  register_icp(mod);
  register_project(mod);
  register_monoem(mod);
  register_prior(mod);
  register_knn(mod);
}
