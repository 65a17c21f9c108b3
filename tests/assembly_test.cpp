// Stage 9: merging pieces along shared vertices, and the checks on the result
// (core/assembly/assembly.h).
#include "angiomesh/assembly/assembly.h"

#include "angiomesh/util/error.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <map>
#include <string>

namespace angiomesh {
namespace {

using Eigen::Vector3d;

// The unit cube's corners, the "segmented mesh" the pieces refer to.
std::vector<Vector3d> cube_points() {
  std::vector<Vector3d> p;
  for (int i = 0; i < 8; ++i) p.emplace_back(i & 1, (i >> 1) & 1, (i >> 2) & 1);
  return p;
}

// Outward quads of the cube, as corner indices.
const std::vector<std::vector<int32_t>> kCubeFaces = {
    {0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4}, {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};

// A piece holding some of the cube's faces. Its own vertices are numbered from 0; `share` says
// whether they map to the cube's corners (else they are the piece's own, at the same positions).
assembly::Piece piece(const std::vector<size_t>& faces, int32_t segment, int32_t kind, bool share,
                      const std::vector<Vector3d>& points = cube_points()) {
  assembly::Piece p;
  p.segment = segment;
  p.kind = kind;
  std::map<int32_t, OpenMesh::VertexHandle> local;
  for (size_t f : faces) {
    std::vector<OpenMesh::VertexHandle> corners;
    for (int32_t c : kCubeFaces[f]) {
      auto [it, added] = local.try_emplace(c);
      if (added) {
        const Vector3d& q = points[size_t(c)];
        it->second = p.mesh.add_vertex({q.x(), q.y(), q.z()});
        p.shared.push_back(share ? c : -1);
      }
      corners.push_back(it->second);
    }
    p.mesh.add_face(corners);
  }
  return p;
}

TEST(Assembly, MergesPiecesAtTheirSharedVerticesIntoOneClosedMesh) {
  const auto points = cube_points();
  const auto r = assembly::run(points, {piece({0, 1, 2, 3}, 0, 0, true), piece({4}, 1, 1, true),
                                        piece({5}, 2, 2, true)},
                               {});
  EXPECT_EQ(r.stats.vertices, 8) << "no duplicate vertices where pieces meet";
  EXPECT_EQ(r.stats.shared_vertices, 8);
  EXPECT_EQ(r.stats.faces, 6);
  EXPECT_EQ(r.stats.quads, 6);
  EXPECT_TRUE(r.report.closed && r.report.manifold && r.report.oriented);
  EXPECT_EQ(r.report.genus, 0);
  const auto& kind = r.mesh.face_ints.at("kind");
  const auto& segment = r.mesh.face_ints.at("segment");
  ASSERT_EQ(kind.size(), 6u);
  EXPECT_EQ(kind[4], 1);
  EXPECT_EQ(segment[5], 2);
}

TEST(Assembly, NamesTheDefectOfAnOpenResult) {
  try {
    assembly::run(cube_points(), {piece({0, 1, 2, 3}, 0, 0, true), piece({4}, 1, 1, true)}, {});
    FAIL() << "a cube without one face passed";
  } catch (const InternalError& e) {
    EXPECT_NE(std::string(e.what()).find("4 boundary edges"), std::string::npos) << e.what();
  }
  // Pieces that do not share their vertices leave the cube open along their seams.
  EXPECT_THROW(assembly::run(cube_points(),
                             {piece({0, 1, 2, 3}, 0, 0, true), piece({4, 5}, 1, 1, false)}, {}),
               InternalError);
}

TEST(Assembly, RefusesAPieceThatMovedASharedVertex) {
  auto moved = cube_points();
  moved[7] += Vector3d(0, 0, 0.1);
  try {
    assembly::run(cube_points(), {piece({0, 1, 2, 3, 4}, 0, 0, true), piece({5}, 1, 1, true, moved)},
                  {});
    FAIL() << "a moved interface vertex was accepted";
  } catch (const InternalError& e) {
    EXPECT_NE(std::string(e.what()).find("moved the shared vertex 7"), std::string::npos) << e.what();
  }
}

TEST(Assembly, ReportsTheDistanceToTheReference) {
  PolygonSoup reference;
  reference.points = cube_points();
  for (const auto& f : kCubeFaces) reference.faces.push_back(f);
  const auto r = assembly::run(cube_points(), {piece({0, 1, 2, 3, 4, 5}, 0, 1, true)}, reference);
  ASSERT_TRUE(r.report.distance);
  EXPECT_LT(r.report.distance->hausdorff, 1e-12);
}

// The unit cube's surface in n×n quads per side, outward.
PolygonSoup subdivided_cube(int n) {
  PolygonSoup soup;
  std::map<std::array<int, 3>, int32_t> index;  // grid coordinates (0..n) -> vertex
  auto vertex = [&](std::array<int, 3> c) {
    auto [it, added] = index.try_emplace(c, int32_t(soup.points.size()));
    if (added) soup.points.emplace_back(double(c[0]) / n, double(c[1]) / n, double(c[2]) / n);
    return it->second;
  };
  for (int axis = 0; axis < 3; ++axis)
    for (const int side : {0, n}) {
      const int u = (axis + 1) % 3, w = (axis + 2) % 3;
      for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
          std::vector<int32_t> q;
          for (const auto [di, dj] : {std::pair{0, 0}, {1, 0}, {1, 1}, {0, 1}}) {
            std::array<int, 3> c{};
            c[size_t(axis)] = side;
            c[size_t(u)] = i + di;
            c[size_t(w)] = j + dj;
            q.push_back(vertex(c));
          }
          // (u, w, axis) is right-handed: counter-clockwise about +axis; reversed on the low side.
          if (side == 0) std::reverse(q.begin(), q.end());
          soup.faces.push_back(q);
        }
    }
  return soup;
}

assembly::Piece piece_of(const PolygonSoup& soup) {
  assembly::Piece p;
  for (const auto& q : soup.points) {
    p.mesh.add_vertex({q.x(), q.y(), q.z()});
    p.shared.push_back(-1);
  }
  for (const auto& f : soup.faces) {
    std::vector<OpenMesh::VertexHandle> corners;
    for (const int32_t v : f) corners.emplace_back(v);
    p.mesh.add_face(corners);
  }
  return p;
}

// follow_distance: a tip of the reference 0.15 above the top face's centre (a fin or a tip the
// quads cut off) pulls the mesh vertex there onto itself; with 0 nothing moves.
TEST(Assembly, FollowsTheFarPointsOfTheReference) {
  const PolygonSoup mesh = subdivided_cube(4);
  PolygonSoup reference = mesh;
  size_t tip = 0;
  for (size_t v = 0; v < reference.points.size(); ++v)
    if ((reference.points[v] - Vector3d(0.5, 0.5, 1)).norm() < 1e-12) tip = v;
  reference.points[tip].z() += 0.15;
  for (const double follow : {0.0, 0.1}) {
    assembly::Options o;
    o.follow_distance = follow;
    const auto r = assembly::run({}, {piece_of(mesh)}, reference, o);
    ASSERT_TRUE(r.report.distance);
    EXPECT_EQ(r.report.genus, 0);
    EXPECT_EQ(r.report.inverted_faces, 0);
    EXPECT_EQ(r.report.self_intersections, 0);
    if (follow == 0) {
      EXPECT_EQ(r.stats.followed_points, 0);
      EXPECT_NEAR(r.report.distance->hausdorff, 0.15, 1e-9);
    } else {
      EXPECT_EQ(r.stats.followed_points, 1);
      EXPECT_LT(r.report.distance->hausdorff, 0.05) << "the mesh vertex is on the tip";
      EXPECT_LT((r.mesh.points[tip] - reference.points[tip]).norm(), 1e-12);
    }
  }
}

// A far point that would take the mesh through itself: a flat box's top-face centre, whose
// reference dips below the box's bottom. The move passes every local test, but its faces cross
// the bottom face: it is taken back.
TEST(Assembly, DoesNotFollowAFarPointThroughTheMesh) {
  PolygonSoup mesh = subdivided_cube(4);
  for (auto& p : mesh.points) p.z() *= 0.1;
  PolygonSoup reference = mesh;
  for (auto& p : reference.points)
    if ((p - Vector3d(0.5, 0.5, 0.1)).norm() < 1e-12) p.z() = -0.3;
  assembly::Options o;
  o.follow_distance = 0.1;
  const auto r = assembly::run({}, {piece_of(mesh)}, reference, o);
  EXPECT_EQ(r.stats.followed_points, 0);
  EXPECT_EQ(r.report.self_intersections, 0);
  EXPECT_EQ(r.mesh.points, mesh.points);
}

}  // namespace
}  // namespace angiomesh
