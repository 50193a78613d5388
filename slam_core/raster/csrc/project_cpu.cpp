// EWA projection of 3D Gaussians to image-plane Gaussians on the CPU, forward and its analytic
// backward (the chain rule of slam_core/raster/project.py's formulas, which stay the reference):
//
//   p = R m + t (camera frame), zc = z if z > near else 1,
//   J = [[fx / zc, 0, -fx tx / zc^2], [0, fy / zc, -fy ty / zc^2]], tx = clamp(x / zc, +-lim_x) zc (3DGS),
//   Sigma = M M^T, M = R(q / |q|) diag(s); Sigma_c = R Sigma R^T; cov2 = J Sigma_c J^T,
//   (a, b, c) = (cov2_00 + dilation, cov2_01, cov2_11 + dilation), det = a c - b^2,
//   conic = (c, -b, a) / det (det taken as 1 where the Gaussian is behind near or det <= 1e-12),
//   means2d = (fx x / zc + cx, fy y / zc + cy), depth = z,
//   radius = ceil(3 sqrt(lambda_max)), lambda_max = mid + sqrt(max(mid^2 - det, 0.1)), 0 where culled.
//
// Each Gaussian is computed in double and its outputs rounded to float32 (torch's float32 autograd
// rounds every intermediate instead: the two agree to float32 precision). The pose gradient (R, t of
// T_cam_world) is a sum over Gaussians: summed in double per fixed block of 1024 Gaussians and the
// blocks in order, so it is bitwise independent of the thread count.
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace {

struct Cam {
  double R[9], t[3], fx, fy, cx, cy, lim_x, lim_y, near, dil;
  int64_t w, h;
};

Cam make_cam(const torch::Tensor& T_cw, double fx, double fy, double cx, double cy, int64_t w, int64_t h,
             double near, double dil) {
  TORCH_CHECK(T_cw.dim() == 2 && T_cw.size(0) == 4 && T_cw.size(1) == 4, "T_cam_world must be [4, 4]");
  auto T = T_cw.to(torch::kFloat64).contiguous();
  const double* p = T.data_ptr<double>();
  Cam c;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) c.R[3 * i + j] = p[4 * i + j];
    c.t[i] = p[4 * i + 3];
  }
  c.fx = fx; c.fy = fy; c.cx = cx; c.cy = cy; c.w = w; c.h = h; c.near = near; c.dil = dil;
  // as project.py: 1.3 x the image extent, computed in Python's double, then rounded to the tensors' float32
  c.lim_x = (double)(float)(1.3 * std::max(cx + 0.5, (double)w - 0.5 - cx) / fx);
  c.lim_y = (double)(float)(1.3 * std::max(cy + 0.5, (double)h - 0.5 - cy) / fy);
  return c;
}

void check_gaussians(const torch::Tensor& m, const torch::Tensor& q, const torch::Tensor& s) {
  for (auto* t : {&m, &q, &s}) {
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == torch::kFloat32 && t->is_contiguous(),
                "project_cpu: means, quats and scales must be contiguous float32 CPU tensors");
  }
  const int64_t n = m.size(0);
  TORCH_CHECK(m.dim() == 2 && m.size(1) == 3 && q.dim() == 2 && q.size(0) == n && q.size(1) == 4 && s.dim() == 2 &&
              s.size(0) == n && s.size(1) == 3, "project_cpu: means [N, 3], quats [N, 4], scales [N, 3]");
}

// The forward quantities of one Gaussian the backward needs again.
struct Fwd {
  double m[3], p[3], zc, ux, uy, tx, ty, J00, J02, J11, J12;
  double qn[4], qnorm, Rq[9], s[3], M[9], S[9], Sc[9];
  double a, b, c, det;
  bool in_front, clamp_x, clamp_y, ok;
};

