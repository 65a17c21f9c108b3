// The mesh report on a raw polygon soup: topology from sorted edge records and per-vertex fans,
// quality per face, and the CGAL parts (self-intersections, distances) from report_cgal.cpp, the
// independent parts run side by side.
#include "angiomesh/mesh/report.h"

#include "angiomesh/mesh/io_internal.h"
#include "angiomesh/mesh/report_internal.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_invoke.h>
#include <tbb/parallel_sort.h>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <numeric>
#include <sstream>
#include <tuple>
#include <unordered_map>

namespace angiomesh::mesh {
namespace {

class UnionFind {
 public:
  explicit UnionFind(size_t n) : parent_(n) { std::iota(parent_.begin(), parent_.end(), 0); }
  int32_t find(int32_t x) {
    while (parent_[x] != x) {
      parent_[x] = parent_[parent_[x]];
      x = parent_[x];
    }
    return x;
  }
  void unite(int32_t a, int32_t b) {
    a = find(a);
    b = find(b);
    if (a != b) parent_[std::max(a, b)] = std::min(a, b);
  }

 private:
  std::vector<int32_t> parent_;
};

uint64_t edge_key(int32_t a, int32_t b) {
  const auto lo = static_cast<uint32_t>(std::min(a, b)), hi = static_cast<uint32_t>(std::max(a, b));
  return (uint64_t{lo} << 32) | hi;
}

// Edges, fans, loops, components: everything that depends only on the indices.
class Topology {
 public:
  explicit Topology(const PolygonSoup& soup) : soup_(soup) {}

  void run(Report& r) {
    build_edges(r);
    classify_vertices(r);
    r.oriented = r.inconsistently_oriented_edges == 0;
    r.closed = r.boundary_edges == 0 && r.faces > 0;
    r.manifold = r.non_manifold_edges == 0 && r.non_manifold_vertices == 0;
    count_components(r);
  }

 private:
  struct EdgeUse {
    uint64_t key;
    int32_t face;
    bool forward;  // used from the lower to the higher index
  };

  void build_edges(Report& r) {
    std::vector<EdgeUse> uses;
    size_t corners = 0;
    for (const auto& f : soup_.faces) corners += f.size();
    uses.reserve(corners);
    for (size_t fi = 0; fi < soup_.faces.size(); ++fi) {
      const auto& f = soup_.faces[fi];
      for (size_t k = 0; k < f.size(); ++k) {
        const int32_t a = f[k], b = f[(k + 1) % f.size()];
        if (a != b) uses.push_back({edge_key(a, b), static_cast<int32_t>(fi), a < b});
      }
    }
    // A total order (a face may use an edge twice), so the parallel sort is deterministic.
    tbb::parallel_sort(uses.begin(), uses.end(), [](const EdgeUse& x, const EdgeUse& y) {
      return std::tie(x.key, x.face, x.forward) < std::tie(y.key, y.face, y.forward);
    });
    for (size_t i = 0; i < uses.size();) {
      size_t j = i;
      while (j < uses.size() && uses[j].key == uses[i].key) ++j;
      const auto n = static_cast<int32_t>(j - i);
      keys_.push_back(uses[i].key);
      face_count_.push_back(n);
      if (n == 1) ++r.boundary_edges;
      if (n == 2 && uses[i].forward == uses[i + 1].forward) ++r.inconsistently_oriented_edges;
      if (n > 2) ++r.non_manifold_edges;
      i = j;
    }
    r.edges = static_cast<int64_t>(keys_.size());
  }

  int64_t edge_index(int32_t a, int32_t b) const {
    const auto it = std::lower_bound(keys_.begin(), keys_.end(), edge_key(a, b));
    return it - keys_.begin();
  }

