// Stage 6: Algorithm 1 on skeletons built in code, and the cut mesh's invariants on the phantoms
// (core/segmentation/segmentation.h).
#include "angiomesh/segmentation/segmentation.h"

#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"
#include "support/test_support.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <limits>
#include <map>
#include <set>

namespace angiomesh {
namespace {

using Eigen::Vector3d;
using segmentation::Kind;

// A skeleton from straight arms: each arm is a list of points from the shared centre (excluded).
struct SkeletonBuilder {
  skeleton::Skeleton s;
  int32_t add(const Vector3d& p) {
    s.nodes.push_back({p, 1.0, {}});
    return int32_t(s.nodes.size() - 1);
  }
  void link(int32_t a, int32_t b, double r = 1.0) { s.edges.push_back({a, b, r}); }
  // Nodes every `step` from `from` (excluded) to `to` (included); returns the last node.
  int32_t arm(int32_t from, const Vector3d& to, double step, double r = 1.0) {
    const Vector3d a = s.nodes[size_t(from)].position;
    const int n = int(std::lround((to - a).norm() / step));
    int32_t prev = from;
    for (int i = 1; i <= n; ++i) {
      const int32_t v = add(a + (to - a) * (double(i) / n));
      link(prev, v, r);
      prev = v;
    }
    return prev;
  }
};

Vector3d cut_point(const skeleton::Skeleton& s, const segmentation::SkeletonCut& c) {
  const Vector3d a = s.nodes[size_t(c.from)].position, b = s.nodes[size_t(c.to)].position;
  return a + c.alpha * (b - a);
}

TEST(SegmentationPlan, CutsAYAtOneAndAHalfRadiiFromEachJunctionAndEndpoint) {
  SkeletonBuilder b;
  const int32_t centre = b.add({0, 0, 0});
  for (const Vector3d& dir : {Vector3d(1, 0, 0), Vector3d(-0.5, std::sqrt(0.75), 0), Vector3d(-0.5, -std::sqrt(0.75), 0)})
    b.arm(centre, 20 * dir, 0.5);
  const auto plan = segmentation::plan_cuts(b.s, 1.5);
  ASSERT_EQ(plan.sets.size(), 4u) << "one junction, three endpoints";
  EXPECT_EQ(plan.sets_merged, 0);
  ASSERT_EQ(plan.cuts.size(), 6u);
  ASSERT_EQ(plan.chains.size(), 3u);
  for (const auto& c : plan.cuts) {
    const auto& set = plan.sets[size_t(c.set)];
    ASSERT_EQ(set.centres.size(), 1u);
    const Vector3d centre_point = b.s.nodes[size_t(set.centres[0])].position;
    EXPECT_NEAR((cut_point(b.s, c) - centre_point).norm(), 1.5, 1e-9) << "cut at 1.5 r";
    EXPECT_TRUE(std::binary_search(set.nodes.begin(), set.nodes.end(), c.from));
    EXPECT_FALSE(std::binary_search(set.nodes.begin(), set.nodes.end(), c.to));
  }
  for (const auto& chain : plan.chains) {
    EXPECT_NEAR(chain.length, 20 - 3, 1e-9) << "tube between the two cuts of an arm";
    EXPECT_NE(plan.cuts[size_t(chain.cut_a)].set, plan.cuts[size_t(chain.cut_b)].set);
  }
}

TEST(SegmentationPlan, TheGrowthFactorScalesTheCuts) {
  SkeletonBuilder b;
  const int32_t a = b.add({0, 0, 0});
  b.arm(a, {30, 0, 0}, 0.5, 2.0);
  const auto plan = segmentation::plan_cuts(b.s, 2.5);
  ASSERT_EQ(plan.chains.size(), 1u);
  EXPECT_NEAR(plan.chains[0].length, 30 - 2 * 2.5 * 2.0, 1e-9);
}

TEST(SegmentationPlan, MergesJunctionsWhoseCutEdgeLiesInTheOther) {
  // An H: junctions at x = 0 and x = 2 (r = 1, reach 1.5), each with two long arms.
  SkeletonBuilder b;
  const int32_t j1 = b.add({0, 0, 0});
  const int32_t j2 = b.arm(j1, {2, 0, 0}, 0.5);
  b.arm(j1, {0, 15, 0}, 0.5);
  b.arm(j1, {0, -15, 0}, 0.5);
  b.arm(j2, {2, 15, 0}, 0.5);
  b.arm(j2, {2, -15, 0}, 0.5);
  const auto plan = segmentation::plan_cuts(b.s, 1.5);
  EXPECT_EQ(plan.sets_merged, 1);
  ASSERT_EQ(plan.sets.size(), 5u) << "the merged junction and four endpoints";
  const auto merged = std::find_if(plan.sets.begin(), plan.sets.end(),
                                   [](const auto& s) { return s.centres.size() == 2; });
  ASSERT_NE(merged, plan.sets.end());
  int cuts_of_merged = 0;
  for (const auto& c : plan.cuts) cuts_of_merged += plan.sets[size_t(c.set)].centres.size() == 2;
  EXPECT_EQ(cuts_of_merged, 4) << "the H's four arms; the bar between the junctions is interior";
  EXPECT_EQ(plan.chains.size(), 4u);
}

TEST(SegmentationPlan, MergesCutsThatOverlapOnOneEdgeAndKeepsThoseThatDoNot) {
  // Junctions 3.2 apart joined by nodes at x = 1 and x = 2.2: the edge (1, 2.2) is cut from both
  // sides. With r = 1.2 (reach 1.8) the cuts sit at α = 2/3 from each side: α + β > 1, merge.
  // With r = 1 (reach 1.5) they sit at α = β = 5/12: a short tube of 1.2·(1 − 5/6) remains.
  for (const double r : {1.2, 1.0}) {
    SkeletonBuilder b;
    const int32_t j1 = b.add({0, 0, 0});
    const int32_t m1 = b.add({1, 0, 0}), m2 = b.add({2.2, 0, 0}), j2 = b.add({3.2, 0, 0});
    b.link(j1, m1, r);
    b.link(m1, m2, r);
    b.link(m2, j2, r);
    for (const int32_t j : {j1, j2}) {
      const double x = b.s.nodes[size_t(j)].position.x();
      b.arm(j, {x, 12, 0}, 0.5, r);
      b.arm(j, {x, -12, 0}, 0.5, r);
    }
    const auto plan = segmentation::plan_cuts(b.s, 1.5);
    if (r == 1.2) {
      EXPECT_EQ(plan.sets_merged, 1);
      EXPECT_EQ(plan.chains.size(), 4u);
    } else {
      EXPECT_EQ(plan.sets_merged, 0);
      ASSERT_EQ(plan.chains.size(), 5u);
      const auto shortest = std::min_element(plan.chains.begin(), plan.chains.end(),
                                             [](const auto& a, const auto& c) { return a.length < c.length; });
      EXPECT_NEAR(shortest->length, 1.2 * (1 - 2 * 5.0 / 12), 1e-9);
    }
  }
}

TEST(SegmentationPlan, RejectsBadInput) {
  SkeletonBuilder b;
  const int32_t a = b.add({0, 0, 0});
  const int32_t c = b.arm(a, {5, 0, 0}, 1);
  EXPECT_THROW(segmentation::plan_cuts(b.s, 0), InvalidInput);
  EXPECT_THROW(segmentation::plan_cuts(skeleton::Skeleton{}, 1.5), InvalidInput);
  b.link(c, a);  // a cycle
  EXPECT_THROW(segmentation::plan_cuts(b.s, 1.5), InvalidInput);
}

// ---- The cut mesh, on the phantoms ----

struct Case {
  TriMesh mesh;
  skeleton::Skeleton skeleton;
  segmentation::Result result;
};

Case make_case(phantom::Preset preset) {
  auto p = testing::normalized_phantom(preset);
  const auto ls = levelset::run(p.volume, {levelset::automatic_seed(p.volume)});
  conditioning::Options co;
  co.voxel_size = p.volume.spacing.mean();
  co.check_self_intersections = false;
  Case c;
  c.mesh = conditioning::run(isosurface::run(p.volume, ls).mesh, co).mesh;
  c.skeleton = skeleton::run(c.mesh).skeleton;
  c.result = segmentation::run(c.mesh, c.skeleton);
  return c;
}

const Case& cached(phantom::Preset preset) {
  static std::map<phantom::Preset, Case> cases;
  auto it = cases.find(preset);
  if (it == cases.end()) it = cases.emplace(preset, make_case(preset)).first;
  return it->second;
}

class SegmentationOnPhantom : public ::testing::TestWithParam<phantom::Preset> {};

TEST_P(SegmentationOnPhantom, TubesAreCylindersAndJunctionsSpheresWithKHoles) {
  const auto& c = cached(GetParam());
  const auto& r = c.result;
  ASSERT_GT(r.stats.cuts_applied, 0);
  EXPECT_EQ(r.segments.size(), r.interfaces.size() + 1);
  int64_t tubes = 0;
  for (size_t i = 0; i < r.segments.size(); ++i) {
    const auto& seg = r.segments[i];
    const auto rep = mesh::report(mesh::to_soup(segmentation::extract(r, int32_t(i))));
    const int64_t k = int64_t(seg.interfaces.size());
    EXPECT_TRUE(rep.manifold) << "segment " << i;
    EXPECT_TRUE(rep.oriented) << "segment " << i;
    EXPECT_EQ(rep.components, 1) << "segment " << i;
    EXPECT_EQ(rep.boundary_loops, k) << "segment " << i << ": one boundary loop per interface";
    EXPECT_EQ(rep.euler_characteristic, 2 - k) << "segment " << i;
    if (seg.kind == Kind::kTube) {
      ASSERT_EQ(k, 2) << "segment " << i;
      EXPECT_EQ(r.interfaces[size_t(seg.interfaces[0])].chain,
                r.interfaces[size_t(seg.interfaces[1])].chain)
          << "a tube is the part of one chain between its cuts";
    }
    if (k == 1) EXPECT_EQ(seg.kind, Kind::kEndpoint);
    if (k != 1 && k != 2) EXPECT_EQ(seg.kind, Kind::kJunction);
    if (seg.kind == Kind::kTube) {
      ++tubes;
      EXPECT_GT(seg.length, 0);
      EXPECT_GE(seg.skeleton.size(), 2u);
    }
  }
  EXPECT_EQ(tubes, r.stats.tubes);
}

TEST_P(SegmentationOnPhantom, SegmentsGlueBackIntoTheInputMesh) {
  const auto& c = cached(GetParam());
  const auto& r = c.result;
  // The input's vertices keep their index and position; each split edge adds a vertex and
  // splits its two triangles.
  ASSERT_GE(r.mesh.n_vertices(), c.mesh.n_vertices());
  for (auto v : c.mesh.vertices()) ASSERT_EQ(r.mesh.point(v), c.mesh.point(v));
  EXPECT_EQ(int64_t(r.mesh.n_vertices()), int64_t(c.mesh.n_vertices()) + r.stats.edges_split);
  EXPECT_EQ(int64_t(r.mesh.n_faces()), int64_t(c.mesh.n_faces()) + 2 * r.stats.edges_split);
  // Gluing every segment's faces back by their vertex maps gives each face of the split mesh once.
  std::multiset<std::vector<int32_t>> glued, split;
  for (size_t i = 0; i < r.segments.size(); ++i) {
    std::vector<int32_t> map;
    const TriMesh part = segmentation::extract(r, int32_t(i), &map);
    for (auto f : part.faces()) {
      std::vector<int32_t> face;
      for (auto v : part.fv_range(f)) face.push_back(map[size_t(v.idx())]);
      std::rotate(face.begin(), std::min_element(face.begin(), face.end()), face.end());
      glued.insert(face);
    }
  }
  for (auto f : r.mesh.faces()) {
    std::vector<int32_t> face;
    for (auto v : r.mesh.fv_range(f)) face.push_back(v.idx());
    std::rotate(face.begin(), std::min_element(face.begin(), face.end()), face.end());
    split.insert(face);
  }
  EXPECT_EQ(glued, split);
  const auto rep = mesh::report(mesh::to_soup(r.mesh));
  EXPECT_TRUE(rep.closed && rep.manifold && rep.oriented);
  EXPECT_EQ(rep.genus, 0);
  // Every split vertex lies on its edge, so the surface did not move: distance to the input 0.
  const auto d = mesh::distance(mesh::to_soup(r.mesh), mesh::to_soup(c.mesh));
  EXPECT_LT(d.hausdorff, 1e-9);
}

TEST_P(SegmentationOnPhantom, LoopsArePlanarDisjointAndAroundTheirOwnVessel) {
  const auto& c = cached(GetParam());
  const auto& r = c.result;
  std::set<int32_t> seen;
  for (size_t i = 0; i < r.interfaces.size(); ++i) {
    const auto& f = r.interfaces[i];
    ASSERT_GE(f.loop.size(), 3u);
    double max_distance = 0;
    for (int32_t v : f.loop) {
      EXPECT_TRUE(seen.insert(v).second) << "interface " << i << " shares a vertex with another";
      const auto& p = r.mesh.point(OpenMesh::VertexHandle(v));
      const Vector3d q(p[0], p[1], p[2]);
      EXPECT_NEAR((q - f.point).dot(f.normal), 0, 1e-9) << "loop vertex off the cut plane";
      max_distance = std::max(max_distance, (q - f.point).norm());
    }
    // One vessel's cross-section, not a neighbour's: within a few radii of the cut point.
    EXPECT_LT(max_distance, 3 * f.radius + 2) << "interface " << i;
    EXPECT_NE(f.junction_segment, f.tube_segment);
    const auto& tube_side = r.segments[size_t(f.tube_segment)].interfaces;
    EXPECT_TRUE(std::count(tube_side.begin(), tube_side.end(), int32_t(i)));
  }
  // No two loops closer than a mean edge (the cut that would be is moved into its tube).
  double h = 0;
  for (auto e : c.mesh.edges()) h += c.mesh.calc_edge_length(e);
  h /= double(c.mesh.n_edges());
  for (size_t i = 0; i < r.interfaces.size(); ++i)
    for (size_t j = i + 1; j < r.interfaces.size(); ++j) {
      double nearest = std::numeric_limits<double>::infinity();
      for (int32_t a : r.interfaces[i].loop)
        for (int32_t b : r.interfaces[j].loop)
          nearest = std::min(nearest, (r.mesh.point(OpenMesh::VertexHandle(a)) -
                                       r.mesh.point(OpenMesh::VertexHandle(b))).norm());
      EXPECT_GE(nearest, h * (1 - 1e-9)) << "interfaces " << i << " and " << j;
    }
}

INSTANTIATE_TEST_SUITE_P(Presets, SegmentationOnPhantom,
                         ::testing::Values(phantom::Preset::kTree, phantom::Preset::kLoop,
                                           phantom::Preset::kKissing, phantom::Preset::kTortuous,
                                           phantom::Preset::kStenosis),
                         [](const auto& info) { return phantom::to_string(info.param); });

TEST(Segmentation, TreePhantomHasItsBranchesAsTubesBetweenJunctions) {
  const auto& r = cached(phantom::Preset::kTree).result;
  EXPECT_GE(r.stats.junctions, 1);
  EXPECT_GE(r.stats.endpoints, 3);
  EXPECT_GE(r.stats.tubes, r.stats.endpoints) << "every endpoint cap is followed by a tube";
  EXPECT_EQ(r.stats.cuts_dropped, 0);
}

TEST(Segmentation, DropsCutsThatFindNoLoopAndStillSplitsConsistently) {
  // The skeleton moved 50 mm off the surface: the plan is the same (Algorithm 1 only sees the
  // tree), but no plane loop winds around any cut point, so every cut is moved along its tube,
  // then dropped, and the surface stays one junction segment with no interface.
  const auto& c = cached(phantom::Preset::kTree);
  skeleton::Skeleton away = c.skeleton;
  for (auto& n : away.nodes) n.position += Vector3d(50, 0, 0);
  const auto r = segmentation::run(c.mesh, away);
  EXPECT_EQ(r.stats.cuts_planned, c.result.stats.cuts_planned);
  EXPECT_EQ(r.stats.cuts_dropped, r.stats.cuts_planned);
  EXPECT_EQ(r.stats.cuts_applied, 0);
  ASSERT_EQ(r.segments.size(), 1u);
  EXPECT_EQ(r.segments[0].kind, Kind::kJunction);
  EXPECT_EQ(r.segments[0].euler_characteristic, 2);
}

TEST(Segmentation, MergesTheJunctionsAtBothEndsOfATubeShorterThanTheMinimum) {
  // The threshold between the tree's two shortest planned tubes: exactly the shortest one is not
  // cut out, so its junctions and it become one segment and every invariant still holds.
  const auto& c = cached(phantom::Preset::kTree);
  const auto plan = segmentation::plan_cuts(c.skeleton, 1.5);
  std::vector<double> lengths;
  for (const auto& chain : plan.chains) lengths.push_back(chain.length);
  std::sort(lengths.begin(), lengths.end());
  ASSERT_GE(lengths.size(), 2u);
  ASSERT_LT(lengths[0], lengths[1]) << "the test needs one shortest tube";
  segmentation::Options o;
  o.min_tube_length = 0.5 * (lengths[0] + lengths[1]);
  const auto r = segmentation::run(c.mesh, c.skeleton, o);
  EXPECT_EQ(r.stats.short_tubes_merged, 1);
  EXPECT_EQ(r.stats.cuts_applied + r.stats.cuts_dropped, c.result.stats.cuts_planned - 2);
  EXPECT_EQ(r.interfaces.size() + 2, c.result.interfaces.size());
  EXPECT_EQ(r.stats.tubes, c.result.stats.tubes - 1);
  EXPECT_EQ(r.segments.size(), c.result.segments.size() - 2) << "two junctions and a tube → one";
  std::set<int32_t> chains_cut;
  for (const auto& f : r.interfaces) chains_cut.insert(f.chain);
  for (int32_t chain = 0; chain < int32_t(plan.chains.size()); ++chain)
    EXPECT_EQ(chains_cut.count(chain), plan.chains[size_t(chain)].length < o.min_tube_length ? 0u : 1u)
        << "chain " << chain << " of length " << plan.chains[size_t(chain)].length;
  for (size_t i = 0; i < r.segments.size(); ++i) {
    const auto rep = mesh::report(mesh::to_soup(segmentation::extract(r, int32_t(i))));
    const int64_t k = int64_t(r.segments[i].interfaces.size());
    EXPECT_EQ(rep.components, 1) << "segment " << i;
    EXPECT_EQ(rep.boundary_loops, k) << "segment " << i;
    EXPECT_EQ(rep.euler_characteristic, 2 - k) << "segment " << i;
  }
  o.min_tube_length = -1;
  EXPECT_THROW(segmentation::run(c.mesh, c.skeleton, o), InvalidInput);
}

TEST(Segmentation, IsDeterministic) {
  const auto& c = cached(phantom::Preset::kLoop);
  const auto again = segmentation::run(c.mesh, c.skeleton);
  EXPECT_EQ(again.face_segment, c.result.face_segment);
  ASSERT_EQ(again.interfaces.size(), c.result.interfaces.size());
  for (size_t i = 0; i < again.interfaces.size(); ++i)
    EXPECT_EQ(again.interfaces[i].loop, c.result.interfaces[i].loop);
}

TEST(Segmentation, SoupCarriesSegmentAndKindPerFace) {
  const auto& r = cached(phantom::Preset::kTree).result;
  const auto soup = segmentation::to_soup(r);
  ASSERT_EQ(soup.face_ints.at("segment").size(), soup.faces.size());
  ASSERT_EQ(soup.face_ints.at("kind").size(), soup.faces.size());
  for (size_t f = 0; f < soup.faces.size(); ++f) {
    const int32_t s = soup.face_ints.at("segment")[f];
    EXPECT_EQ(soup.face_ints.at("kind")[f], int32_t(r.segments[size_t(s)].kind));
  }
}

}  // namespace
}  // namespace angiomesh
