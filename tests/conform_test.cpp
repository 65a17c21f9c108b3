// Boundary conforming (core/mesh/conform.h) on a tube and a disk built in code: samples fewer than,
// more than, interleaved with and at the loop's vertices; the result's loop is exactly the
// samples, the topology, the other loop and the interior are unchanged, no triangle flips, and
// the surface stays close to the input.
#include "angiomesh/mesh/conform.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/util/error.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <numbers>

namespace angiomesh::mesh {
namespace {

using VertexHandle = OpenMesh::VertexHandle;
constexpr double kPi = std::numbers::pi;

TriMesh::Point pt(double x, double y, double z) {
  return {x, y, z};
}
Eigen::Vector3d eig(const TriMesh::Point& p) {
  return {p[0], p[1], p[2]};
}

// Open cylinder of radius 1 along z, `around` segments, `rings` + 1 rings from z = 0 to z = 2,
// triangles oriented outward. Ring r, segment s is vertex r * around + s.
TriMesh tube(int around, int rings) {
  TriMesh m;
  std::vector<VertexHandle> v;
  for (int r = 0; r <= rings; ++r) {
    for (int s = 0; s < around; ++s) {
      const double a = 2 * kPi * s / around;
      v.push_back(m.add_vertex(pt(std::cos(a), std::sin(a), 2.0 * r / rings)));
    }
  }
  for (int r = 0; r < rings; ++r) {
    for (int s = 0; s < around; ++s) {
      const auto a = v[r * around + s], b = v[r * around + (s + 1) % around];
      const auto c = v[(r + 1) * around + (s + 1) % around], d = v[(r + 1) * around + s];
      m.add_face(a, b, c);
      m.add_face(a, c, d);
    }
  }
  return m;
}

// Unit disk in the plane z = 0 (normal +z): a centre and `rings` rings of `around` vertices.
TriMesh disk(int around, int rings) {
  TriMesh m;
  std::vector<VertexHandle> v{m.add_vertex(pt(0, 0, 0))};
  for (int r = 1; r <= rings; ++r) {
    for (int s = 0; s < around; ++s) {
      const double a = 2 * kPi * (s + 0.5 * (r % 2)) / around, rad = double(r) / rings;
      v.push_back(m.add_vertex(pt(rad * std::cos(a), rad * std::sin(a), 0)));
    }
  }
  auto at = [&](int r, int s) { return r == 0 ? v[0] : v[1 + (r - 1) * around + (s % around)]; };
  for (int s = 0; s < around; ++s) m.add_face(at(0, 0), at(1, s), at(1, s + 1));
  for (int r = 1; r < rings; ++r) {
    for (int s = 0; s < around; ++s) {
      // Odd rings are turned by half a segment, so ring r's vertex s sits between ring r + 1's
      // vertices s and s + 1 (r odd) or s - 1 and s (r even).
      const int shift = r % 2 == 1 ? 0 : around - 1;
      m.add_face(at(r, s), at(r + 1, s + shift), at(r + 1, s + 1 + shift));
      m.add_face(at(r, s), at(r + 1, s + 1 + shift), at(r, s + 1));
    }
  }
  return m;
}

// The boundary loop through vertex v, following the halfedges without a face.
std::vector<int32_t> boundary_loop(const TriMesh& m, int32_t v) {
  OpenMesh::HalfedgeHandle start;
  for (auto h : m.voh_range(VertexHandle(v))) {
    if (m.is_boundary(h)) start = h;
  }
  std::vector<int32_t> loop;
  if (!start.is_valid()) return loop;
  auto h = start;
  do {
    loop.push_back(m.from_vertex_handle(h).idx());
    h = m.next_halfedge_handle(h);
  } while (h != start && loop.size() <= m.n_vertices());
  return loop;
}

// The point at arc length s (mod the loop's length) along the loop polyline.
Eigen::Vector3d on_loop(const TriMesh& m, const std::vector<int32_t>& loop, double s) {
  double length = 0;
  for (size_t k = 0; k < loop.size(); ++k)
    length += (eig(m.point(VertexHandle(loop[(k + 1) % loop.size()]))) -
               eig(m.point(VertexHandle(loop[k]))))
                  .norm();
  s = std::fmod(std::fmod(s, length) + length, length);
  for (size_t k = 0;; k = (k + 1) % loop.size()) {
    const Eigen::Vector3d a = eig(m.point(VertexHandle(loop[k])));
    const Eigen::Vector3d b = eig(m.point(VertexHandle(loop[(k + 1) % loop.size()])));
    const double l = (b - a).norm();
    if (s <= l) return a + (b - a) * (s / l);
    s -= l;
  }
}

double loop_length(const TriMesh& m, const std::vector<int32_t>& loop) {
  double length = 0;
  for (size_t k = 0; k < loop.size(); ++k)
    length += (eig(m.point(VertexHandle(loop[(k + 1) % loop.size()]))) -
               eig(m.point(VertexHandle(loop[k]))))
                  .norm();
  return length;
}

// n samples evenly spaced by arc length, the first at arc `offset`.
std::vector<Eigen::Vector3d> even_samples(const TriMesh& m, const std::vector<int32_t>& loop, int n,
                                          double offset) {
  const double length = loop_length(m, loop);
  std::vector<Eigen::Vector3d> out;
  for (int i = 0; i < n; ++i) out.push_back(on_loop(m, loop, offset + length * i / n));
  return out;
}

int64_t euler(const TriMesh& m) {
  return int64_t(m.n_vertices()) - int64_t(m.n_edges()) + int64_t(m.n_faces());
}

// Every property the header promises, for one conformed loop; `surface_normal` is the exact
// outward normal of the underlying surface at a point.
void expect_conforming(const TriMesh& input, const std::vector<int32_t>& loop,
                       const std::vector<Eigen::Vector3d>& samples, const ConformResult& r,
                       const std::function<Eigen::Vector3d(const Eigen::Vector3d&)>& normal,
                       double max_distance) {
  const TriMesh& m = r.mesh;
  ASSERT_EQ(r.sample_vertex.size(), samples.size());
  const std::vector<int32_t> result_loop = boundary_loop(m, r.sample_vertex[0]);
  EXPECT_EQ(result_loop, r.sample_vertex) << "the new loop is exactly the samples, in order";
  for (size_t i = 0; i < samples.size(); ++i) {
    EXPECT_EQ(eig(m.point(VertexHandle(r.sample_vertex[i]))), samples[i])
        << "sample " << i << " keeps its exact position";
  }
  EXPECT_EQ(euler(m), euler(input)) << "the Euler characteristic is unchanged";
  const Report rep = report(to_soup(m));
  EXPECT_TRUE(rep.manifold) << "still manifold";
  EXPECT_TRUE(rep.oriented) << "still oriented";
  EXPECT_EQ(rep.degenerate_faces, 0) << "no degenerate triangle";
  EXPECT_EQ(rep.boundary_loops, report(to_soup(input)).boundary_loops) << "same number of loops";
  for (auto f : m.faces()) {
    auto it = m.cfv_begin(f);
    const Eigen::Vector3d a = eig(m.point(*it++)), b = eig(m.point(*it++)), c = eig(m.point(*it));
    const Eigen::Vector3d n = (b - a).cross(c - a).normalized();
    EXPECT_GT(n.dot(normal((a + b + c) / 3)), 0.5) << "face " << f.idx() << " is not inverted";
  }
  // Vertices off the loop keep their positions (the loop's own vertices that stay are samples).
  std::vector<char> on(input.n_vertices(), 0);
  for (const int32_t v : loop) on[size_t(v)] = 1;
  ASSERT_EQ(r.new_vertex.size(), input.n_vertices());
  for (auto v : input.vertices()) {
    if (on[size_t(v.idx())]) continue;
    ASSERT_GE(r.new_vertex[size_t(v.idx())], 0) << "interior or other-loop vertex kept";
    EXPECT_EQ(m.point(VertexHandle(r.new_vertex[size_t(v.idx())])), input.point(v))
        << "vertex " << v.idx() << " did not move";
  }
  const DistanceReport d = distance(to_soup(m), to_soup(input));
  EXPECT_LT(d.hausdorff, max_distance) << "the surface stays close to the input";
}

Eigen::Vector3d radial(const Eigen::Vector3d& p) {
  return Eigen::Vector3d(p.x(), p.y(), 0).normalized();
}
Eigen::Vector3d up(const Eigen::Vector3d&) {
  return Eigen::Vector3d::UnitZ();
}

TEST(ConformBoundary, TubeWithFewerSamplesThanLoopVertices) {
  const TriMesh m = tube(24, 6);
  const auto loop = boundary_loop(m, 0);
  ASSERT_EQ(loop.size(), 24u);
  const auto samples = even_samples(m, loop, 10, 0.05);
  const ConformResult r = conform_boundary(m, loop, samples);
  expect_conforming(m, loop, samples, r, radial, 0.15);
  EXPECT_EQ(r.collapsed + r.snapped, 24) << "every old loop vertex is taken or removed";
}

TEST(ConformBoundary, TubeWithMoreSamplesThanLoopVertices) {
  const TriMesh m = tube(12, 4);
  const auto loop = boundary_loop(m, 0);
  const auto samples = even_samples(m, loop, 37, 0.1);
  const ConformResult r = conform_boundary(m, loop, samples);
  expect_conforming(m, loop, samples, r, radial, 0.05);
  EXPECT_GE(r.split, 37 - 12);
}

TEST(ConformBoundary, TubeWithSamplesInterleavedWithLoopVertices) {
  // As many samples as loop vertices, each half a segment away from one.
  const TriMesh m = tube(16, 4);
  const auto loop = boundary_loop(m, 0);
  const double segment = loop_length(m, loop) / 16;
  const auto samples = even_samples(m, loop, 16, 0.5 * segment);
  const ConformResult r = conform_boundary(m, loop, samples);
  expect_conforming(m, loop, samples, r, radial, 0.05);
  EXPECT_EQ(r.split, 16);
  EXPECT_EQ(r.collapsed, 16);
  EXPECT_EQ(r.snapped, 0);
}

TEST(ConformBoundary, SamplesAtLoopVerticesTakeThem) {
  // Every other vertex of the top loop, given exactly, plus one sample a hair off a vertex: no
  // edge is split, the others are removed.
  const TriMesh m = tube(20, 3);
  const auto loop = boundary_loop(m, 3 * 20);
  ASSERT_EQ(loop.size(), 20u);
  std::vector<Eigen::Vector3d> samples;
  for (size_t k = 0; k < loop.size(); k += 2)
    samples.push_back(eig(m.point(VertexHandle(loop[k]))));
  const Eigen::Vector3d a = eig(m.point(VertexHandle(loop[3]))),
                        b = eig(m.point(VertexHandle(loop[4])));
  samples.insert(samples.begin() + 2, a + 0.01 * (b - a));  // between loop[2] and loop[4]
  const ConformResult r = conform_boundary(m, loop, samples);
  expect_conforming(m, loop, samples, r, radial, 0.1);
  EXPECT_EQ(r.split, 0);
  EXPECT_EQ(r.snapped, 11);
  EXPECT_EQ(r.collapsed, 9);
  EXPECT_EQ(r.sample_vertex[0], r.new_vertex[size_t(loop[0])]) << "sample 0 is loop vertex 0";
}

TEST(ConformBoundary, BothTubeLoopsAtOnce) {
  const TriMesh m = tube(18, 5);
  const auto bottom = boundary_loop(m, 0), top = boundary_loop(m, 5 * 18);
  const auto s0 = even_samples(m, bottom, 7, 0.2), s1 = even_samples(m, top, 29, 0.3);
  const ConformResult r = conform_boundaries(m, {bottom, top}, {s0, s1});
  ASSERT_EQ(r.sample_vertex.size(), s0.size() + s1.size());
  const std::vector<int32_t> v0(r.sample_vertex.begin(), r.sample_vertex.begin() + 7);
  const std::vector<int32_t> v1(r.sample_vertex.begin() + 7, r.sample_vertex.end());
  EXPECT_EQ(boundary_loop(r.mesh, v0[0]), v0);
  EXPECT_EQ(boundary_loop(r.mesh, v1[0]), v1);
  EXPECT_EQ(euler(r.mesh), 0) << "still a cylinder";
}

TEST(ConformBoundary, DiskWithFewerMoreAndInterleavedSamples) {
  const TriMesh m = disk(20, 4);
  const auto loop = boundary_loop(m, int32_t(m.n_vertices()) - 1);
  ASSERT_EQ(loop.size(), 20u);
  const double segment = loop_length(m, loop) / 20;
  for (const auto& [n, offset] : {std::pair{7, 0.01}, std::pair{45, 0.3 * segment},
                                  std::pair{20, 0.5 * segment}, std::pair{6, 0.0}}) {
    SCOPED_TRACE(::testing::Message() << n << " samples");
    const auto samples = even_samples(m, loop, n, offset);
    const ConformResult r = conform_boundary(m, loop, samples);
    // Six samples leave a hexagon inscribed in the unit circle, 1 - cos 30° = 0.134 inside it at
    // most (still outside the last interior ring, at radius 0.75).
    expect_conforming(m, loop, samples, r, up, 0.2);
    EXPECT_EQ(euler(r.mesh), 1) << "still a disk";
  }
}

TEST(ConformBoundary, RejectsSamplesOffTheLoop) {
  const TriMesh m = tube(12, 2);
  const auto loop = boundary_loop(m, 0);
  auto samples = even_samples(m, loop, 8, 0.1);
  samples[3].z() += 1e-3;
  EXPECT_THROW(conform_boundary(m, loop, samples), InvalidInput);
}

TEST(ConformBoundary, RejectsSamplesOutOfOrder) {
  const TriMesh m = tube(12, 2);
  const auto loop = boundary_loop(m, 0);
  auto samples = even_samples(m, loop, 8, 0.1);
  std::reverse(samples.begin(), samples.end());
  EXPECT_THROW(conform_boundary(m, loop, samples), InvalidInput) << "reversed";
  samples = even_samples(m, loop, 8, 0.1);
  std::swap(samples[2], samples[3]);
  EXPECT_THROW(conform_boundary(m, loop, samples), InvalidInput) << "two swapped";
  samples = even_samples(m, loop, 8, 0.1);
  samples[4] = samples[3];
  EXPECT_THROW(conform_boundary(m, loop, samples), InvalidInput) << "repeated";
  auto twice = even_samples(m, loop, 8, 0.1);
  const auto again = even_samples(m, loop, 8, 0.15);
  twice.insert(twice.end(), again.begin(), again.end());
  EXPECT_THROW(conform_boundary(m, loop, twice), InvalidInput) << "winding twice";
}

TEST(ConformBoundary, RejectsBadLoopsAndTooFewSamples) {
  const TriMesh m = tube(12, 2);
  const auto loop = boundary_loop(m, 0);
  EXPECT_THROW(conform_boundary(m, loop, even_samples(m, loop, 2, 0.1)), InvalidInput);
  std::vector<int32_t> reversed(loop.rbegin(), loop.rend());
  EXPECT_THROW(conform_boundary(m, reversed, even_samples(m, loop, 5, 0.1)), InvalidInput)
      << "against the boundary halfedges";
  const std::vector<int32_t> middle{12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23};
  EXPECT_THROW(conform_boundary(m, middle, even_samples(m, loop, 5, 0.1)), InvalidInput)
      << "not a boundary";
  EXPECT_THROW(conform_boundary(m, {0, 1, 99}, even_samples(m, loop, 5, 0.1)), InvalidInput);
}

TEST(ConformBoundary, ThrowsInternalErrorWhenOnlyDegenerateTrianglesRemain) {
  // One triangle, all samples on one of its edges: the loop they leave has no area.
  TriMesh m;
  const auto a = m.add_vertex(pt(0, 0, 0)), b = m.add_vertex(pt(1, 0, 0)),
             c = m.add_vertex(pt(0, 1, 0));
  m.add_face(a, b, c);
  const auto loop = boundary_loop(m, 0);
  ASSERT_EQ(loop.size(), 3u);
  const std::vector<Eigen::Vector3d> samples{{0.75, 0, 0}, {0.5, 0, 0}, {0.25, 0, 0}};
  // Along the loop 0 -> 2 -> 1 -> 0 the edge 1 -> 0 runs from x = 1 to x = 0.
  EXPECT_THROW(conform_boundary(m, loop, samples), InternalError);
}

}  // namespace
}  // namespace angiomesh::mesh