  // Per vertex: valence, fans (faces around it connected through edges at the vertex), and the
  // pairing of boundary edges within each fan, which links boundary edges into loops.
  void classify_vertices(Report& r) {
    const size_t nv = soup_.points.size();
    std::vector<int32_t> start(nv + 1, 0);
    for (const auto& f : soup_.faces) {
      for (const int32_t v : f) ++start[v + 1];
    }
    std::partial_sum(start.begin(), start.end(), start.begin());
    std::vector<std::pair<int32_t, int32_t>> corner(start.back());  // (face, index in face)
    {
      std::vector<int32_t> fill(start.begin(), start.end() - 1);
      for (size_t fi = 0; fi < soup_.faces.size(); ++fi) {
        const auto& f = soup_.faces[fi];
        for (size_t k = 0; k < f.size(); ++k) {
          corner[fill[f[k]]++] = {static_cast<int32_t>(fi), static_cast<int32_t>(k)};
        }
      }
    }
    std::vector<int32_t> valence(nv, 0);
    for (const uint64_t key : keys_) {
      ++valence[key >> 32];
      ++valence[key & 0xffffffffu];
    }
    UnionFind loops(keys_.size());
    std::vector<std::pair<int32_t, int32_t>> neighbours;  // (neighbour vertex, local corner)
    std::vector<int32_t> local_parent, fan_boundary;
    for (size_t v = 0; v < nv; ++v) {
      const int32_t begin = start[v], end = start[v + 1];
      if (begin == end) {
        ++r.unreferenced_vertices;
        continue;
      }
      ++r.valence[valence[v]];
      neighbours.clear();
      for (int32_t c = begin; c < end; ++c) {
        const auto& f = soup_.faces[corner[c].first];
        const size_t k = static_cast<size_t>(corner[c].second), n = f.size();
        for (const int32_t w : {f[(k + 1) % n], f[(k + n - 1) % n]}) {
          if (w != static_cast<int32_t>(v)) neighbours.emplace_back(w, c - begin);
        }
      }
      std::sort(neighbours.begin(), neighbours.end());
      local_parent.resize(static_cast<size_t>(end - begin));
      std::iota(local_parent.begin(), local_parent.end(), 0);
      auto find = [&](int32_t x) {
        while (local_parent[x] != x) x = local_parent[x] = local_parent[local_parent[x]];
        return x;
      };
      for (size_t i = 1; i < neighbours.size(); ++i) {
        if (neighbours[i].first == neighbours[i - 1].first) {
          const int32_t a = find(neighbours[i].second), b = find(neighbours[i - 1].second);
          if (a != b) local_parent[std::max(a, b)] = std::min(a, b);
        }
      }
      int fans = 0;
      for (int32_t i = 0; i < end - begin; ++i) fans += find(i) == i ? 1 : 0;
      if (fans > 1) ++r.non_manifold_vertices;
      // Boundary edges of one fan are consecutive on a boundary loop through v.
      fan_boundary.assign(static_cast<size_t>(end - begin), -1);
      for (size_t i = 0; i < neighbours.size(); ++i) {
        const int32_t w = neighbours[i].first;
        const bool repeated = (i > 0 && neighbours[i - 1].first == w) ||
                              (i + 1 < neighbours.size() && neighbours[i + 1].first == w);
        if (repeated) continue;  // the edge has more than one use at this vertex
        const int64_t e = edge_index(static_cast<int32_t>(v), w);
        if (face_count_[e] != 1) continue;
        int32_t& first = fan_boundary[find(neighbours[i].second)];
        if (first < 0)
          first = static_cast<int32_t>(e);
        else
          loops.unite(first, static_cast<int32_t>(e));
      }
    }
    loop_root_.assign(keys_.size(), -1);
    for (size_t e = 0; e < keys_.size(); ++e) {
      if (face_count_[e] != 1) continue;
      loop_root_[e] = loops.find(static_cast<int32_t>(e));
      if (loop_root_[e] == static_cast<int32_t>(e)) ++r.boundary_loops;
    }
  }

  void count_components(Report& r) {
    const size_t nv = soup_.points.size();
    UnionFind uf(nv);
    std::vector<char> used(nv, 0);
    for (const auto& f : soup_.faces) {
      for (const int32_t v : f) {
        uf.unite(f[0], v);
        used[v] = 1;
      }
    }
    // Per component: V, E, F, boundary loops.
    std::vector<int64_t> id(nv, -1);
    std::vector<std::array<int64_t, 4>> c;
    for (size_t v = 0; v < nv; ++v) {
      if (!used[v]) continue;
      const int32_t root = uf.find(static_cast<int32_t>(v));
      if (id[root] < 0) {
        id[root] = static_cast<int64_t>(c.size());
        c.push_back({0, 0, 0, 0});
      }
      ++c[id[root]][0];
    }
    for (size_t e = 0; e < keys_.size(); ++e) {
      const auto comp = id[uf.find(static_cast<int32_t>(keys_[e] >> 32))];
      ++c[comp][1];
      if (loop_root_[e] == static_cast<int32_t>(e)) ++c[comp][3];
    }
    for (const auto& f : soup_.faces) ++c[id[uf.find(f[0])]][2];
    r.components = static_cast<int64_t>(c.size());
    r.euler_characteristic = static_cast<int64_t>(nv) - r.unreferenced_vertices - r.edges + r.faces;
    if (r.manifold && r.oriented) {
      int64_t genus = 0;
      for (const auto& [v, e, f, b] : c) genus += (2 - (v - e + f) - b) / 2;
      r.genus = genus;
    }
  }

