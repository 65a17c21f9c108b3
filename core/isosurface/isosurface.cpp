#include "angiomesh/isosurface/isosurface.h"

#include "angiomesh/util/error.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <unordered_map>

namespace angiomesh::isosurface {
namespace {

constexpr const char* kStage = "isosurface";

// The six tetrahedra of a cube in the Freudenthal triangulation: for each permutation (a,b,c) of
// the axes the chain 0 → e_a → e_a+e_b → (1,1,1). Corners are 3-bit codes (bit n = axis n).
constexpr std::array<std::array<int, 4>, 6> kTets = {{
    {0, 1, 3, 7}, {0, 1, 5, 7}, {0, 2, 3, 7}, {0, 2, 6, 7}, {0, 4, 5, 7}, {0, 4, 6, 7},
}};

class Extractor {
 public:
  Extractor(const Volume& v, const levelset::Result& ls, const Options& o, const StageContext& c)
      : v_(v), ls_(ls), o_(o), ctx_(c) {
    const auto& d = v_.dims;
    for (int code = 0; code < 8; ++code)
      corner_step_[code] = (code & 1) + d[0] * (((code >> 1) & 1) + d[1] * int64_t((code >> 2) & 1));
    flip_ = v_.direction.determinant() < 0;
  }

  Result run() {
    Result r;
    const auto& d = v_.dims;
    std::array<int64_t, 3> lo{d[0], d[1], d[2]}, hi{-1, -1, -1};
    for (int64_t k = 0; k < d[2]; ++k)
      for (int64_t j = 0; j < d[1]; ++j)
        for (int64_t i = 0; i < d[0]; ++i)
          if (ls_.inside[v_.index(i, j, k)]) {
            lo = {std::min(lo[0], i), std::min(lo[1], j), std::min(lo[2], k)};
            hi = {std::max(hi[0], i), std::max(hi[1], j), std::max(hi[2], k)};
          }
    if (hi[0] < 0) throw InvalidInput(kStage, "no vessel found: the level set is empty");
    // About 2.5 vertices per inside voxel on vessel trees: reserving avoids rehashing the map.
    vertex_of_edge_.reserve(static_cast<size_t>(3 * std::max<int64_t>(ls_.conquered, 1)));
    for (int64_t k = std::max<int64_t>(lo[2] - 1, 0); k <= std::min(hi[2], d[2] - 2); ++k) {
      ctx_.cancel.throw_if_cancelled(kStage);
      ctx_.progress(double(k - lo[2] + 1) / double(hi[2] - lo[2] + 2), "marching tetrahedra");
      for (int64_t j = std::max<int64_t>(lo[1] - 1, 0); j <= std::min(hi[1], d[1] - 2); ++j)
        for (int64_t i = std::max<int64_t>(lo[0] - 1, 0); i <= std::min(hi[0], d[0] - 2); ++i)
          cube(v_.index(i, j, k));
    }
    r.mesh.points = std::move(points_);
    r.mesh.faces = std::move(faces_);
    for (const auto& f : r.mesh.faces)
      if (cut_vertex_[f[0]] || cut_vertex_[f[1]] || cut_vertex_[f[2]]) ++r.cut_faces;
    r.intensity_vertices = intensity_vertices_;
    r.cut_vertex.assign(cut_vertex_.begin(), cut_vertex_.end());
    return r;
  }

 private:
  bool inside(int64_t idx) const { return ls_.inside[idx] != 0; }

  void cube(int64_t base) {
    int mask = 0;
    for (int code = 0; code < 8; ++code) mask |= int(inside(base + corner_step_[code])) << code;
    if (mask == 0 || mask == 255) return;
    for (const auto& tet : kTets) tetrahedron(base, tet, mask);
  }

  void tetrahedron(int64_t base, const std::array<int, 4>& tet, int mask) {
    std::array<int, 4> in{}, out{};
    int n_in = 0, n_out = 0;
    for (int c : tet) {
      if (mask & (1 << c)) in[n_in++] = c;
      else out[n_out++] = c;
    }
    if (n_in == 0 || n_out == 0) return;
    if (n_in == 1) {
      triangle(base, in, n_in, out, n_out, {{{in[0], out[0]}, {in[0], out[1]}, {in[0], out[2]}}});
    } else if (n_in == 3) {
      triangle(base, in, n_in, out, n_out, {{{in[0], out[0]}, {in[1], out[0]}, {in[2], out[0]}}});
    } else {
      // Quad ac, ad, bd, bc; split along its shorter diagonal.
      const int a = in[0], b = in[1], c = out[0], dd = out[1];
      const int32_t ac = vertex(base, a, c), ad = vertex(base, a, dd);
      const int32_t bd = vertex(base, b, dd), bc = vertex(base, b, c);
      const bool split_ac_bd = (points_[ac] - points_[bd]).squaredNorm() <=
                               (points_[ad] - points_[bc]).squaredNorm();
      const std::array<std::array<int, 2>, 4> q{{{a, c}, {a, dd}, {b, dd}, {b, c}}};
      if (split_ac_bd) {
        triangle(base, in, n_in, out, n_out, {{q[0], q[1], q[2]}});
        triangle(base, in, n_in, out, n_out, {{q[0], q[2], q[3]}});
      } else {
        triangle(base, in, n_in, out, n_out, {{q[0], q[1], q[3]}});
        triangle(base, in, n_in, out, n_out, {{q[1], q[2], q[3]}});
      }
    }
  }

