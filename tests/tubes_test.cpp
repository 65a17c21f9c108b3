// Stage 8: tube meshes by harmonic rings and Bresenham transitions (core/tubes/tubes.h), on
// cylinders and bent tubes built in code.
#include "angiomesh/tubes/tubes.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/tubes/bresenham.h"
#include "angiomesh/tubes/harmonic.h"
#include "angiomesh/util/error.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <numbers>
#include <set>

namespace angiomesh::tubes {
namespace {

using Eigen::Vector3d;
constexpr double kPi = std::numbers::pi;

// --- Meshes built in code -----------------------------------------------------------------------

// A tube shape: the point at (s in [0,1] along, θ around) and the outward radial direction there.
struct Shape {
  std::function<Vector3d(double s)> centre;
  std::function<Vector3d(double s, double theta)> radial;  // unit, outward
  double radius = 2;
  double length = 0;  // centre line length, mm
  Vector3d at(double s, double theta) const { return centre(s) + radius * radial(s, theta); }
};

Shape straight(double radius, double length) {
  Shape shape;
  shape.centre = [length](double s) { return Vector3d(0, 0, s * length); };
  shape.radial = [](double, double t) { return Vector3d(std::cos(t), std::sin(t), 0); };
  shape.radius = radius;
  shape.length = length;
  return shape;
}

// A quarter of a torus: centre line of radius `bend` in the xy plane.
Shape bent(double radius, double bend, double angle) {
  Shape shape;
  shape.centre = [=](double s) {
    return Vector3d(bend * std::cos(s * angle), bend * std::sin(s * angle), 0);
  };
  shape.radial = [=](double s, double t) {
    const Vector3d n(std::cos(s * angle), std::sin(s * angle), 0), b(0, 0, -1);
    return Vector3d(std::cos(t) * n + std::sin(t) * b);
  };
  shape.radius = radius;
  shape.length = bend * angle;
  return shape;
}

// Deterministic pseudo-random number in [-1, 1] for integer keys.
double noise(uint32_t a, uint32_t b, uint32_t seed) {
  uint32_t h = a * 73856093u ^ b * 19349663u ^ seed * 83492791u;
  h ^= h >> 13, h *= 0x5bd1e995u, h ^= h >> 15;
  return (h & 0xffffff) / static_cast<double>(0x7fffff) - 1;
}

struct TubeSpec {
  Shape shape = straight(2, 20);
  int along = 40;          // cells along the tube
  int around = 48;         // vertices around
  double jitter = 0.25;    // of a cell, interior vertices (θ also on the interface rings)
  bool staggered = false;  // odd rings turned by half a cell: a strip of obtuse triangles
  bool diamond = false;    // staggered, and even rings joined along the tube (needs even `along`):
                           // the long edges face two angles > 90° each (negative weights)
  uint32_t seed = 1;
  int n_l = 12, n_r = 40;
  double left_phase = 0.013, right_phase = 0.37;  // where sample 0 sits on each loop (turns)
  double sample_jitter = 0.2;                     // of a sample spacing
};

// The point at normalised arc length u on the closed polyline p.
Vector3d on_loop(const std::vector<Vector3d>& p, double u) {
  std::vector<double> s{0};
  for (size_t i = 0; i < p.size(); ++i)
    s.push_back(s.back() + (p[(i + 1) % p.size()] - p[i]).norm());
  double target = (u - std::floor(u)) * s.back();
  for (size_t i = 0; i < p.size(); ++i) {
    if (target <= s[i + 1]) {
      const double w = (target - s[i]) / (s[i + 1] - s[i]);
      return p[i] + w * (p[(i + 1) % p.size()] - p[i]);
    }
  }
  return p[0];
}

std::vector<Vector3d> samples_on(const std::vector<Vector3d>& loop, int n, double phase,
                                 double jitter, uint32_t seed) {
  std::vector<Vector3d> out;
  for (int i = 0; i < n; ++i) {
    out.push_back(on_loop(loop, phase + (i + jitter * noise(i, 7, seed)) / n));
  }
  return out;
}

Tube make_tube(const TubeSpec& spec) {
  Tube tube;
  const int A = spec.along, B = spec.around;
  std::vector<std::vector<TriMesh::VertexHandle>> v(A + 1);
  for (int a = 0; a <= A; ++a) {
    for (int b = 0; b < B; ++b) {
      const bool interface = a == 0 || a == A;
      const double offset = (spec.staggered || spec.diamond) && a % 2 == 1 ? 0.5 : 0;
      const double theta = 2 * kPi * (b + offset + spec.jitter * 0.5 * noise(a, b, spec.seed)) / B;
      const double s = (a + (interface ? 0 : spec.jitter * noise(b, a, spec.seed + 1))) / A;
      const Vector3d p = spec.shape.at(s, theta);
      v[a].push_back(tube.mesh.add_vertex({p[0], p[1], p[2]}));
    }
  }
  for (int a = 0; spec.diamond && a < A; a += 2) {
    for (int b = 0; b < B; ++b) {
      const int c = (b + 1) % B, d = (b + B - 1) % B;
      tube.mesh.add_face(v[a][b], v[a][c], v[a + 1][b]);
      tube.mesh.add_face(v[a][b], v[a + 1][b], v[a + 2][b]);
      tube.mesh.add_face(v[a + 1][b], v[a + 2][c], v[a + 2][b]);
      tube.mesh.add_face(v[a][b], v[a + 2][b], v[a + 1][d]);
    }
  }
  for (int a = 0; !spec.diamond && a < A; ++a) {
    for (int b = 0; b < B; ++b) {
      const int c = (b + 1) % B;
      const bool diagonal = spec.staggered ? a % 2 == 0 : noise(a, b, spec.seed + 2) > 0;
      if (diagonal) {
        tube.mesh.add_face(v[a][b], v[a][c], v[a + 1][b]);
        tube.mesh.add_face(v[a][c], v[a + 1][c], v[a + 1][b]);
      } else {
        tube.mesh.add_face(v[a][b], v[a][c], v[a + 1][c]);
        tube.mesh.add_face(v[a][b], v[a + 1][c], v[a + 1][b]);
      }
    }
  }
  // Boundary halfedges run against the faces: decreasing b on ring 0, increasing on ring A.
  std::vector<Vector3d> left, right;
  for (int b = 0; b < B; ++b) {
    const int lb = (B - b) % B;
    tube.left_loop.push_back(v[0][lb].idx());
    tube.right_loop.push_back(v[A][b].idx());
    const auto& pl = tube.mesh.point(v[0][lb]);
    const auto& pr = tube.mesh.point(v[A][b]);
    left.emplace_back(pl[0], pl[1], pl[2]);
    right.emplace_back(pr[0], pr[1], pr[2]);
  }
  tube.left_samples = samples_on(left, spec.n_l, spec.left_phase, spec.sample_jitter, spec.seed);
  tube.right_samples =
      samples_on(right, spec.n_r, spec.right_phase, spec.sample_jitter, spec.seed + 3);
  tube.length = spec.shape.length;
  return tube;
}

// --- Checks ------------------------------------------------------------------------------------

Vector3d point(const PolyMesh& mesh, PolyMesh::VertexHandle v) {
  const auto& p = mesh.point(v);
  return {p[0], p[1], p[2]};
}

// The boundary loop through vertex `start`, in boundary halfedge direction.
std::vector<int> boundary_loop(const PolyMesh& mesh, int start) {
  std::vector<int> loop;
  auto h = mesh.halfedge_handle(PolyMesh::VertexHandle(start));
  if (!mesh.is_boundary(h)) return loop;
  const auto first = h;
  do {
    loop.push_back(mesh.from_vertex_handle(h).idx());
    h = mesh.next_halfedge_handle(h);
  } while (h != first && loop.size() <= mesh.n_vertices());
  return loop;
}

// Checks the output is a cylinder whose boundary loops are exactly the interface samples, in the
// input's direction, and that it is manifold, oriented and free of inverted or degenerate faces.
void expect_cylinder(const Tube& tube, const TubeMesh& result) {
  const mesh::Report report = mesh::report(mesh::to_soup(result.mesh), nullptr, {false});
  EXPECT_EQ(report.euler_characteristic, 0) << "χ of a cylinder";
  EXPECT_EQ(report.boundary_loops, 2);
  EXPECT_TRUE(report.manifold);
  EXPECT_TRUE(report.oriented);
  EXPECT_EQ(report.components, 1);
  EXPECT_EQ(report.inverted_faces, 0);
  EXPECT_EQ(report.degenerate_faces, 0);
  EXPECT_EQ(report.unreferenced_vertices, 0);

  const int n_l = static_cast<int>(tube.left_samples.size());
  const int n_r = static_cast<int>(tube.right_samples.size());
  const auto left = boundary_loop(result.mesh, 0);
  ASSERT_EQ(static_cast<int>(left.size()), n_l) << "left boundary loop = left samples";
  for (int i = 0; i < n_l; ++i) {
    EXPECT_EQ(left[i], i) << "left boundary runs through the samples in the loop's direction";
    EXPECT_EQ(point(result.mesh, PolyMesh::VertexHandle(i)), tube.left_samples[i]);
  }
  const auto right = boundary_loop(result.mesh, n_l);
  ASSERT_EQ(static_cast<int>(right.size()), n_r) << "right boundary loop = right samples";
  for (int j = 0; j < n_r; ++j) {
    EXPECT_EQ(right[j], n_l + j) << "right boundary runs through the samples in loop direction";
    EXPECT_EQ(point(result.mesh, PolyMesh::VertexHandle(n_l + j)), tube.right_samples[j]);
  }
}

// Faces whose (Newell) normal points against the outward direction of the shape: the output is
// oriented as the input exactly when this is 0 (the input is outward by construction).
int64_t faces_facing_inward(const PolyMesh& mesh, const Shape& shape) {
  int64_t count = 0;
  for (const auto fh : mesh.faces()) {
    Vector3d n = Vector3d::Zero(), c = Vector3d::Zero();
    std::vector<Vector3d> p;
    for (const auto v : mesh.fv_range(fh)) p.push_back(point(mesh, v));
    for (size_t i = 0; i < p.size(); ++i) {
      n += p[i].cross(p[(i + 1) % p.size()]);
      c += p[i] / p.size();
    }
    // The nearest centre-line point (dense sampling) gives the outward direction.
    Vector3d best = shape.centre(0);
    for (int k = 1; k <= 400; ++k) {
      const Vector3d q = shape.centre(k / 400.0);
      if ((q - c).norm() < (best - c).norm()) best = q;
    }
    if (n.dot(c - best) <= 0) ++count;
  }
  return count;
}

std::map<int, int64_t> face_sizes(const PolyMesh& mesh) {
  std::map<int, int64_t> sizes;
  for (const auto fh : mesh.faces()) ++sizes[static_cast<int>(mesh.valence(fh))];
  return sizes;
}

// --- Bresenham ----------------------------------------------------------------------------------

TEST(TubesBresenham, LineIsTheRoundedRealLineWithUnitMajorSteps) {
  for (int dx = 0; dx <= 25; ++dx) {
    for (int dy = 0; dy <= 25; ++dy) {
      const auto cells = bresenham_line(dx, dy);
      ASSERT_EQ(cells.size(), static_cast<size_t>(std::max(dx, dy) + 1));
      EXPECT_EQ(cells.front(), (Cell{0, 0}));
      EXPECT_EQ(cells.back(), (Cell{dx, dy}));
      for (size_t k = 1; k < cells.size(); ++k) {
        const int sx = cells[k].x - cells[k - 1].x, sy = cells[k].y - cells[k - 1].y;
        EXPECT_EQ(dx >= dy ? sx : sy, 1) << "major axis advances by one";
        EXPECT_TRUE((dx >= dy ? sy : sx) == 0 || (dx >= dy ? sy : sx) == 1) << "minor by 0 or 1";
      }
      for (const Cell& c : cells) {
        const double error = dx >= dy ? c.y - static_cast<double>(c.x) * dy / std::max(dx, 1)
                                      : c.x - static_cast<double>(c.y) * dx / std::max(dy, 1);
        EXPECT_LE(std::abs(error), 0.5 + 1e-12) << "cell nearest the real line";
      }
    }
  }
  EXPECT_THROW(bresenham_line(-1, 2), InvalidInput);
}

TEST(TubesBresenham, TransitionRingsAreSpreadEvenly) {
  for (int rings = 0; rings <= 40; ++rings) {
    for (int t = 0; t <= rings; ++t) {
      const auto x = transition_rings(rings, t);
      ASSERT_EQ(static_cast<int>(x.size()), t) << rings << " rings, " << t << " transitions";
      for (size_t k = 0; k < x.size(); ++k) {
        EXPECT_GE(x[k], 1);
        EXPECT_LE(x[k], rings);
        if (k > 0) {
          EXPECT_GT(x[k], x[k - 1]) << "distinct, increasing";
        }
      }
      if (x.size() >= 3) {
        int lo = 1 << 30, hi = 0;
        for (size_t k = 1; k < x.size(); ++k) {
          lo = std::min(lo, x[k] - x[k - 1]);
          hi = std::max(hi, x[k] - x[k - 1]);
        }
        EXPECT_LE(hi - lo, 1) << "gaps between transition rings differ by at most one";
      }
    }
  }
  EXPECT_EQ(transition_rings(6, 2), (std::vector<int>{2, 5}));
  EXPECT_THROW(transition_rings(2, 3), InvalidInput);
}

TEST(TubesBresenham, RingConnectionIsMonotoneCoversBothRingsAndNeverCrosses) {
  for (int m = 1; m <= 45; ++m) {
    for (int n = 1; n <= 90; ++n) {
      const auto cells = ring_connection(m, n);
      EXPECT_EQ(cells.front(), (Cell{0, 0}));
      EXPECT_EQ(cells.back(), (Cell{m, n}));
      std::set<int> a, b;
      int quads = 0, triangles = 0;
      for (size_t k = 0; k < cells.size(); ++k) {
        a.insert(cells[k].x % m);
        b.insert(cells[k].y % n);
        if (k == 0) continue;
        const int sx = cells[k].x - cells[k - 1].x, sy = cells[k].y - cells[k - 1].y;
        ASSERT_TRUE(sx >= 0 && sy >= 0 && sx <= 1 && sy <= 1 && sx + sy >= 1) << "monotone";
        (sx + sy == 2 ? quads : triangles)++;
      }
      EXPECT_EQ(static_cast<int>(a.size()), m) << "every sample of ring A is connected";
      EXPECT_EQ(static_cast<int>(b.size()), n) << "every sample of ring B is connected";
      EXPECT_EQ(quads, std::min(m, n));
      EXPECT_EQ(triangles, std::abs(m - n));
      // No two connections (i,j), (i',j') cross: i < i' implies j <= j'.
      for (size_t k = 0; k < cells.size(); ++k) {
        for (size_t l = k + 1; l < cells.size(); ++l) {
          if (cells[k].x < cells[l].x) {
            EXPECT_LE(cells[k].y, cells[l].y);
          }
          if (cells[k].y < cells[l].y) {
            EXPECT_LE(cells[k].x, cells[l].x);
          }
        }
      }
    }
  }
  // Fig. 4b: 3 → 4 samples, three quads and one triangle.
  EXPECT_EQ(ring_connection(3, 4), (std::vector<Cell>{{0, 0}, {1, 1}, {2, 2}, {2, 3}, {3, 4}}));
}

// --- Harmonic field -----------------------------------------------------------------------------

struct FieldCase {
  Tube tube;
  Triangulation t;
  std::vector<Vector3d> x;
  std::vector<char> fixed;
};

FieldCase field_case(const TubeSpec& spec) {
  FieldCase c;
  c.tube = make_tube(spec);
  c.t = triangulation(c.tube.mesh, &c.x);
  c.fixed.assign(c.t.vertices, 0);
  for (int v : c.tube.left_loop) c.fixed[v] = 1;
  for (int v : c.tube.right_loop) c.fixed[v] = 1;
  return c;
}

TEST(TubesHarmonic, IntrinsicDelaunayKeepsTheMaximumPrincipleAndLinearPrecision) {
  TubeSpec spec;
  spec.staggered = true;
  spec.along = 100;  // rings 0.2 mm apart, 32 vertices 0.39 mm apart: apex angles up to ~130°
  spec.around = 32;
  spec.jitter = 0.45;
  const FieldCase c = field_case(spec);
  const auto& t = c.t;

  const auto field = harmonic_field(t, c.tube.left_loop, c.tube.right_loop);
  EXPECT_GT(field.negative_weights, 100) << "the mesh has many negative cotangent weights";
  EXPECT_GT(field.flips, 100);
  EXPECT_FALSE(field.clamped_fallback);
  EXPECT_EQ(local_extrema(t, field.values, c.fixed), 0)
      << "every interior vertex has a smaller and a larger neighbour";
  for (int v = 0; v < t.vertices; ++v) {
    EXPECT_GT(field.values[v] + 1e-12, 0.0);
    EXPECT_LT(field.values[v] - 1e-12, 1.0);
  }
  for (int v : c.tube.left_loop) EXPECT_EQ(field.values[v], 0.0);
  for (int v : c.tube.right_loop) EXPECT_EQ(field.values[v], 1.0);

  // On a cylinder the exact field is z / 20. The intrinsic Delaunay Laplacian keeps the cotangent
  // Laplacian's accuracy; clamping the weights loses most of it.
  auto max_error = [&](const std::vector<double>& f) {
    double e = 0;
    for (int v = 0; v < t.vertices; ++v) e = std::max(e, std::abs(f[v] - c.x[v].z() / 20));
    return e;
  };
  const auto plain =
      harmonic_field(t, c.tube.left_loop, c.tube.right_loop, {ObtuseHandling::kNone});
  const auto clamped =
      harmonic_field(t, c.tube.left_loop, c.tube.right_loop, {ObtuseHandling::kClamp});
  EXPECT_LT(max_error(field.values), 1e-3);
  EXPECT_LT(max_error(field.values), 1.5 * max_error(plain.values));
  EXPECT_GT(max_error(clamped.values), 5 * max_error(field.values));
  EXPECT_EQ(local_extrema(t, clamped.values, c.fixed), 0);

  const TubeMesh result = mesh_tube(c.tube, {});
  EXPECT_EQ(result.stats.extra_loops, 0) << "every ring level is one loop";
  EXPECT_GT(result.stats.intrinsic_flips, 100);
  expect_cylinder(c.tube, result);
}

TEST(TubesHarmonic, FallsBackToClampedWeightsWhenTheIntrinsicFieldHasExtremaOnMeshEdges) {
  // A tight bend (centre radius 2.5 mm, tube radius 2 mm) with long edges along the tube facing
  // two obtuse angles each: the intrinsic Delaunay field is free of extrema along its own edges
  // but not along the mesh's, which the contours follow.
  TubeSpec spec;
  spec.shape = bent(2, 2.5, kPi);
  spec.diamond = true;
  spec.along = 100;
  spec.around = 12;
  spec.jitter = 0.3;
  const FieldCase c = field_case(spec);
  const auto field = harmonic_field(c.t, c.tube.left_loop, c.tube.right_loop);
  EXPECT_TRUE(field.clamped_fallback) << "the intrinsic field had an extremum on a mesh edge";
  EXPECT_EQ(local_extrema(c.t, field.values, c.fixed), 0);
  Options options;
  options.anisotropy = 1;  // s = 3 would put rings 60° of the bend apart: folded quads
  const TubeMesh result = mesh_tube(c.tube, options);
  EXPECT_TRUE(result.stats.clamped_laplacian);
  EXPECT_EQ(result.stats.extra_loops, 0);
  expect_cylinder(c.tube, result);
}

// --- Tubes --------------------------------------------------------------------------------------

TEST(Tubes, StraightCylinderTwelveToFortyHasTheBresenhamPattern) {
  TubeSpec spec;  // r = 2 mm, 20 mm, 48 around, 40 along, 12 → 40 samples
  const Tube tube = make_tube(spec);
  Options options;
  options.target_edge_length = 1;
  options.anisotropy = 3;
  const TubeMesh result = mesh_tube(tube, options);
  const TubeStats& stats = result.stats;
  std::printf("[ stats    ] %s\n", to_json(stats).dump().c_str());
  // n_iso = round(20 / (3·1)) + 1 = 8; t = 2 (12 → 24 → 40); inner rings 1..6, transitions on the
  // Bresenham line (0,0)→(6,2) at rings 2 and 5: counts 12 12 24 24 24 40 40 40.
  EXPECT_EQ(stats.rings, 8);
  EXPECT_EQ(stats.transitions, 2);
  // Triangles: 24 − 12 at the first transition, 40 − 24 at the second; quads: the smaller count
  // of each of the 7 gaps: 12 + 12 + 24 + 24 + 24 + 40 + 40.
  EXPECT_EQ(stats.triangles, 12 + 16);
  EXPECT_EQ(stats.quads, 176);
  const auto sizes = face_sizes(result.mesh);
  EXPECT_EQ(sizes.at(3), 28);
  EXPECT_EQ(sizes.at(4), 176);
  EXPECT_EQ(sizes.size(), 2u) << "only triangles and quads";
  EXPECT_EQ(result.mesh.n_vertices(), 12u + 12 + 24 * 3 + 40 * 2 + 40);
  EXPECT_LT(stats.angle_deviation_after, 5) << "mean quad angle within 5° of 90°";
  EXPECT_LE(stats.angle_deviation_after, stats.angle_deviation_before + 1e-9);
  EXPECT_NEAR(stats.centre_length, 20, 0.2);
  expect_cylinder(tube, result);
  EXPECT_EQ(faces_facing_inward(result.mesh, spec.shape), 0) << "oriented outward as the input";

  const mesh::Report report = mesh::report(mesh::to_soup(result.mesh), nullptr, {false});
  EXPECT_NEAR(report.angle_deviation_mean, stats.angle_deviation_after, 1e-6)
      << "the stats' angle deviation is the report's";

  // Triangles only at the two transitions: their vertices lie between z = 20·1/7 and 20·2/7, or
  // 20·4/7 and 20·5/7 (ring spacing 20/7 mm).
  for (const auto fh : result.mesh.faces()) {
    if (result.mesh.valence(fh) != 3) continue;
    double z = 0;
    for (const auto v : result.mesh.fv_range(fh)) z += point(result.mesh, v).z() / 3;
    const double ring = z / (20.0 / 7);
    EXPECT_TRUE((ring > 1 && ring < 2) || (ring > 4 && ring < 5)) << "triangle at ring " << ring;
  }
}

// A quarter turn of a tube of radius 2 around a circle of radius 10, 16 samples on each interface.
TubeSpec quarter_bend() {
  TubeSpec spec;
  spec.shape = bent(2, 10, kPi / 2);
  spec.n_l = spec.n_r = 16;
  spec.around = 40;
  spec.along = 48;
  return spec;
}

TEST(Tubes, BentTubeWithEqualCountsIsAllQuads) {
  const TubeSpec spec = quarter_bend();
  const Tube tube = make_tube(spec);
  Options options;
  options.target_edge_length = 0.8;
  options.anisotropy = 2;
  const TubeMesh result = mesh_tube(tube, options);
  std::printf("[ stats    ] %s\n", to_json(result.stats).dump().c_str());
  EXPECT_EQ(result.stats.rings, static_cast<int>(std::round(10 * kPi / 2 / 1.6)) + 1);
  EXPECT_EQ(result.stats.transitions, 0);
  EXPECT_EQ(result.stats.triangles, 0);
  EXPECT_EQ(result.stats.quads, 16 * (result.stats.rings - 1));
  EXPECT_EQ(face_sizes(result.mesh).size(), 1u);
  EXPECT_LE(result.stats.angle_deviation_after, result.stats.angle_deviation_before + 1e-9)
      << "the rotation does not make the angles worse";
  EXPECT_LE(result.stats.angle_rms_after, result.stats.angle_rms_before + 1e-9);
  EXPECT_LT(result.stats.angle_deviation_after, 5);
  expect_cylinder(tube, result);
  EXPECT_EQ(faces_facing_inward(result.mesh, spec.shape), 0);
  EXPECT_NEAR(result.stats.centre_length, 10 * kPi / 2, 0.3);

  options.rotation_optimisation = false;
  const TubeMesh fixed = mesh_tube(tube, options);
  EXPECT_EQ(fixed.stats.angle_deviation_after, fixed.stats.angle_deviation_before);
  EXPECT_EQ(fixed.stats.angle_deviation_before, result.stats.angle_deviation_before);
}

// stats.deviation: the largest distance of the tube's triangles' vertices from the output. On a
// bend, rings s·h apart cut chords across the outer wall (sagitta ≈ (s·h·(R + r)/R)² / 8(R + r)),
// so the deviation grows with s; the pipeline meshes a tube again with closer rings from it.
TEST(Tubes, DeviationFromTheTrianglesGrowsWithTheRingSpacingOnABend) {
  const Tube tube = make_tube(quarter_bend());
  Options options;
  options.target_edge_length = 0.8;
  double previous = 0;
  for (const double s : {1.0, 2.0, 4.0}) {
    options.anisotropy = s;
    const TubeMesh result = mesh_tube(tube, options);
    const double chord = s * 0.8 * 12 / 10;
    const double sagitta = chord * chord / (8 * 12);
    std::printf("[ deviation] s = %g: %.4f mm (outer chord sagitta %.4f)\n", s,
                result.stats.deviation, sagitta);
    EXPECT_GT(result.stats.deviation, previous) << "s = " << s;
    // Plus the chords around the ring (16 samples on r = 2: 0.04 mm) and where the samples
    // of neighbouring rings do not line up.
    EXPECT_LT(result.stats.deviation, sagitta + 0.08) << "s = " << s;
    EXPECT_GT(result.stats.deviation, sagitta) << "s = " << s;
    previous = result.stats.deviation;
  }
}

TEST(Tubes, RotationLowersItsObjectiveAtTransitions) {
  for (uint32_t seed = 1; seed <= 4; ++seed) {
    TubeSpec spec;
    spec.seed = seed;
    spec.n_l = 12 + static_cast<int>(seed);
    spec.right_phase = 0.37 + 0.1 * seed;
    const Tube tube = make_tube(spec);
    const TubeMesh result = mesh_tube(tube, {});
    EXPECT_LT(result.stats.angle_rms_after, result.stats.angle_rms_before - 0.05)
        << "seed " << seed << ": the squared deviation drops where the counts change";
    expect_cylinder(tube, result);
    EXPECT_EQ(faces_facing_inward(result.mesh, spec.shape), 0);
  }
}

// Uneven interface samples at an oblique cut, and a bend with two transitions: the rotation moves a
// ring as a whole and leaves the shear between rings whose samples do not line up; the tangential
// relaxation moves each inner sample alone along its ring and straightens it. Both figures are
// asserted, so the test fails if the relaxation is lost or stops helping.
TEST(Tubes, TangentialRelaxationStraightensUnevenJunctionSamples) {
  struct Case {
    const char* name;
    TubeSpec spec;
    double bound;  // mean |angle − 90°| the relaxed mesh stays below and rotation alone does not
  };
  std::vector<Case> cases;
  {
    constexpr double tilt = 0.8;
    // The left cut is oblique (z = a·(1 − s)²·cos θ near it) and the samples are uneven: the rings
    // become perpendicular to the axis within the first ring spacing, so the arc-length spacing
    // copied from the interface is sheared against it.
    Case c{"oblique 16 → 20", {}, 4.5};  // rotation alone: 4.62°, relaxed 4.35°
    c.spec.shape = straight(2, 8);
    c.spec.shape.radial = [tilt](double s, double t) {
      return Vector3d(std::cos(t), std::sin(t), tilt * (1 - s) * (1 - s) * std::cos(t) / 2);
    };
    c.spec.along = 24;
    c.spec.n_l = 16;
    c.spec.n_r = 20;
    c.spec.sample_jitter = 0.3;
    cases.push_back(c);
  }
  {
    Case c{"bent 12 → 30", {}, 3.9};  // rotation alone: 4.08°, relaxed 3.76°
    c.spec.shape = bent(2, 10, kPi / 2);
    c.spec.along = 48;
    c.spec.around = 40;
    c.spec.n_l = 12;
    c.spec.n_r = 30;
    c.spec.sample_jitter = 0.3;
    cases.push_back(c);
  }
  for (const auto& c : cases) {
    const Tube tube = make_tube(c.spec);
    Options options;
    options.target_edge_length = 1;
    options.anisotropy = 2;
    options.tangential_relaxation = false;
    const TubeMesh rotated = mesh_tube(tube, options);
    options.tangential_relaxation = true;
    const TubeMesh relaxed = mesh_tube(tube, options);
    std::printf("[ %s ] rotation only %s\n", c.name, to_json(rotated.stats).dump().c_str());
    std::printf("[ %s ] relaxed %s\n", c.name, to_json(relaxed.stats).dump().c_str());
    EXPECT_GE(rotated.stats.angle_deviation_after, c.bound) << c.name;
    EXPECT_LT(relaxed.stats.angle_deviation_after, c.bound) << c.name;
    EXPECT_NEAR(relaxed.stats.angle_deviation_rotated, rotated.stats.angle_deviation_after, 1e-12)
        << c.name << ": the relaxation starts from the rotated rings";
    EXPECT_LT(relaxed.stats.angle_rms_after, 0.92 * rotated.stats.angle_rms_after)
        << c.name << ": the relaxation's objective drops by more than 8 %";
    EXPECT_FALSE(relaxed.stats.relaxation_undone) << c.name;
    EXPECT_EQ(relaxed.stats.inverted_faces, 0) << c.name;
    EXPECT_EQ(relaxed.stats.self_intersections, 0) << c.name;
    EXPECT_EQ(relaxed.stats.quads, rotated.stats.quads) << c.name << ": same connectivity";
    expect_cylinder(tube, relaxed);
    EXPECT_EQ(faces_facing_inward(relaxed.mesh, c.spec.shape), 0) << c.name;
    // The samples stay on the tube's surface (chords of its rings lie inside it, vertices on it).
    const int fixed = c.spec.n_l + c.spec.n_r;
    for (int v = fixed; v < static_cast<int>(relaxed.mesh.n_vertices()); ++v) {
      const Vector3d p = point(relaxed.mesh, PolyMesh::VertexHandle(v));
      double best = std::hypot(p.x(), p.y());  // oblique: the cylinder about the z axis
      if (c.spec.n_r == 30) {
        best = std::numeric_limits<double>::infinity();
        for (int k = 0; k <= 400; ++k)
          best = std::min(best, (p - c.spec.shape.centre(k / 400.0)).norm());
      }
      EXPECT_NEAR(best, c.spec.shape.radius, 0.05) << c.name << ": inner vertex " << v;
    }
  }
}

TEST(Tubes, MoreSamplesOnTheLeftMirrorsTheTransitions) {
  TubeSpec spec;
  spec.n_l = 40;
  spec.n_r = 12;
  const Tube tube = make_tube(spec);
  const TubeMesh result = mesh_tube(tube, {});
  EXPECT_EQ(result.stats.rings, 8);
  EXPECT_EQ(result.stats.transitions, 2);
  EXPECT_EQ(result.stats.triangles, 28);
  EXPECT_EQ(result.stats.quads, 176);
  expect_cylinder(tube, result);
  EXPECT_EQ(faces_facing_inward(result.mesh, spec.shape), 0);
}

TEST(Tubes, RingCountScalesWithAnisotropy) {
  TubeSpec spec;
  spec.n_l = spec.n_r = 16;
  const Tube tube = make_tube(spec);
  for (double s : {1.0, 3.0}) {
    Options options;
    options.target_edge_length = 1;
    options.anisotropy = s;
    const TubeMesh result = mesh_tube(tube, options);
    const int n_iso = static_cast<int>(std::round(20 / s)) + 1;  // 21 and 8
    EXPECT_EQ(result.stats.rings, n_iso) << "s = " << s;
    EXPECT_EQ(result.stats.quads, 16 * (n_iso - 1)) << "s = " << s;
    EXPECT_EQ(result.mesh.n_vertices(), static_cast<size_t>(16 * n_iso));
    // The rings are equidistant: the inner ring vertices' mean z are 20/(n_iso−1) apart.
    for (int k = 1; k + 1 < n_iso; ++k) {
      double z = 0;
      for (int i = 0; i < 16; ++i) {
        z += point(result.mesh, PolyMesh::VertexHandle(32 + 16 * (k - 1) + i)).z() / 16;
      }
      EXPECT_NEAR(z, 20.0 * k / (n_iso - 1), 0.05) << "ring " << k << ", s = " << s;
    }
    expect_cylinder(tube, result);
  }
}

TEST(Tubes, ShortTubeGetsOneInnerRingPerTransition) {
  TubeSpec spec;
  spec.shape = straight(2, 2);
  spec.along = 10;
  spec.n_l = 6;
  spec.n_r = 40;  // t = 3: 6 → 12 → 24 → 40
  const Tube tube = make_tube(spec);
  const TubeMesh result = mesh_tube(tube, {});  // round(2/3) + 1 = 2 rings by the formula
  EXPECT_EQ(result.stats.transitions, 3);
  EXPECT_EQ(result.stats.rings, 5);
  EXPECT_EQ(result.stats.triangles, 6 + 12 + 16);
  expect_cylinder(tube, result);
}

TEST(Tubes, SameResultForAnyThreadCount) {
  std::vector<Tube> tubes;
  for (uint32_t seed = 1; seed <= 6; ++seed) {
    TubeSpec spec;
    spec.seed = seed;
    spec.n_l = 8 + static_cast<int>(seed);
    spec.n_r = 30 - static_cast<int>(seed);
    if (seed % 2 == 0) spec.shape = bent(1.5, 8, kPi / 3);
    tubes.push_back(make_tube(spec));
  }
  StageContext one, two;
  one.threads = 1;
  two.threads = 2;
  double last_progress = 0;
  two.progress = [&](double fraction, std::string_view) { last_progress = fraction; };
  const auto a = mesh_tubes(tubes, {}, one);
  const auto b = mesh_tubes(tubes, {}, two);
  EXPECT_EQ(last_progress, 1.0);
  ASSERT_EQ(a.size(), tubes.size());
  ASSERT_EQ(b.size(), tubes.size());
  for (size_t i = 0; i < tubes.size(); ++i) {
    const auto sa = mesh::to_soup(a[i].mesh), sb = mesh::to_soup(b[i].mesh);
    EXPECT_EQ(sa.points, sb.points) << "tube " << i;
    EXPECT_EQ(sa.faces, sb.faces) << "tube " << i;
    EXPECT_EQ(a[i].stats.angle_deviation_after, b[i].stats.angle_deviation_after);
    const auto single = mesh_tube(tubes[i], {});
    EXPECT_EQ(mesh::to_soup(single.mesh).points, sa.points) << "mesh_tubes = mesh_tube";
    expect_cylinder(tubes[i], a[i]);
  }
}

// --- Bad input ----------------------------------------------------------------------------------

template <typename F>
std::string invalid_input_message(F&& f) {
  try {
    f();
  } catch (const InvalidInput& e) {
    EXPECT_EQ(e.stage(), "tubes");
    return e.message();
  } catch (const std::exception& e) {
    return std::string("wrong exception: ") + e.what();
  }
  return "no exception";
}

TEST(TubesErrors, DiskIsNotACylinder) {
  Tube disk;
  const auto centre = disk.mesh.add_vertex({0, 0, 0});
  std::vector<TriMesh::VertexHandle> rim;
  for (int i = 0; i < 12; ++i) {
    rim.push_back(disk.mesh.add_vertex({std::cos(i * kPi / 6), std::sin(i * kPi / 6), 0}));
  }
  for (int i = 0; i < 12; ++i) disk.mesh.add_face(centre, rim[i], rim[(i + 1) % 12]);
  for (int i = 0; i < 12; ++i) disk.left_loop.push_back(rim[(12 - i) % 12].idx());
  disk.right_loop = disk.left_loop;
  for (int i = 0; i < 4; ++i) {
    const auto& p = disk.mesh.point(rim[(12 - 3 * i) % 12]);
    disk.left_samples.emplace_back(p[0], p[1], p[2]);
  }
  disk.right_samples = disk.left_samples;
  const std::string message = invalid_input_message([&] { mesh_tube(disk, {}); });
  EXPECT_NE(message.find("not a cylinder"), std::string::npos) << message;
  EXPECT_NE(message.find("1 boundary loop"), std::string::npos) << message;
}

TEST(TubesErrors, BadLoopsSamplesAndOptionsAreNamed) {
  const Tube good = make_tube({});
  auto expect_message = [](const Tube& tube, const Options& options, const std::string& part) {
    const std::string message = invalid_input_message([&] { mesh_tube(tube, options); });
    EXPECT_NE(message.find(part), std::string::npos) << "want '" << part << "' in: " << message;
  };
  {
    Tube t = good;
    t.left_samples.resize(2);
    expect_message(t, {}, "left_samples has 2 samples");
  }
  {
    Tube t = good;
    std::reverse(t.right_samples.begin(), t.right_samples.end());
    expect_message(t, {}, "right_samples do not go once round");
  }
  {
    Tube t = good;
    std::swap(t.left_samples, t.right_samples);
    expect_message(t, {}, "off its interface loop");
  }
  {
    Tube t = good;
    std::reverse(t.left_loop.begin(), t.left_loop.end());
    expect_message(t, {}, "left_loop does not follow the mesh boundary");
  }
  {
    Tube t = good;
    t.right_loop = t.left_loop;
    expect_message(t, {}, "repeats a loop vertex");
  }
  {
    Tube t = good;
    t.right_loop[3] = 100000;
    expect_message(t, {}, "right_loop[3] = 100000 is not a vertex");
  }
  {
    Options o;
    o.target_edge_length = 0;
    expect_message(good, o, "target_edge_length");
    o = {};
    o.anisotropy = -1;
    expect_message(good, o, "anisotropy");
  }
  {
    std::vector<Tube> tubes{good, good};
    tubes[1].left_samples.resize(1);
    const std::string message = invalid_input_message([&] { mesh_tubes(tubes, {}); });
    EXPECT_NE(message.find("tube 1: left_samples has 1 samples"), std::string::npos) << message;
  }
}

TEST(TubesErrors, CancelledTokenStopsTheStage) {
  const Tube tube = make_tube({});
  StageContext context;
  context.cancel.cancel();
  EXPECT_THROW(mesh_tube(tube, {}, context), Cancelled);
  EXPECT_THROW(mesh_tubes({tube, tube}, {}, context), Cancelled);
}

TEST(Tubes, StatsAsJson) {
  const TubeMesh result = mesh_tube(make_tube({}), {});
  const nlohmann::json j = to_json(result.stats);
  EXPECT_EQ(j.at("rings"), 8);
  EXPECT_EQ(j.at("transitions"), 2);
  EXPECT_EQ(j.at("quads"), 176);
  EXPECT_EQ(j.at("triangles"), 28);
  EXPECT_EQ(j.at("degenerate_faces"), 0);
  EXPECT_DOUBLE_EQ(j.at("angle_deviation_after").get<double>(), result.stats.angle_deviation_after);
}

// The output's defect counts in the stats are mesh::report's on the output, so a caller can decide
// whether a tube mesh is usable without a report of its own. A tight bend at s = 3 folds quads.
TEST(Tubes, StatsCountTheOutputsDefectsAsTheReportDoes) {
  TubeSpec tight;
  tight.shape = bent(2, 2.5, kPi);
  tight.along = 100;
  tight.around = 12;
  int64_t inverted = 0;
  for (const TubeSpec& spec : {TubeSpec{}, tight}) {
    for (const double s : {1.0, 3.0}) {
      Options options;
      options.anisotropy = s;
      const TubeMesh result = mesh_tube(make_tube(spec), options);
      const mesh::Report report = mesh::report(mesh::to_soup(result.mesh));
      EXPECT_EQ(result.stats.inverted_faces, report.inverted_faces) << "s = " << s;
      EXPECT_EQ(result.stats.degenerate_faces, report.degenerate_faces) << "s = " << s;
      EXPECT_EQ(result.stats.self_intersections, report.self_intersections) << "s = " << s;
      inverted += result.stats.inverted_faces;
    }
  }
  EXPECT_GT(inverted, 0) << "the tight bend at s = 3 gives inverted quads (a case worth checking)";
}

// Fifty 5120-triangle tubes (the budget: all tubes of a 200-junction tree < 1 s on 2 cores).
TEST(TubesTiming, FiftyTubesOfFiveThousandTriangles) {
  std::vector<Tube> tubes;
  for (uint32_t seed = 0; seed < 50; ++seed) {
    TubeSpec spec;
    spec.seed = seed + 10;
    spec.around = 64;
    spec.along = 40;
    spec.n_l = 16 + static_cast<int>(seed % 5);
    spec.n_r = 24 + static_cast<int>(seed % 7);
    if (seed % 3 == 0) spec.shape = bent(2, 12, kPi / 2);
    tubes.push_back(make_tube(spec));
  }
  ASSERT_EQ(tubes[0].mesh.n_faces(), 5120u);
  StageContext context;
  context.threads = 2;
  const auto start = std::chrono::steady_clock::now();
  const auto result = mesh_tubes(tubes, {}, context);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  double field = 0, before = 0, after = 0;
  int64_t quads = 0, triangles = 0;
  for (const auto& r : result) {
    field += r.stats.seconds;
    before += r.stats.angle_deviation_before / result.size();
    after += r.stats.angle_deviation_after / result.size();
    quads += r.stats.quads;
    triangles += r.stats.triangles;
  }
  std::printf(
      "[ timing   ] 50 tubes x 5120 triangles, 2 threads: %.3f s (sum of per-tube %.3f s); "
      "%lld quads, %lld triangles; mean angle deviation %.2f° -> %.2f°\n",
      seconds, field, static_cast<long long>(quads), static_cast<long long>(triangles), before,
      after);
  EXPECT_LT(seconds, 5.0);
}

}  // namespace
}  // namespace angiomesh::tubes
