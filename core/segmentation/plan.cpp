// Algorithm 1 of the paper on the skeleton tree (core/segmentation/segmentation.h, step 1).
#include "angiomesh/segmentation/segmentation.h"
#include "angiomesh/util/error.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <unordered_map>

namespace angiomesh::segmentation {
namespace {

constexpr const char* kStage = "segmentation";

uint64_t directed_key(int32_t from, int32_t to) {
  return (uint64_t(uint32_t(from)) << 32) | uint32_t(to);
}

struct Tree {
  std::vector<Eigen::Vector3d> position;
  std::vector<std::vector<std::pair<int32_t, double>>> adjacency;  // (neighbour, r(e))

  explicit Tree(const skeleton::Skeleton& s) : adjacency(s.nodes.size()) {
    for (const auto& n : s.nodes) position.push_back(n.position);
    for (const auto& e : s.edges) {
      // An edge whose L_e was empty carries the skeleton's fallback radius; never zero here.
      const double r = e.radius > 0 ? e.radius
                                    : 0.5 * (s.nodes[size_t(e.a)].radius + s.nodes[size_t(e.b)].radius);
      adjacency[size_t(e.a)].emplace_back(e.b, r);
      adjacency[size_t(e.b)].emplace_back(e.a, r);
    }
  }
  size_t degree(int32_t v) const { return adjacency[size_t(v)].size(); }
};

// One junction set while Algorithm 1 runs: V_J (sorted), the centres merged into it, the balls
// that bound it (for a quick disjointness test) and its cuts C_J.
struct WorkSet {
  std::vector<int32_t> nodes;
  std::vector<int32_t> centres;
  std::vector<std::pair<Eigen::Vector3d, double>> balls;
  std::vector<SkeletonCut> cuts;