  const PolygonSoup& soup_;
  std::vector<uint64_t> keys_;       // sorted distinct edges
  std::vector<int32_t> face_count_;  // faces per edge
  std::vector<int32_t> loop_root_;   // boundary edges: representative of their loop
};

constexpr double kDegenerateArea = 1e-12;  // a face below it is degenerate

// Half the sum of p × q over the face's edges (its area vector); the longest squared edge too.
template <class Face>
Eigen::Vector3d vector_area(const std::vector<Eigen::Vector3d>& points, const Face& f,
                            double* longest) {
  Eigen::Vector3d area_vector = Eigen::Vector3d::Zero();
  const size_t n = f.size();
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector3d& p = points[size_t(f[k])];
    const Eigen::Vector3d& q = points[size_t(f[(k + 1) % n])];
    area_vector += p.cross(q);
    if (longest) *longest = std::max(*longest, (q - p).squaredNorm());
  }
  return 0.5 * area_vector;
}

// Per-face measures; degenerate faces marked for the self-intersection test.
void measure_faces(const PolygonSoup& soup, Report& r, std::vector<char>& degenerate) {
  degenerate.assign(soup.faces.size(), 0);
  double aspect_sum = 0, angle_sum = 0, jacobian_sum = 0;
  int64_t aspect_n = 0, angle_n = 0, jacobian_n = 0;
  for (size_t fi = 0; fi < soup.faces.size(); ++fi) {
    const auto& f = soup.faces[fi];
    const size_t n = f.size();
    ++r.faces_by_size[static_cast<int>(n)];
    double longest = 0;
    const Eigen::Vector3d area_vector = vector_area(soup.points, f, &longest);
    const double area = area_vector.norm();
    if (detail::has_repeated_vertex(f) || area < kDegenerateArea) {
      degenerate[fi] = 1;
      ++r.degenerate_faces;
    } else {
      const double regular = static_cast<double>(n) / (4 * std::tan(std::numbers::pi / n));
      const double aspect = longest * regular / area;
      aspect_sum += aspect;
      r.aspect_ratio_max = std::max(r.aspect_ratio_max, aspect);
      ++aspect_n;
    }
    if (n != 4) continue;
    const Eigen::Vector3d normal =
        area > 0 ? Eigen::Vector3d(area_vector / area) : Eigen::Vector3d::Zero();
    double quad_min = 1;
    for (size_t k = 0; k < 4; ++k) {
      const Eigen::Vector3d& p = soup.points[f[k]];
      const Eigen::Vector3d e1 = soup.points[f[(k + 1) % 4]] - p;
      const Eigen::Vector3d e2 = soup.points[f[(k + 3) % 4]] - p;
      const double l = e1.norm() * e2.norm();
      double jacobian = 0;
      if (l > 0) {
        const Eigen::Vector3d c = e1.cross(e2);
        const double angle = std::atan2(c.norm(), e1.dot(e2)) * 180 / std::numbers::pi;
        const double deviation = std::abs(angle - 90);
        angle_sum += deviation;
        ++angle_n;
        r.angle_deviation_max = std::max(r.angle_deviation_max, deviation);
        jacobian = c.dot(normal) / l;
      }
      jacobian_sum += jacobian;
      ++jacobian_n;
      quad_min = std::min(quad_min, jacobian);
    }
    r.scaled_jacobian_min = std::min(r.scaled_jacobian_min, quad_min);
    if (quad_min <= 0) ++r.inverted_faces;
  }
  r.aspect_ratio_mean = aspect_n > 0 ? aspect_sum / static_cast<double>(aspect_n) : 0;
  r.angle_deviation_mean = angle_n > 0 ? angle_sum / static_cast<double>(angle_n) : 0;
  r.scaled_jacobian_mean = jacobian_n > 0 ? jacobian_sum / static_cast<double>(jacobian_n) : 1;
  const auto quads = r.faces_by_size.count(4) ? r.faces_by_size.at(4) : 0;
  r.quad_ratio = r.faces > 0 ? static_cast<double>(quads) / static_cast<double>(r.faces) : 0;
}

std::string fixed(double v, int digits = 3) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(digits);
  s << v;
  return s.str();
}

}  // namespace

