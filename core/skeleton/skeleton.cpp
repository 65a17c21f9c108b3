// Stage 5: tree rules, radii and artifacts of the skeleton (core/skeleton/skeleton.h).
#include "angiomesh/skeleton/skeleton.h"

#include "angiomesh/skeleton/skeleton_internal.h"
#include "angiomesh/util/error.h"

#include <Eigen/Eigenvalues>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <sstream>
#include <unordered_map>

namespace angiomesh::skeleton {
namespace {

using Clock = std::chrono::steady_clock;
using Eigen::Vector3d;
constexpr const char* kStage = "skeleton";

double since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

struct DisjointSets {
  explicit DisjointSets(size_t n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  size_t find(size_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  bool unite(size_t a, size_t b) {
    a = find(a), b = find(b);
    if (a == b) return false;
    parent[a] = b;
    return true;
  }
  std::vector<size_t> parent;
};

// The working graph: nodes may be removed (alive = false) while the rules run.
class Graph {
 public:
  Graph(const TriMesh& mesh, detail::RawSkeleton raw) : mesh_(mesh) {
    const size_t n = raw.positions.size();
    nodes_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      nodes_[i].position = raw.positions[i];
      nodes_[i].parents = std::move(raw.parents[i]);
    }
    raw_edges_ = std::move(raw.edges);
    adjacency_.resize(n);
  }

  // Step 4: minimum spanning tree by length; components left apart are joined by their closest
  // pair of nodes (not seen in practice; kept so T is always connected).
  int64_t make_tree() {
    auto& e = raw_edges_;
    std::sort(e.begin(), e.end(), [&](auto x, auto y) { return length(x) < length(y); });
    DisjointSets sets(nodes_.size());
    int64_t broken = 0;
    for (auto [a, b] : e) {
      if (a == b) continue;
      if (sets.unite(size_t(a), size_t(b))) add_edge(a, b);
      else ++broken;
    }
    for (;;) {
      double best = std::numeric_limits<double>::infinity();
      std::pair<int32_t, int32_t> link{-1, -1};
      for (size_t i = 0; i < nodes_.size(); ++i)
        for (size_t j = i + 1; j < nodes_.size(); ++j)
          if (sets.find(i) != sets.find(j)) {
            const double d = (nodes_[i].position - nodes_[j].position).norm();
            if (d < best) best = d, link = {int32_t(i), int32_t(j)};
          }
      if (link.first < 0) break;
      spdlog::warn("skeleton: joining two skeleton components over {:.2f} mm", best);
      sets.unite(size_t(link.first), size_t(link.second));
      add_edge(link.first, link.second);
    }
    return broken;
  }

  // Step 8: r(e) by §2.2 for every edge, node radii from them.
  int64_t update_radii() {
    std::vector<int32_t> node_of(mesh_.n_vertices(), -1);
    for (size_t i = 0; i < nodes_.size(); ++i)
      if (alive(i))
        for (int32_t v : nodes_[i].parents) node_of[size_t(v)] = int32_t(i);
    std::unordered_map<uint64_t, int32_t> edge_of;
    std::vector<std::pair<int32_t, int32_t>> edges;  // (a, b)
    for (size_t i = 0; i < nodes_.size(); ++i)
      for (int32_t j : adjacency_[i])
        if (int32_t(i) < j) {
          edge_of[key(int32_t(i), j)] = int32_t(edges.size());
          edges.emplace_back(int32_t(i), j);
        }
    // L_e as (edge, vertex) pairs, deduplicated.
    std::vector<std::pair<int32_t, int32_t>> members;
    for (auto he : mesh_.edges()) {
      const int32_t p = mesh_.from_vertex_handle(mesh_.halfedge_handle(he, 0)).idx();
      const int32_t q = mesh_.to_vertex_handle(mesh_.halfedge_handle(he, 0)).idx();
      const int32_t a = node_of[size_t(p)], b = node_of[size_t(q)];
      if (a < 0 || b < 0 || a == b) continue;
      const auto it = edge_of.find(key(std::min(a, b), std::max(a, b)));
      if (it == edge_of.end()) continue;
      members.emplace_back(it->second, p);
      members.emplace_back(it->second, q);
    }
    std::sort(members.begin(), members.end());
    members.erase(std::unique(members.begin(), members.end()), members.end());
    std::vector<double> sum(edges.size(), 0);
    std::vector<int64_t> count(edges.size(), 0);
    for (auto [e, v] : members) {
      const Vector3d& vi = nodes_[size_t(edges[size_t(e)].first)].position;
      const Vector3d& vj = nodes_[size_t(edges[size_t(e)].second)].position;
      const Vector3d d = (vj - vi).normalized();
      const auto& pm = mesh_.point(TriMesh::VertexHandle(v));
      const Vector3d x = Vector3d(pm[0], pm[1], pm[2]) - vi;
      sum[size_t(e)] += (x - d * d.dot(x)).norm();  // ‖(I − d dᵀ)(p − v_i)‖
      ++count[size_t(e)];
    }
    radii_.clear();
    int64_t empty = 0;
    for (size_t e = 0; e < edges.size(); ++e) {
      double r = 0;
      if (count[e] > 0) {
        r = sum[e] / double(count[e]);
      } else {
        ++empty;
        r = 0.5 * (sphere_radius(edges[e].first) + sphere_radius(edges[e].second));
      }
      radii_[key(edges[e].first, edges[e].second)] = r;
    }
    return empty;
  }

  // Step 5: one round; returns the branches pruned.
  int64_t prune_round(double factor) {
    // Per junction, its shortest endpoint branch that is a bump.
    std::unordered_map<int32_t, std::pair<double, std::vector<int32_t>>> best;
    for (size_t leaf = 0; leaf < nodes_.size(); ++leaf) {
      if (!alive(leaf) || adjacency_[leaf].size() != 1) continue;
      std::vector<int32_t> chain{int32_t(leaf)};
      double len = 0;
      int32_t prev = -1, cur = int32_t(leaf);
      while (true) {
        int32_t next = adjacency_[size_t(cur)][0] == prev && adjacency_[size_t(cur)].size() > 1
                           ? adjacency_[size_t(cur)][1]
                           : adjacency_[size_t(cur)][0];
        len += (nodes_[size_t(next)].position - nodes_[size_t(cur)].position).norm();
        prev = cur, cur = next;
        if (adjacency_[size_t(cur)].size() != 2) break;
        chain.push_back(cur);
      }
      if (adjacency_[size_t(cur)].size() < 3) continue;  // the whole tree is one path
      double r = 0;
      for (int32_t k : adjacency_[size_t(cur)])
        if (k != prev) r = std::max(r, radius(cur, k));
      if (len >= factor * r) continue;
      auto [it, fresh] = best.try_emplace(cur, len, chain);
      if (!fresh && len < it->second.first) it->second = {len, chain};
    }
    for (auto& [junction, branch] : best) {
      // From the junction outwards, so each absorbed node hands its next one to the junction.
      for (auto v = branch.second.rbegin(); v != branch.second.rend(); ++v) absorb(junction, *v);
    }
    return int64_t(best.size());
  }

  // Step 6: one round; returns the junction pairs merged.
  int64_t merge_round(double factor) {
    for (size_t j = 0; j < nodes_.size(); ++j) {
      if (!alive(j) || adjacency_[j].size() < 3) continue;
      for (int32_t first : std::vector<int32_t>(adjacency_[j])) {
        std::vector<int32_t> chain;
        double len = (nodes_[size_t(first)].position - nodes_[j].position).norm();
        int32_t prev = int32_t(j), cur = first;
        while (adjacency_[size_t(cur)].size() == 2) {
          chain.push_back(cur);
          const int32_t next =
              adjacency_[size_t(cur)][0] == prev ? adjacency_[size_t(cur)][1] : adjacency_[size_t(cur)][0];
          len += (nodes_[size_t(next)].position - nodes_[size_t(cur)].position).norm();
          prev = cur, cur = next;
        }
        if (adjacency_[size_t(cur)].size() < 3) continue;
        const double r = std::max(max_radius(int32_t(j)), max_radius(cur));
        if (len >= factor * r) continue;
        const Vector3d mid = 0.5 * (nodes_[j].position + nodes_[size_t(cur)].position);
        for (int32_t v : chain) absorb(int32_t(j), v);
        absorb(int32_t(j), cur);
        nodes_[j].position = mid;
        return 1;  // adjacency changed; the caller runs another round
      }
    }
    return 0;
  }

  // Step 7: each junction moves to the point closest (least squares) to the axes of its
  // branches, each axis a line fitted to the branch's nodes between 1 and 3 R from the junction
  // (R its largest edge radius). The move is capped at R. Returns the junctions moved.
  int64_t place_junctions() {
    int64_t moved = 0;
    std::vector<Vector3d> update(nodes_.size());
    std::vector<bool> has_update(nodes_.size(), false);
    for (size_t j = 0; j < nodes_.size(); ++j) {
      if (!alive(j) || adjacency_[j].size() < 3) continue;
      const double r = max_radius(int32_t(j));
      const Vector3d& c = nodes_[j].position;
      Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
      Vector3d b = Vector3d::Zero();
      int lines = 0;
      for (int32_t first : adjacency_[j]) {
        std::vector<Vector3d> pts;
        int32_t prev = int32_t(j), cur = first;
        for (;;) {
          const double d = (nodes_[size_t(cur)].position - c).norm();
          if (d > 3 * r) break;
          if (d >= r) pts.push_back(nodes_[size_t(cur)].position);
          if (adjacency_[size_t(cur)].size() != 2) break;
          const int32_t next = adjacency_[size_t(cur)][0] == prev ? adjacency_[size_t(cur)][1]
                                                                  : adjacency_[size_t(cur)][0];
          prev = cur, cur = next;
        }
        if (pts.size() < 2) continue;
        Vector3d mean = Vector3d::Zero();
        for (const auto& p : pts) mean += p;
        mean /= double(pts.size());
        Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
        for (const auto& p : pts) cov += (p - mean) * (p - mean).transpose();
        const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
        const Vector3d d = eig.eigenvectors().col(2);
        const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - d * d.transpose();
        A += P;
        b += P * mean;
        ++lines;
      }
      if (lines < 2) continue;
      const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(A);
      if (eig.eigenvalues()(0) < 0.05 * eig.eigenvalues()(2)) continue;  // axes nearly parallel
      Vector3d x = A.ldlt().solve(b);
      if ((x - c).norm() > r) x = c + r * (x - c).normalized();
      update[j] = x;
      has_update[j] = true;
      ++moved;
    }
    for (size_t j = 0; j < nodes_.size(); ++j)
      if (has_update[j]) nodes_[j].position = update[j];
    return moved;
  }

  Skeleton finish() const {
    Skeleton s;
    std::vector<int32_t> index(nodes_.size(), -1);
    for (size_t i = 0; i < nodes_.size(); ++i)
      if (alive(i)) {
        index[i] = int32_t(s.nodes.size());
        s.nodes.push_back(nodes_[i]);
      }
    std::vector<double> sum(s.nodes.size(), 0);
    std::vector<int> deg(s.nodes.size(), 0);
    for (size_t i = 0; i < nodes_.size(); ++i)
      for (int32_t j : adjacency_[i])
        if (int32_t(i) < j) {
          const double r = radius(int32_t(i), j);
          s.edges.push_back(Edge{index[i], index[size_t(j)], r});
          for (int32_t n : {index[i], index[size_t(j)]}) sum[size_t(n)] += r, ++deg[size_t(n)];
        }
    for (size_t n = 0; n < s.nodes.size(); ++n)
      s.nodes[n].radius = deg[n] ? sum[n] / deg[n] : sphere_radius_of(s.nodes[n]);
    return s;
  }

 private:
  static uint64_t key(int32_t a, int32_t b) {
    if (a > b) std::swap(a, b);
    return (uint64_t(uint32_t(a)) << 32) | uint32_t(b);
  }
  bool alive(size_t i) const { return !nodes_[i].parents.empty() || !adjacency_[i].empty(); }
  double length(std::pair<int32_t, int32_t> e) const {
    return (nodes_[size_t(e.first)].position - nodes_[size_t(e.second)].position).norm();
  }
  void add_edge(int32_t a, int32_t b) {
    if (adjacency_.size() < nodes_.size()) adjacency_.resize(nodes_.size());
    adjacency_[size_t(a)].push_back(b);
    adjacency_[size_t(b)].push_back(a);
  }
  double radius(int32_t a, int32_t b) const {
    const auto it = radii_.find(key(a, b));
    return it == radii_.end() ? 0.5 * (sphere_radius(a) + sphere_radius(b)) : it->second;
  }
  double max_radius(int32_t a) const {
    double r = 0;
    for (int32_t k : adjacency_[size_t(a)]) r = std::max(r, radius(a, k));
    return r;
  }
  double sphere_radius_of(const Node& n) const {
    if (n.parents.empty()) return 0;
    double s = 0;
    for (int32_t v : n.parents) {
      const auto& p = mesh_.point(TriMesh::VertexHandle(v));
      s += (Vector3d(p[0], p[1], p[2]) - n.position).norm();
    }
    return s / double(n.parents.size());
  }
  double sphere_radius(int32_t a) const { return sphere_radius_of(nodes_[size_t(a)]); }
  // Node v disappears into node into: parents move, v's other neighbours connect to into.
  void absorb(int32_t into, int32_t v) {
    auto& dst = nodes_[size_t(into)].parents;
    auto& src = nodes_[size_t(v)].parents;
    dst.insert(dst.end(), src.begin(), src.end());
    src.clear();
    for (int32_t k : adjacency_[size_t(v)]) {
      auto& list = adjacency_[size_t(k)];
      list.erase(std::remove(list.begin(), list.end(), v), list.end());
      if (k != into && std::find(adjacency_[size_t(into)].begin(), adjacency_[size_t(into)].end(),
                                 k) == adjacency_[size_t(into)].end()) {
        add_edge(into, k);
        radii_[key(into, k)] = radius(v, k);
      }
    }
    adjacency_[size_t(v)].clear();
  }

  const TriMesh& mesh_;
  std::vector<Node> nodes_;
  std::vector<std::pair<int32_t, int32_t>> raw_edges_;
  std::vector<std::vector<int32_t>> adjacency_;
  std::unordered_map<uint64_t, double> radii_;
};

void validate(const TriMesh& mesh, const Options& o) {
  if (mesh.n_faces() == 0) throw InvalidInput(kStage, "mesh has no faces");
  if (o.max_contraction_vertices < 100)
    throw InvalidInput(kStage, "max_contraction_vertices must be >= 100");
  if (o.max_iterations < 1 || o.max_iterations > 1000)
    throw InvalidInput(kStage, "max_iterations must be in [1, 1000]");
  if (!(o.prune_factor >= 0 && o.prune_factor <= 20))
    throw InvalidInput(kStage, "prune_factor must be in [0, 20], got " +
                                   std::to_string(o.prune_factor));
  if (!(o.junction_merge_factor >= 0 && o.junction_merge_factor <= 10))
    throw InvalidInput(kStage, "junction_merge_factor must be in [0, 10]");
  if (!(o.quality_speed_tradeoff > 0) || !(o.medially_centered_speed_tradeoff > 0))
    throw InvalidInput(kStage, "the contraction tradeoffs must be > 0");
}

}  // namespace

std::vector<int> Skeleton::degrees() const {
  std::vector<int> d(nodes.size(), 0);
  for (const Edge& e : edges) ++d[size_t(e.a)], ++d[size_t(e.b)];
  return d;
}

Result run(const TriMesh& mesh, const Options& options, const StageContext& context) {
  const auto start = Clock::now();
  validate(mesh, options);
  Result result;
  Stats& s = result.stats;
  s.vertices = int64_t(mesh.n_vertices());
  detail::RawSkeleton raw = detail::contract(mesh, options, context);
  s.contraction_vertices = raw.contraction_vertices;
  s.iterations = raw.iterations;
  s.seconds_coarsening = raw.seconds_coarsening;
  s.seconds_contraction = raw.seconds_contraction;
  s.raw_nodes = int64_t(raw.positions.size());
  s.raw_edges = int64_t(raw.edges.size());
  if (raw.positions.empty()) throw InternalError(kStage, "the contraction produced no skeleton");
  context.progress(0.85, "tree");

  const auto t = Clock::now();
  Graph graph(mesh, std::move(raw));
  s.cycles_broken = graph.make_tree();
  graph.update_radii();
  for (bool changed = true; changed;) {
    context.cancel.throw_if_cancelled(kStage);
    changed = false;
    while (const int64_t pruned = graph.prune_round(options.prune_factor)) {
      s.branches_pruned += pruned;
      graph.update_radii();
      changed = true;
    }
    while (graph.merge_round(options.junction_merge_factor)) {
      ++s.junctions_merged;
      graph.update_radii();
      changed = true;
    }
  }
  s.junctions_placed = graph.place_junctions();
  s.empty_radius_sets = graph.update_radii();
  result.skeleton = graph.finish();
  s.seconds_tree = since(t);

  const auto deg = result.skeleton.degrees();
  s.nodes = int64_t(result.skeleton.nodes.size());
  s.edges = int64_t(result.skeleton.edges.size());
  s.junctions = std::count_if(deg.begin(), deg.end(), [](int d) { return d >= 3; });
  s.endpoints = std::count(deg.begin(), deg.end(), 1);
  s.seconds = since(start);
  spdlog::debug("skeleton: {} nodes, {} junctions, {} endpoints; {} cycles broken, {} branches "
                "pruned, {} junctions merged; {:.2f} s",
                s.nodes, s.junctions, s.endpoints, s.cycles_broken, s.branches_pruned,
                s.junctions_merged, s.seconds);
  context.progress(1, "skeleton");
  return result;
}

nlohmann::json to_json(const Skeleton& skeleton) {
  const auto deg = skeleton.degrees();
  nlohmann::json nodes = nlohmann::json::array(), edges = nlohmann::json::array();
  for (size_t i = 0; i < skeleton.nodes.size(); ++i) {
    const Node& n = skeleton.nodes[i];
    nodes.push_back({{"id", i},
                     {"position", {n.position.x(), n.position.y(), n.position.z()}},
                     {"degree", deg[i]},
                     {"radius", n.radius},
                     {"parents", n.parents.size()}});
  }
  for (const Edge& e : skeleton.edges)
    edges.push_back({{"a", e.a},
                     {"b", e.b},
                     {"radius", e.radius},
                     {"length", (skeleton.nodes[size_t(e.a)].position -
                                 skeleton.nodes[size_t(e.b)].position)
                                    .norm()}});
  return {{"nodes", nodes}, {"edges", edges}};
}

nlohmann::json to_json(const Stats& s) {
  return {{"vertices", s.vertices},
          {"contraction_vertices", s.contraction_vertices},
          {"iterations", s.iterations},
          {"raw_nodes", s.raw_nodes},
          {"raw_edges", s.raw_edges},
          {"cycles_broken", s.cycles_broken},
          {"branches_pruned", s.branches_pruned},
          {"junctions_merged", s.junctions_merged},
          {"junctions_placed", s.junctions_placed},
          {"nodes", s.nodes},
          {"edges", s.edges},
          {"junctions", s.junctions},
          {"endpoints", s.endpoints},
          {"empty_radius_sets", s.empty_radius_sets},
          {"seconds_coarsening", s.seconds_coarsening},
          {"seconds_contraction", s.seconds_contraction},
          {"seconds_tree", s.seconds_tree}};
}

Skeleton from_json(const nlohmann::json& document) {
  Skeleton s;
  try {
    for (const auto& n : document.at("nodes")) {
      const auto& p = n.at("position");
      Node node;
      node.position = {p.at(0).get<double>(), p.at(1).get<double>(), p.at(2).get<double>()};
      node.radius = n.at("radius").get<double>();
      s.nodes.push_back(std::move(node));
    }
    for (const auto& e : document.at("edges")) {
      Edge edge{e.at("a").get<int32_t>(), e.at("b").get<int32_t>(), e.at("radius").get<double>()};
      if (edge.a < 0 || edge.b < 0 || size_t(edge.a) >= s.nodes.size() ||
          size_t(edge.b) >= s.nodes.size())
        throw InvalidInput(kStage, "skeleton edge refers to a missing node");
      s.edges.push_back(edge);
    }
  } catch (const nlohmann::json::exception& e) {
    throw InvalidInput(kStage, std::string("malformed skeleton document: ") + e.what());
  }
  return s;
}

std::string to_vtk(const Skeleton& skeleton) {
  std::ostringstream out;
  out.precision(17);
  out << "# vtk DataFile Version 3.0\nangiomesh skeleton\nASCII\nDATASET POLYDATA\n";
  out << "POINTS " << skeleton.nodes.size() << " double\n";
  for (const Node& n : skeleton.nodes)
    out << n.position.x() << ' ' << n.position.y() << ' ' << n.position.z() << '\n';
  out << "LINES " << skeleton.edges.size() << ' ' << 3 * skeleton.edges.size() << '\n';
  for (const Edge& e : skeleton.edges) out << "2 " << e.a << ' ' << e.b << '\n';
  out << "POINT_DATA " << skeleton.nodes.size() << "\nSCALARS radius double 1\nLOOKUP_TABLE default\n";
  for (const Node& n : skeleton.nodes) out << n.radius << '\n';
  out << "CELL_DATA " << skeleton.edges.size() << "\nSCALARS radius double 1\nLOOKUP_TABLE default\n";
  for (const Edge& e : skeleton.edges) out << e.radius << '\n';
  return out.str();
}

}  // namespace angiomesh::skeleton
