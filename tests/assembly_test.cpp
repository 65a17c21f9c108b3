// Stage 9: merging pieces along shared vertices, and the checks on the result
// (core/assembly/assembly.h).
#include "angiomesh/assembly/assembly.h"

#include "angiomesh/util/error.h"

#include <gtest/gtest.h>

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

}  // namespace
}  // namespace angiomesh