  bool contains(int32_t v) const { return std::binary_search(nodes.begin(), nodes.end(), v); }
};

// Grows V_J from a junction or endpoint j and finds its cuts C_J (the first loop of Algorithm 1).
WorkSet grow(const Tree& tree, int32_t j, double factor) {
  double r = 0;
  for (const auto& [k, radius] : tree.adjacency[size_t(j)]) r = std::max(r, radius);
  const double reach = factor * r;
  const Eigen::Vector3d& centre = tree.position[size_t(j)];
  WorkSet set;
  set.centres = {j};
  set.balls = {{centre, reach}};
  std::vector<int32_t> queue = {j};
  std::vector<int32_t> parent = {-1};
  for (size_t q = 0; q < queue.size(); ++q) {
    const int32_t i = queue[q];
    for (const auto& [k, radius] : tree.adjacency[size_t(i)]) {
      if (k == parent[q]) continue;
      const Eigen::Vector3d& vk = tree.position[size_t(k)];
      if ((vk - centre).norm() <= reach) {
        queue.push_back(k);
        parent.push_back(i);
        continue;
      }
      // ‖(v_i − v_j) + α(v_k − v_i)‖ = reach: the larger root of a quadratic in α; it lies in
      // [0, 1) because v_i is inside the ball and v_k outside.
      const Eigen::Vector3d a = tree.position[size_t(i)] - centre;
      const Eigen::Vector3d d = vk - tree.position[size_t(i)];
      const double dd = d.squaredNorm(), ad = a.dot(d);
      const double disc = std::max(0.0, ad * ad - dd * (a.squaredNorm() - reach * reach));
      const double alpha = std::clamp((-ad + std::sqrt(disc)) / dd, 0.0, std::nextafter(1.0, 0.0));
      set.cuts.push_back({i, k, alpha, 0});
    }
  }
  set.nodes = std::move(queue);
  std::sort(set.nodes.begin(), set.nodes.end());
  return set;
}

// The merge conditions of Algorithm 1, plus node sharing (which the three conditions imply except
// when one set lies inside the other with the same cuts; merging is then harmless).
bool overlap(const WorkSet& a, const WorkSet& b) {
  bool near = false;
  for (const auto& [ca, ra] : a.balls)
    for (const auto& [cb, rb] : b.balls) near = near || (ca - cb).norm() <= ra + rb;
  if (!near) return false;
  for (const auto& c : a.cuts)
    if (b.contains(c.from) && b.contains(c.to)) return true;  // a's cut edge is in E_b
  for (const auto& c : b.cuts)
    if (a.contains(c.from) && a.contains(c.to)) return true;  // b's cut edge is in E_a
  for (const auto& ca : a.cuts)
    for (const auto& cb : b.cuts)
      if (ca.from == cb.to && ca.to == cb.from && ca.alpha + cb.alpha > 1) return true;
  for (int32_t v : a.nodes)
    if (b.contains(v)) return true;
  return false;
}

// The union: every tree edge between the merged nodes is interior, so a cut survives only on an
// edge that leaves the union; a directed edge cut by both keeps the outer cut.
WorkSet merge(WorkSet a, const WorkSet& b) {
  WorkSet m;
  std::set_union(a.nodes.begin(), a.nodes.end(), b.nodes.begin(), b.nodes.end(),
                 std::back_inserter(m.nodes));
  m.centres = std::move(a.centres);
  m.centres.insert(m.centres.end(), b.centres.begin(), b.centres.end());
  std::sort(m.centres.begin(), m.centres.end());
  m.balls = std::move(a.balls);
  m.balls.insert(m.balls.end(), b.balls.begin(), b.balls.end());
  std::vector<SkeletonCut> cuts = std::move(a.cuts);
  cuts.insert(cuts.end(), b.cuts.begin(), b.cuts.end());
  std::sort(cuts.begin(), cuts.end(), [](const SkeletonCut& x, const SkeletonCut& y) {
    return std::tie(x.from, x.to, y.alpha) < std::tie(y.from, y.to, x.alpha);  // larger α first
  });
  for (const auto& c : cuts) {
    if (m.contains(c.to)) continue;
    if (!m.cuts.empty() && m.cuts.back().from == c.from && m.cuts.back().to == c.to) continue;
    m.cuts.push_back(c);
  }
  return m;
}

// Walks from a cut into its tube until the cut at the other end.
Chain trace_chain(const Tree& tree, const std::vector<SkeletonCut>& cuts,
                  const std::unordered_map<uint64_t, int32_t>& cut_at,
                  const std::vector<int32_t>& set_of, int32_t start) {
  Chain chain;
  chain.cut_a = start;
  const SkeletonCut& c = cuts[size_t(start)];
  auto radius_of = [&](int32_t x, int32_t y) {
    for (const auto& [k, r] : tree.adjacency[size_t(x)])
      if (k == y) return r;
    return 0.0;
  };
  const Eigen::Vector3d& p0 = tree.position[size_t(c.from)];
  chain.polyline.push_back(p0 + c.alpha * (tree.position[size_t(c.to)] - p0));
  chain.radii.push_back(radius_of(c.from, c.to));
  chain.nodes.push_back(-1);
  int32_t prev = c.from, cur = c.to;
  for (size_t guard = 0; guard <= tree.position.size(); ++guard) {
    const double r = radius_of(prev, cur);
    if (const auto it = cut_at.find(directed_key(cur, prev)); it != cut_at.end()) {
      const SkeletonCut& end = cuts[size_t(it->second)];
      const Eigen::Vector3d& q0 = tree.position[size_t(end.from)];
      chain.polyline.push_back(q0 + end.alpha * (tree.position[size_t(end.to)] - q0));
      chain.radii.push_back(r);
      chain.nodes.push_back(-1);
      chain.cut_b = it->second;
      for (size_t i = 1; i < chain.polyline.size(); ++i)
        chain.length += (chain.polyline[i] - chain.polyline[i - 1]).norm();
      return chain;
    }
    if (set_of[size_t(cur)] >= 0 || tree.degree(cur) != 2)
      throw InternalError(kStage, "skeleton node " + std::to_string(cur) +
                                      " lies between junction sets but is not on a tube");
    const int32_t next = tree.adjacency[size_t(cur)][0].first == prev
                             ? tree.adjacency[size_t(cur)][1].first
                             : tree.adjacency[size_t(cur)][0].first;
    chain.polyline.push_back(tree.position[size_t(cur)]);
    chain.radii.push_back(0.5 * (r + radius_of(cur, next)));
    chain.nodes.push_back(cur);
    prev = cur;
    cur = next;
  }
  throw InternalError(kStage, "tube walk did not end at a cut");
}

}  // namespace

Plan plan_cuts(const skeleton::Skeleton& skeleton, double factor) {
  if (!(factor > 0 && factor <= 10))
    throw InvalidInput(kStage, "junction_radius_factor must be in (0, 10], got " +
                                   std::to_string(factor));
  const size_t n = skeleton.nodes.size();
  if (n == 0) throw InvalidInput(kStage, "the skeleton is empty");
  if (skeleton.edges.size() + 1 != n)
    throw InvalidInput(kStage, "the skeleton is not a tree: " + std::to_string(n) + " nodes, " +
                                   std::to_string(skeleton.edges.size()) + " edges");
  const Tree tree(skeleton);

  // "collect junction segments": one set per junction (degree >= 3) and endpoint (degree 1).
  std::vector<WorkSet> sets;
  for (int32_t v = 0; v < int32_t(n); ++v)
    if (tree.degree(v) != 2) sets.push_back(grow(tree, v, factor));

  // "merge overlapping", until no pair overlaps; the lower index keeps the merged set, so the
  // result depends only on the skeleton.
  Plan plan;
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t a = 0; a < sets.size() && !merged; ++a)
      for (size_t b = a + 1; b < sets.size() && !merged; ++b)
        if (overlap(sets[a], sets[b])) {
          sets[a] = merge(std::move(sets[a]), sets[b]);
          sets.erase(sets.begin() + std::ptrdiff_t(b));
          ++plan.sets_merged;
          merged = true;
        }
  }

  std::vector<int32_t> set_of(n, -1);
  std::unordered_map<uint64_t, int32_t> cut_at;
  for (size_t s = 0; s < sets.size(); ++s) {
    for (int32_t v : sets[s].nodes) set_of[size_t(v)] = int32_t(s);
    for (auto c : sets[s].cuts) {
      c.set = int32_t(s);
      cut_at[directed_key(c.from, c.to)] = int32_t(plan.cuts.size());
      plan.cuts.push_back(c);
    }
    plan.sets.push_back({std::move(sets[s].nodes), std::move(sets[s].centres)});
  }
  for (int32_t c = 0; c < int32_t(plan.cuts.size()); ++c) {
    Chain chain = trace_chain(tree, plan.cuts, cut_at, set_of, c);
    if (chain.cut_b == c) throw InternalError(kStage, "a tube returns to its own cut");
    if (chain.cut_a < chain.cut_b) plan.chains.push_back(std::move(chain));
  }
  if (plan.chains.size() * 2 != plan.cuts.size())
    throw InternalError(kStage, "cuts do not pair into tubes");
  return plan;
}

}  // namespace angiomesh::segmentation