inline void forward_one(const Cam& cam, const float* m, const float* q, const float* s, Fwd& f) {
  const double* R = cam.R;
  for (int i = 0; i < 3; ++i) f.m[i] = m[i];
  for (int i = 0; i < 3; ++i) f.p[i] = R[3 * i] * f.m[0] + R[3 * i + 1] * f.m[1] + R[3 * i + 2] * f.m[2] + cam.t[i];
  const double x = f.p[0], y = f.p[1], z = f.p[2];
  f.in_front = z > cam.near;
  f.zc = f.in_front ? z : 1.0;
  const double zc = f.zc, u = x / zc, v = y / zc;
  f.clamp_x = !(u >= -cam.lim_x && u <= cam.lim_x);  // torch's clamp passes the gradient on the bounds
  f.clamp_y = !(v >= -cam.lim_y && v <= cam.lim_y);
  f.ux = std::min(std::max(u, -cam.lim_x), cam.lim_x);
  f.uy = std::min(std::max(v, -cam.lim_y), cam.lim_y);
  f.tx = f.ux * zc;
  f.ty = f.uy * zc;
  f.J00 = cam.fx / zc;
  f.J02 = -cam.fx * f.tx / (zc * zc);
  f.J11 = cam.fy / zc;
  f.J12 = -cam.fy * f.ty / (zc * zc);
  f.qnorm = std::sqrt((double)q[0] * q[0] + (double)q[1] * q[1] + (double)q[2] * q[2] + (double)q[3] * q[3]);
  for (int i = 0; i < 4; ++i) f.qn[i] = q[i] / f.qnorm;
  const double w = f.qn[0], qx = f.qn[1], qy = f.qn[2], qz = f.qn[3];
  double* Rq = f.Rq;
  Rq[0] = 1 - 2 * (qy * qy + qz * qz); Rq[1] = 2 * (qx * qy - qz * w);       Rq[2] = 2 * (qx * qz + qy * w);
  Rq[3] = 2 * (qx * qy + qz * w);       Rq[4] = 1 - 2 * (qx * qx + qz * qz); Rq[5] = 2 * (qy * qz - qx * w);
  Rq[6] = 2 * (qx * qz - qy * w);       Rq[7] = 2 * (qy * qz + qx * w);       Rq[8] = 1 - 2 * (qx * qx + qy * qy);
  for (int j = 0; j < 3; ++j) f.s[j] = s[j];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) f.M[3 * i + j] = Rq[3 * i + j] * f.s[j];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      f.S[3 * i + j] = f.M[3 * i] * f.M[3 * j] + f.M[3 * i + 1] * f.M[3 * j + 1] + f.M[3 * i + 2] * f.M[3 * j + 2];
  double RS[9];  // R Sigma
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) RS[3 * i + j] = R[3 * i] * f.S[j] + R[3 * i + 1] * f.S[3 + j] + R[3 * i + 2] * f.S[6 + j];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) f.Sc[3 * i + j] = RS[3 * i] * R[3 * j] + RS[3 * i + 1] * R[3 * j + 1] + RS[3 * i + 2] * R[3 * j + 2];
  const double* C = f.Sc;
  // cov2 = J Sigma_c J^T with J0 = (J00, 0, J02), J1 = (0, J11, J12)
  const double c00 = f.J00 * (C[0] * f.J00 + C[2] * f.J02) + f.J02 * (C[6] * f.J00 + C[8] * f.J02);
  const double c01 = f.J00 * (C[1] * f.J11 + C[2] * f.J12) + f.J02 * (C[7] * f.J11 + C[8] * f.J12);
  const double c11 = f.J11 * (C[4] * f.J11 + C[5] * f.J12) + f.J12 * (C[7] * f.J11 + C[8] * f.J12);
  f.a = c00 + cam.dil;
  f.b = c01;
  f.c = c11 + cam.dil;
  f.det = f.a * f.c - f.b * f.b;
  f.ok = f.in_front && f.det > 1e-12;
}

void check_camera(double fx, double fy, int64_t w, int64_t h) {
  TORCH_CHECK(fx > 0 && fy > 0 && std::isfinite(fx) && std::isfinite(fy), "project_cpu: focal lengths must be > 0");
  TORCH_CHECK(w > 0 && h > 0, "project_cpu: image size must be > 0");
}

}  // namespace