std::vector<std::pair<int32_t, int32_t>> self_intersecting_pairs(const PolygonSoup& soup) {
  Report unused;
  std::vector<char> degenerate;
  measure_faces(soup, unused, degenerate);
  return detail::self_intersecting_pairs(soup, degenerate);
}

std::vector<std::pair<int32_t, int32_t>> self_intersecting_pairs(const PolygonSoup& soup,
                                                                 const std::vector<char>& focus) {
  if (focus.size() != soup.faces.size())
    throw InvalidInput("mesh", "self_intersecting_pairs: focus has " +
                                   std::to_string(focus.size()) + " entries for " +
                                   std::to_string(soup.faces.size()) + " faces");
  // Only the faces whose boxes meet a focus face's box can be in such a pair: the focus boxes go
  // into a hash grid with cells as large as the largest of them, so a focus box lies within half
  // a cell of its centre, and each face looks up the cells its box reaches, widened by half a cell.
  const size_t n = soup.faces.size();
  std::vector<Eigen::AlignedBox3d> box(n);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const auto& range) {
    for (size_t f = range.begin(); f != range.end(); ++f)
      for (const int32_t v : soup.faces[f]) box[f].extend(soup.points[size_t(v)]);
  });
  double cell = 0;
  for (size_t f = 0; f < n; ++f)
    if (focus[f] && !box[f].isEmpty()) cell = std::max(cell, box[f].sizes().maxCoeff());
  if (!(cell > 0)) cell = 1;  // focus faces of zero size (degenerate): any cell will do
  const auto cell_of = [&](const Eigen::Vector3d& p) -> Eigen::Array3i {
    return (p.array() / cell).floor().cast<int>();
  };
  const auto key = [](const Eigen::Array3i& c) {
    return (int64_t(c.x()) * 73856093) ^ (int64_t(c.y()) * 19349663) ^ (int64_t(c.z()) * 83492791);
  };
  std::unordered_map<int64_t, std::vector<int32_t>> grid;
  bool any = false;
  for (size_t f = 0; f < n; ++f)
    if (focus[f] && !box[f].isEmpty()) {
      grid[key(cell_of(box[f].center()))].push_back(int32_t(f));
      any = true;
    }
  if (!any) return {};
  std::vector<char> near(n, 0);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const auto& range) {
    for (size_t f = range.begin(); f != range.end(); ++f) {
      if (focus[f] || box[f].isEmpty()) {
        near[f] = focus[f];
        continue;
      }
      const Eigen::Vector3d half = Eigen::Vector3d::Constant(0.5 * cell);
      const Eigen::Array3i lo = cell_of(box[f].min() - half), hi = cell_of(box[f].max() + half);
      for (int x = lo.x(); x <= hi.x() && !near[f]; ++x)
        for (int y = lo.y(); y <= hi.y() && !near[f]; ++y)
          for (int z = lo.z(); z <= hi.z() && !near[f]; ++z) {
            const auto it = grid.find(key({x, y, z}));
            if (it == grid.end()) continue;
            for (const int32_t g : it->second)
              if (box[size_t(g)].intersects(box[f])) {
                near[f] = 1;
                break;
              }
          }
    }
  });
  PolygonSoup part;
  part.points = soup.points;
  std::vector<int32_t> whole;  // part's face → soup's
  std::vector<char> part_focus;
  for (size_t f = 0; f < n; ++f)
    if (near[f]) {
      part.faces.push_back(soup.faces[f]);
      whole.push_back(int32_t(f));
      part_focus.push_back(focus[f]);
    }
  Report unused;
  std::vector<char> degenerate;
  measure_faces(part, unused, degenerate);
  auto pairs = detail::self_intersecting_pairs(part, degenerate, &part_focus);
  for (auto& [a, b] : pairs) a = whole[size_t(a)], b = whole[size_t(b)];  // whole is ascending
  return pairs;
}