  static Eigen::Vector3d corner(int code) {
    return Eigen::Vector3d(code & 1, (code >> 1) & 1, (code >> 2) & 1);
  }

  // One triangle whose vertices lie on the given (inside, outside) corner pairs, oriented so its
  // normal points from the inside corners to the outside ones. Orientation is decided on edge
  // midpoints (never degenerate), then mapped through the sign of det(direction).
  void triangle(int64_t base, const std::array<int, 4>& in, int n_in, const std::array<int, 4>& out,
                int n_out, const std::array<std::array<int, 2>, 3>& edges) {
    std::array<Eigen::Vector3d, 3> mid;
    std::array<int32_t, 3> ids{};
    for (int e = 0; e < 3; ++e) {
      mid[e] = 0.5 * (corner(edges[e][0]) + corner(edges[e][1]));
      ids[e] = vertex(base, edges[e][0], edges[e][1]);
    }
    Eigen::Vector3d c_in = Eigen::Vector3d::Zero(), c_out = Eigen::Vector3d::Zero();
    for (int n = 0; n < n_in; ++n) c_in += corner(in[n]) / n_in;
    for (int n = 0; n < n_out; ++n) c_out += corner(out[n]) / n_out;
    const bool outward = (mid[1] - mid[0]).cross(mid[2] - mid[0]).dot(c_out - c_in) > 0;
    if (outward == flip_) std::swap(ids[1], ids[2]);
    faces_.push_back({ids[0], ids[1], ids[2]});
  }

  // The vertex on the grid edge between corners a (inside) and b (outside) of the cube at base.
  int32_t vertex(int64_t base, int a, int b) {
    const int lo_code = std::min(a, b), hi_code = std::max(a, b);  // chain order: lo ⊂ hi
    const int64_t key = (base + corner_step_[lo_code]) * 8 + (hi_code & ~lo_code);
    const auto [it, inserted] = vertex_of_edge_.try_emplace(key, int32_t(points_.size()));
    if (!inserted) return it->second;
    const int64_t x = base + corner_step_[a], y = base + corner_step_[b];
    double t = 0;
    bool cut = false;
    const double fx = v_.data[x], fy = v_.data[y];
    const double ex = ls_.arrival[x], ey = ls_.arrival[y];
    if (fx >= o_.iso_intensity && fy < o_.iso_intensity) {
      t = (fx - o_.iso_intensity) / (fx - fy);
      ++intensity_vertices_;
    } else if (ey > ls_.level) {
      t = std::isfinite(ey) ? (ls_.level - ex) / (ey - ex) : 0.5;
    } else {
      t = o_.cut_fraction;
      cut = true;
    }
    t = std::clamp(t, o_.min_fraction, 1.0 - o_.min_fraction);
    const Eigen::Vector3d p = (1 - t) * corner(a) + t * corner(b);
    const auto& d = v_.dims;
    const Eigen::Vector3d ijk(double(base % d[0]), double((base / d[0]) % d[1]),
                              double(base / (d[0] * d[1])));
    points_.push_back(v_.to_physical(ijk + p));
    cut_vertex_.push_back(cut);
    return it->second;
  }

  const Volume& v_;
  const levelset::Result& ls_;
  const Options& o_;
  const StageContext& ctx_;
  std::array<int64_t, 8> corner_step_{};
  bool flip_ = false;
  std::unordered_map<int64_t, int32_t> vertex_of_edge_;
  std::vector<Eigen::Vector3d> points_;
  std::vector<std::vector<int32_t>> faces_;
  std::vector<bool> cut_vertex_;
  int64_t intensity_vertices_ = 0;
};

}  // namespace

Result run(const Volume& normalized, const levelset::Result& levelset, const Options& options,
           const StageContext& context) {
  if (levelset.inside.size() != size_t(normalized.voxel_count()) ||
      levelset.arrival.size() != levelset.inside.size())
    throw InvalidInput(kStage, "level set and volume sizes differ");
  if (!(options.cut_fraction > 0 && options.cut_fraction < 1))
    throw InvalidInput(kStage, "cut_fraction must be in (0, 1)");
  const auto start = std::chrono::steady_clock::now();
  Extractor extractor(normalized, levelset, options, context);
  Result r = extractor.run();
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return r;
}

}  // namespace angiomesh::isosurface