// Returns (means2d [N, 2], conics [N, 3], depths [N], radii [N] int32), float32.
std::vector<torch::Tensor> project_forward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                           torch::Tensor T_cw, double fx, double fy, double cx, double cy,
                                           int64_t width, int64_t height, double near, double dilation) {
  check_gaussians(means, quats, scales);
  check_camera(fx, fy, width, height);
  const Cam cam = make_cam(T_cw, fx, fy, cx, cy, width, height, near, dilation);
  const int64_t n = means.size(0);
  auto f32 = torch::dtype(torch::kFloat32);
  auto m2 = torch::empty({n, 2}, f32), con = torch::empty({n, 3}, f32), dep = torch::empty({n}, f32);
  auto rad = torch::empty({n}, torch::dtype(torch::kInt32));
  const float *pm = means.data_ptr<float>(), *pq = quats.data_ptr<float>(), *ps = scales.data_ptr<float>();
  float *om = m2.data_ptr<float>(), *oc = con.data_ptr<float>(), *od = dep.data_ptr<float>();
  int32_t* orad = rad.data_ptr<int32_t>();
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    Fwd f;
    forward_one(cam, pm + 3 * i, pq + 4 * i, ps + 3 * i, f);
    const double ds = f.ok ? f.det : 1.0;
    oc[3 * i] = (float)(f.c / ds);
    oc[3 * i + 1] = (float)(-f.b / ds);
    oc[3 * i + 2] = (float)(f.a / ds);
    const double mx = cam.fx * f.p[0] / f.zc + cam.cx, my = cam.fy * f.p[1] / f.zc + cam.cy;
    om[2 * i] = (float)mx;
    om[2 * i + 1] = (float)my;
    od[i] = (float)f.p[2];
    const double mid = 0.5 * (f.a + f.c);
    const double lam = mid + std::sqrt(std::max(mid * mid - f.det, 0.1));
    const double r = std::ceil(3.0 * std::sqrt(lam));
    const bool on_image = (mx + r > -0.5) && (mx - r < cam.w - 0.5) && (my + r > -0.5) && (my - r < cam.h - 0.5);
    const bool keep = f.ok && on_image && std::isfinite(r);
    orad[i] = keep ? (int32_t)std::min(r, 1e9) : 0;
  }
  return {m2, con, dep, rad};
}

// Gradients of (means [N, 3], quats [N, 4], scales [N, 3], T_cam_world [4, 4] float64) from those of
// (means2d [N, 2], conics [N, 3], depths [N]).
std::vector<torch::Tensor> project_backward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                            torch::Tensor T_cw, double fx, double fy, double cx, double cy,
                                            int64_t width, int64_t height, double near, double dilation,
                                            torch::Tensor g_means2d, torch::Tensor g_conics, torch::Tensor g_depths) {
  check_gaussians(means, quats, scales);
  check_camera(fx, fy, width, height);
  const int64_t n = means.size(0);
  for (auto* t : {&g_means2d, &g_conics, &g_depths})
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == torch::kFloat32 && t->is_contiguous() && t->size(0) == n,
                "project_cpu: output gradients must be contiguous float32 CPU tensors of the Gaussians");
  const Cam cam = make_cam(T_cw, fx, fy, cx, cy, width, height, near, dilation);
  const double* R = cam.R;
  auto f32 = torch::dtype(torch::kFloat32);
  auto gm = torch::empty({n, 3}, f32), gq = torch::empty({n, 4}, f32), gs = torch::empty({n, 3}, f32);
  const float *pm = means.data_ptr<float>(), *pq = quats.data_ptr<float>(), *ps = scales.data_ptr<float>();
  const float *g2 = g_means2d.data_ptr<float>(), *gc = g_conics.data_ptr<float>(), *gd = g_depths.data_ptr<float>();
  float *om = gm.data_ptr<float>(), *oq = gq.data_ptr<float>(), *os = gs.data_ptr<float>();
  constexpr int64_t BLOCK = 1024;
  const int64_t nb = (n + BLOCK - 1) / BLOCK;
  std::vector<double> part((size_t)std::max<int64_t>(nb, 1) * 12, 0.0);  // per block: dR (9), dt (3)