bool crosses_any(const std::vector<Eigen::Vector3d>& points,
                 const std::vector<std::array<int32_t, 3>>& triangles, size_t own) {
  // Degenerate as measure_faces marks them for the report's count (the same arithmetic).
  thread_local std::vector<char> degenerate;
  degenerate.resize(triangles.size());
  for (size_t i = 0; i < triangles.size(); ++i) {
    const auto& t = triangles[i];
    degenerate[i] = t[0] == t[1] || t[1] == t[2] || t[0] == t[2] ||
                    vector_area(points, t, nullptr).norm() < kDegenerateArea;
  }
  return detail::crosses_any(points, triangles, degenerate, own);
}

Report report(const PolygonSoup& soup, const PolygonSoup* reference, const ReportOptions& options) {
  detail::validate(soup, "mesh report input");
  if (reference != nullptr) detail::validate(*reference, "mesh report reference");
  Report r;
  r.vertices = static_cast<int64_t>(soup.points.size());
  r.faces = static_cast<int64_t>(soup.faces.size());
  // Three independent parts run side by side (each fills its own fields of r): the face measures
  // then the self-intersections (which skip the degenerate faces), the topology, the distances.
  using Clock = std::chrono::steady_clock;
  using ms = std::chrono::duration<double, std::milli>;
  double quality_ms = 0, intersections_ms = 0, topology_ms = 0, distance_ms = 0;
  tbb::parallel_invoke(
      [&] {
        const auto t0 = Clock::now();
        std::vector<char> degenerate;
        measure_faces(soup, r, degenerate);
        const auto t1 = Clock::now();
        if (options.self_intersections) {
          r.self_intersections = detail::count_self_intersections(soup, degenerate);
          r.self_intersections_checked = true;
        }
        quality_ms = ms(t1 - t0).count();
        intersections_ms = ms(Clock::now() - t1).count();
      },
      [&] {
        const auto t0 = Clock::now();
        Topology topology(soup);
        topology.run(r);
        topology_ms = ms(Clock::now() - t0).count();
      },
      [&] {
        if (reference == nullptr) return;
        const auto t0 = Clock::now();
        r.distance = distance(soup, *reference);
        distance_ms = ms(Clock::now() - t0).count();
      });
  spdlog::debug(
      "mesh report: {} faces, quality {:.0f} ms, topology {:.0f} ms, self-intersections {:.0f} ms, "
      "distance {:.0f} ms (side by side)",
      r.faces, quality_ms, topology_ms, intersections_ms, distance_ms);
  return r;
}

nlohmann::json to_json(const Report& r) {
  nlohmann::json j;
  j["vertices"] = r.vertices;
  j["edges"] = r.edges;
  j["faces"] = r.faces;
  nlohmann::json sizes = nlohmann::json::object();
  for (const auto& [size, n] : r.faces_by_size) sizes[std::to_string(size)] = n;
  j["faces_by_size"] = sizes;
  j["quad_ratio"] = r.quad_ratio;
  nlohmann::json valence = nlohmann::json::object();
  for (const auto& [k, n] : r.valence) valence[std::to_string(k)] = n;
  j["valence"] = valence;
  j["boundary_edges"] = r.boundary_edges;
  j["boundary_loops"] = r.boundary_loops;
  j["components"] = r.components;
  j["euler_characteristic"] = r.euler_characteristic;
  j["genus"] = r.genus ? nlohmann::json(*r.genus) : nlohmann::json(nullptr);
  j["unreferenced_vertices"] = r.unreferenced_vertices;
  j["non_manifold_edges"] = r.non_manifold_edges;
  j["non_manifold_vertices"] = r.non_manifold_vertices;
  j["inconsistently_oriented_edges"] = r.inconsistently_oriented_edges;
  j["oriented"] = r.oriented;
  j["closed"] = r.closed;
  j["manifold"] = r.manifold;
  j["degenerate_faces"] = r.degenerate_faces;
  j["self_intersections"] =
      r.self_intersections_checked ? nlohmann::json(r.self_intersections) : nlohmann::json(nullptr);
  j["angle_deviation_mean_deg"] = r.angle_deviation_mean;
  j["angle_deviation_max_deg"] = r.angle_deviation_max;
  j["aspect_ratio_mean"] = r.aspect_ratio_mean;
  j["aspect_ratio_max"] = r.aspect_ratio_max;
  j["scaled_jacobian_min"] = r.scaled_jacobian_min;
  j["scaled_jacobian_mean"] = r.scaled_jacobian_mean;
  j["inverted_faces"] = r.inverted_faces;
  if (r.distance) {
    const DistanceReport& d = *r.distance;
    j["distance"] = {{"hausdorff_to_ref_mm", d.hausdorff_to_ref},
                     {"hausdorff_from_ref_mm", d.hausdorff_from_ref},
                     {"hausdorff_mm", d.hausdorff},
                     {"mean_to_ref_mm", d.mean_to_ref},
                     {"mean_from_ref_mm", d.mean_from_ref},
                     {"farthest_to_ref_mm", {d.farthest_to_ref.x(), d.farthest_to_ref.y(),
                                             d.farthest_to_ref.z()}},
                     {"farthest_from_ref_mm", {d.farthest_from_ref.x(), d.farthest_from_ref.y(),
                                               d.farthest_from_ref.z()}}};
  }
  return j;
}