#pragma omp parallel for schedule(static)
  for (int64_t blk = 0; blk < nb; ++blk) {
    double* acc = part.data() + 12 * blk;
    for (int64_t i = blk * BLOCK; i < std::min(n, (blk + 1) * BLOCK); ++i) {
      Fwd f;
      forward_one(cam, pm + 3 * i, pq + 4 * i, ps + 3 * i, f);
      const double g0 = gc[3 * i], g1 = gc[3 * i + 1], g2c = gc[3 * i + 2];
      // conic = (c, -b, a) / ds
      double ga, gb, gcc;
      if (f.ok) {
        const double D = f.det, dD = -(g0 * f.c - g1 * f.b + g2c * f.a) / (D * D);
        ga = g2c / D + dD * f.c;
        gb = -g1 / D - 2.0 * f.b * dD;
        gcc = g0 / D + dD * f.a;
      } else {
        ga = g2c; gb = -g1; gcc = g0;
      }
      // cov2_00 = J0 Sc J0^T, cov2_01 = J0 Sc J1^T, cov2_11 = J1 Sc J1^T
      const double J0[3] = {f.J00, 0.0, f.J02}, J1[3] = {0.0, f.J11, f.J12};
      const double* C = f.Sc;
      double CJ0[3], CJ1[3];
      for (int k = 0; k < 3; ++k) {
        CJ0[k] = C[3 * k] * J0[0] + C[3 * k + 1] * J0[1] + C[3 * k + 2] * J0[2];
        CJ1[k] = C[3 * k] * J1[0] + C[3 * k + 1] * J1[1] + C[3 * k + 2] * J1[2];
      }
      double dSc[9];
      for (int j = 0; j < 3; ++j)
        for (int k = 0; k < 3; ++k) dSc[3 * j + k] = ga * J0[j] * J0[k] + gb * J0[j] * J1[k] + gcc * J1[j] * J1[k];
      const double dJ00 = 2.0 * ga * CJ0[0] + gb * CJ1[0], dJ02 = 2.0 * ga * CJ0[2] + gb * CJ1[2];
      const double dJ11 = gb * CJ0[1] + 2.0 * gcc * CJ1[1], dJ12 = gb * CJ0[2] + 2.0 * gcc * CJ1[2];
      // Sc = R S R^T: dS = R^T dSc R; dR += (dSc + dSc^T) R S
      double sym[9], dS[9], tmp[9];
      for (int j = 0; j < 3; ++j)
        for (int k = 0; k < 3; ++k) sym[3 * j + k] = dSc[3 * j + k] + dSc[3 * k + j];
      for (int j = 0; j < 3; ++j)  // tmp = dSc R
        for (int k = 0; k < 3; ++k) tmp[3 * j + k] = dSc[3 * j] * R[k] + dSc[3 * j + 1] * R[3 + k] + dSc[3 * j + 2] * R[6 + k];
      for (int j = 0; j < 3; ++j)  // dS = R^T tmp
        for (int k = 0; k < 3; ++k) dS[3 * j + k] = R[j] * tmp[k] + R[3 + j] * tmp[3 + k] + R[6 + j] * tmp[6 + k];
      double RS[9];
      for (int j = 0; j < 3; ++j)
        for (int k = 0; k < 3; ++k) RS[3 * j + k] = R[3 * j] * f.S[k] + R[3 * j + 1] * f.S[3 + k] + R[3 * j + 2] * f.S[6 + k];
      double dR[9];
      for (int j = 0; j < 3; ++j)
        for (int k = 0; k < 3; ++k) dR[3 * j + k] = sym[3 * j] * RS[k] + sym[3 * j + 1] * RS[3 + k] + sym[3 * j + 2] * RS[6 + k];
      // S = M M^T: dM = (dS + dS^T) M; M = Rq diag(s)
      double dM[9];
      for (int j = 0; j < 3; ++j)
        for (int k = 0; k < 3; ++k)
          dM[3 * j + k] = (dS[3 * j] + dS[j]) * f.M[k] + (dS[3 * j + 1] + dS[3 + j]) * f.M[3 + k] +
                          (dS[3 * j + 2] + dS[6 + j]) * f.M[6 + k];
      double dRq[9];
      for (int k = 0; k < 3; ++k) {
        os[3 * i + k] = (float)(dM[k] * f.Rq[k] + dM[3 + k] * f.Rq[3 + k] + dM[6 + k] * f.Rq[6 + k]);
        for (int j = 0; j < 3; ++j) dRq[3 * j + k] = dM[3 * j + k] * f.s[k];
      }
      const double w = f.qn[0], x = f.qn[1], y = f.qn[2], z = f.qn[3];
      const double* d = dRq;
      double gw = 2 * (-z * d[1] + y * d[2] + z * d[3] - x * d[5] - y * d[6] + x * d[7]);
      double gx = 2 * (y * d[1] + z * d[2] + y * d[3] - 2 * x * d[4] - w * d[5] + z * d[6] + w * d[7] - 2 * x * d[8]);
      double gy = 2 * (-2 * y * d[0] + x * d[1] + w * d[2] + x * d[3] + z * d[5] - w * d[6] + z * d[7] - 2 * y * d[8]);
      double gz = 2 * (-2 * z * d[0] - w * d[1] + x * d[2] + w * d[3] - 2 * z * d[4] + y * d[5] + x * d[6] + y * d[7]);
      const double dot = w * gw + x * gx + y * gy + z * gz;
      oq[4 * i] = (float)((gw - w * dot) / f.qnorm);
      oq[4 * i + 1] = (float)((gx - x * dot) / f.qnorm);
      oq[4 * i + 2] = (float)((gy - y * dot) / f.qnorm);
      oq[4 * i + 3] = (float)((gz - z * dot) / f.qnorm);
      // J and the mean: through zc, tx, ty, x, y
      const double zc = f.zc, px = f.p[0], py = f.p[1];
      double dzc = -cam.fx / (zc * zc) * dJ00 - cam.fy / (zc * zc) * dJ11 +
                   2.0 * cam.fx * f.tx / (zc * zc * zc) * dJ02 + 2.0 * cam.fy * f.ty / (zc * zc * zc) * dJ12;
      const double dtx = -cam.fx / (zc * zc) * dJ02, dty = -cam.fy / (zc * zc) * dJ12;
      double dx = 0.0, dy = 0.0, dz = 0.0;
      // t = u zc, u = clamp(x / zc): the chain as torch's autograd takes it (dt -> du = dt zc -> dx = du / zc)
      dzc += dtx * f.ux + dty * f.uy;
      if (!f.clamp_x) { dx += dtx * zc / zc; dzc -= dtx * zc * px / (zc * zc); }
      if (!f.clamp_y) { dy += dty * zc / zc; dzc -= dty * zc * py / (zc * zc); }
      const double gmx = g2[2 * i], gmy = g2[2 * i + 1];
      dx += cam.fx / zc * gmx;
      dy += cam.fy / zc * gmy;
      dzc -= cam.fx * px / (zc * zc) * gmx + cam.fy * py / (zc * zc) * gmy;
      if (f.in_front) dz += dzc;
      dz += gd[i];
      const double dp[3] = {dx, dy, dz};
      for (int k = 0; k < 3; ++k) om[3 * i + k] = (float)(R[k] * dp[0] + R[3 + k] * dp[1] + R[6 + k] * dp[2]);
      for (int j = 0; j < 3; ++j) {
        for (int k = 0; k < 3; ++k) acc[3 * j + k] += dR[3 * j + k] + dp[j] * f.m[k];
        acc[9 + j] += dp[j];
      }
    }
  }
  auto gT = torch::zeros({4, 4}, torch::dtype(torch::kFloat64));
  double* pT = gT.data_ptr<double>();
  for (int64_t blk = 0; blk < nb; ++blk) {
    const double* acc = part.data() + 12 * blk;
    for (int j = 0; j < 3; ++j) {
      for (int k = 0; k < 3; ++k) pT[4 * j + k] += acc[3 * j + k];
      pT[4 * j + 3] += acc[9 + j];
    }
  }
  return {gm, gq, gs, gT};
}

void register_project(pybind11::module& mod) {
  mod.def("project_forward", &project_forward, "EWA projection of 3D Gaussians, forward");
  mod.def("project_backward", &project_backward, "EWA projection of 3D Gaussians, backward");
}