std::string to_text(const Report& r) {
  std::ostringstream s;
  const auto yes = [](bool b) { return b ? "yes" : "no"; };
  s << "vertices " << r.vertices << ", edges " << r.edges << ", faces " << r.faces << "\n";
  s << "faces by size:";
  for (const auto& [size, n] : r.faces_by_size) s << " " << size << "-gons " << n;
  s << "\nquad ratio " << fixed(r.quad_ratio) << "\nvalence:";
  for (const auto& [k, n] : r.valence) s << " " << k << ":" << n;
  s << "\ncomponents " << r.components << ", boundary loops " << r.boundary_loops << " ("
    << r.boundary_edges << " boundary edges), Euler characteristic " << r.euler_characteristic
    << ", genus "
    << (r.genus ? std::to_string(*r.genus) : std::string("n/a (not an oriented manifold)")) << "\n";
  if (r.unreferenced_vertices > 0) s << "unreferenced vertices " << r.unreferenced_vertices << "\n";
  s << "manifold " << yes(r.manifold) << " (non-manifold edges " << r.non_manifold_edges
    << ", vertices " << r.non_manifold_vertices << "), oriented " << yes(r.oriented)
    << " (inconsistent edges " << r.inconsistently_oriented_edges << "), closed " << yes(r.closed)
    << "\n";
  s << "degenerate faces " << r.degenerate_faces << ", self-intersections "
    << (r.self_intersections_checked ? std::to_string(r.self_intersections)
                                     : std::string("not checked"))
    << "\n";
  s << "aspect ratio mean " << fixed(r.aspect_ratio_mean) << ", max " << fixed(r.aspect_ratio_max)
    << "\n";
  if (r.faces_by_size.count(4) > 0) {
    s << "quad angle deviation from 90 deg: mean " << fixed(r.angle_deviation_mean, 2) << ", max "
      << fixed(r.angle_deviation_max, 2) << "\n";
    s << "quad scaled Jacobian: min " << fixed(r.scaled_jacobian_min) << ", mean "
      << fixed(r.scaled_jacobian_mean) << ", inverted quads " << r.inverted_faces << "\n";
  } else {
    s << "quad measures: n/a (no quads)\n";
  }
  if (r.distance) {
    const DistanceReport& d = *r.distance;
    s << "distance to reference (mm): Hausdorff " << fixed(d.hausdorff, 4) << " (to ref "
      << fixed(d.hausdorff_to_ref, 4) << ", from ref " << fixed(d.hausdorff_from_ref, 4)
      << "), mean to ref " << fixed(d.mean_to_ref, 4) << ", mean from ref "
      << fixed(d.mean_from_ref, 4) << "\n";
    const auto point = [](const Eigen::Vector3d& p) {
      return "(" + fixed(p.x(), 2) + ", " + fixed(p.y(), 2) + ", " + fixed(p.z(), 2) + ")";
    };
    s << "farthest (mm): of this mesh from the reference at " << point(d.farthest_to_ref)
      << ", of the reference from this mesh at " << point(d.farthest_from_ref) << "\n";
  }
  return s.str();
}

}  // namespace angiomesh::mesh
