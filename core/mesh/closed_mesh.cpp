// Compact closed halfedge mesh (core/mesh/closed_mesh.h).
#include "angiomesh/mesh/closed_mesh.h"

#include "angiomesh/util/huge_pages.h"

#include <tbb/parallel_sort.h>

#include <algorithm>
#include <functional>
#include <limits>
#include <utility>

namespace angiomesh::mesh {

ClosedMesh build_closed_mesh(const PolygonSoup& soup, ClosedMeshDefects& defects) {
  ClosedMesh m;
  const size_t nv = soup.points.size(), nh = 3 * soup.faces.size();
  reserve_in_huge_pages(m.points, nv);
  m.points.assign(soup.points.begin(), soup.points.end());
  reserve_in_huge_pages(m.corner, nh);
  m.corner.resize(nh);
  for (size_t f = 0; f < soup.faces.size(); ++f)
    for (size_t c = 0; c < 3; ++c) m.corner[3 * f + c] = soup.faces[f][c];
  std::vector<int32_t> offset(nv + 1, 0), out;
  reserve_in_huge_pages(out, nh);
  out.resize(nh);
  for (int32_t v : m.corner) ++offset[size_t(v) + 1];
  for (size_t v = 0; v < nv; ++v) offset[v + 1] += offset[v];
  {
    std::vector<int32_t> fill(offset.begin(), offset.end() - 1);
    for (size_t h = 0; h < nh; ++h) out[size_t(fill[size_t(m.corner[h])]++)] = int32_t(h);
  }
  reserve_in_huge_pages(m.opposite, nh);
  m.opposite.assign(nh, -1);
  for (size_t h = 0; h < nh; ++h) {
    const int32_t a = m.corner[h], b = m.target(int32_t(h));
    int found = 0, same = 0;
    for (int32_t k = offset[size_t(b)]; k < offset[size_t(b) + 1]; ++k)
      if (m.target(out[size_t(k)]) == a) {
        m.opposite[h] = out[size_t(k)];
        ++found;
      }
    for (int32_t k = offset[size_t(a)]; k < offset[size_t(a) + 1]; ++k)
      same += m.target(out[size_t(k)]) == b;
    if (found != 1 || same != 1) {
      m.opposite[h] = -1;
      ++defects.boundary_or_non_manifold_edges;
    }
  }
  for (size_t f = 0; f < soup.faces.size(); ++f) {
    const auto& p = soup.points;
    const int32_t* v = &m.corner[3 * f];
    if (v[0] == v[1] || v[1] == v[2] || v[2] == v[0] ||
        0.5 * (p[size_t(v[1])] - p[size_t(v[0])]).cross(p[size_t(v[2])] - p[size_t(v[0])]).norm() <
            1e-12)
      ++defects.degenerate_faces;
  }
  if (defects.boundary_or_non_manifold_edges > 0) return m;
  // One fan per vertex: rotating around it visits all its outgoing halfedges.
  m.outgoing.assign(nv, -1);
  int64_t used = 0;
  for (size_t v = 0; v < nv; ++v) {
    const int32_t degree = offset[v + 1] - offset[v];
    if (degree == 0) continue;
    ++used;
    m.outgoing[v] = out[size_t(offset[v])];
    int32_t steps = 0, h = m.outgoing[v];
    do {
      h = m.rotate(h);
      ++steps;
    } while (h != m.outgoing[v] && steps <= degree);
    if (steps != degree) ++defects.non_manifold_vertices;
  }
  // Components over faces.
  std::vector<char> seen(soup.faces.size(), 0);
  std::vector<int32_t> stack;
  for (size_t f0 = 0; f0 < soup.faces.size(); ++f0) {
    if (seen[f0]) continue;
    ++defects.components;
    seen[f0] = 1;
    stack.push_back(int32_t(f0));
    while (!stack.empty()) {
      const int32_t f = stack.back();
      stack.pop_back();
      for (int c = 0; c < 3; ++c) {
        const int32_t g = m.opposite[size_t(3 * f + c)] / 3;
        if (!seen[size_t(g)]) {
          seen[size_t(g)] = 1;
          stack.push_back(g);
        }
      }
    }
  }
  defects.euler_characteristic = used - int64_t(nh / 2) + int64_t(soup.faces.size());
  m.face_alive.assign(soup.faces.size(), 1);
  m.live_vertices = used;
  m.live_faces = int64_t(soup.faces.size());
  return m;
}
namespace {

// Collapses the edge of halfedge h (from a to b) to its midpoint if the link condition holds
// and the merged star keeps every edge within `high2` (squared) and no face flips, turns by more
// than ≈ 78° or degenerates. b survives at the midpoint; a and the edge's two faces go. ring_a
// and ring_b are scratch. Returns whether it collapsed.
bool collapse_if_valid(ClosedMesh& m, int32_t h, double high2, std::vector<int32_t>& ring_a,
                       std::vector<int32_t>& ring_b) {
  constexpr double kMinCosTurn = 0.2;  // ≈ 78°: a face may turn, not fold over
  const int32_t a = m.corner[size_t(h)], b = m.target(h);
  const Eigen::Vector3d pa = m.points[size_t(a)], pb = m.points[size_t(b)];
  const int32_t g = m.opposite[size_t(h)];
  const int32_t c = m.corner[size_t(ClosedMesh::prev(h))],
                d = m.corner[size_t(ClosedMesh::prev(g))];
  // One-rings (outgoing halfedges of a and b).
  ring_a.clear();
  ring_b.clear();
  for (int32_t k = h;;) {
    ring_a.push_back(k);
    k = m.rotate(k);
    if (k == h) break;
  }
  for (int32_t k = g;;) {
    ring_b.push_back(k);
    k = m.rotate(k);
    if (k == g) break;
  }
  int shared = 0;
  for (int32_t x : ring_a)
    for (int32_t y : ring_b) shared += m.target(x) == m.target(y);
  if (shared != 2) return false;  // link condition (c and d only)
  const Eigen::Vector3d mid = 0.5 * (pa + pb);
  // Faces of the star that survive: those around a and b except the two on the edge.
  auto check = [&](const std::vector<int32_t>& ring) {
    for (int32_t k : ring) {
      const int32_t f = k / 3;
      if (f == h / 3 || f == g / 3) continue;
      const int32_t u = m.target(k), w = m.corner[size_t(ClosedMesh::prev(k))];
      const Eigen::Vector3d& pu = m.points[size_t(u)];
      const Eigen::Vector3d& pw = m.points[size_t(w)];
      if ((pu - mid).squaredNorm() > high2) return false;
      const Eigen::Vector3d& po = m.points[size_t(m.corner[size_t(k)])];
      const Eigen::Vector3d before = (pu - po).cross(pw - po);
      const Eigen::Vector3d after = (pu - mid).cross(pw - mid);
      const double la = after.norm(), lb = before.norm();
      if (!(la > 1e-6 * (pu - mid).squaredNorm() + 2e-12)) return false;
      if (lb > 0 && before.dot(after) < kMinCosTurn * la * lb) return false;
    }
    return true;
  };
  if (!check(ring_a) || !check(ring_b)) return false;
  // Collapse a → b: b moves to the midpoint, a and faces h/3, g/3 go.
  const int32_t hn = ClosedMesh::next(h), hp = ClosedMesh::prev(h);
  const int32_t gn = ClosedMesh::next(g), gp = ClosedMesh::prev(g);
  const int32_t o1 = m.opposite[size_t(hn)], o2 = m.opposite[size_t(hp)];
  const int32_t o3 = m.opposite[size_t(gn)], o4 = m.opposite[size_t(gp)];
  for (int32_t k : ring_a) m.corner[size_t(k)] = b;
  m.opposite[size_t(o1)] = o2;
  m.opposite[size_t(o2)] = o1;
  m.opposite[size_t(o3)] = o4;
  m.opposite[size_t(o4)] = o3;
  m.face_alive[size_t(h / 3)] = m.face_alive[size_t(g / 3)] = 0;
  m.outgoing[size_t(a)] = -1;
  m.outgoing[size_t(b)] = o2;
  m.outgoing[size_t(c)] = o1;
  m.outgoing[size_t(d)] = o3;
  m.points[size_t(b)] = mid;
  --m.live_vertices;
  m.live_faces -= 2;
  return true;
}

double squared_length(const ClosedMesh& m, int32_t h) {
  return (m.points[size_t(m.corner[size_t(h)])] - m.points[size_t(m.target(h))]).squaredNorm();
}

}  // namespace

int64_t collapse_short_edges(ClosedMesh& m, double low, double high, int passes,
                             int64_t min_vertices) {
  const double low2 = low * low, high2 = high * high;
  int64_t total = 0;
  std::vector<std::pair<double, int32_t>> candidates;
  reserve_in_huge_pages(candidates, m.corner.size() / 2);  // at most one per edge
  std::vector<int32_t> ring_a, ring_b;
  for (int pass = 0; pass < passes; ++pass) {
    candidates.clear();
    for (size_t h = 0; h < m.corner.size(); ++h) {
      if (!m.face_alive[h / 3] || int32_t(h) > m.opposite[h]) continue;
      const double l2 = squared_length(m, int32_t(h));
      if (l2 < low2) candidates.emplace_back(l2, int32_t(h));
    }
    // Keys are distinct (halfedge ties), so the parallel sort gives the one sorted order.
    tbb::parallel_sort(candidates.begin(), candidates.end());
    int64_t collapsed = 0;
    // Length order visits the mesh in random order, so most of the time goes to cache misses;
    // the data of a candidate a few ahead is prefetched (a hint: it changes no result). Its face
    // and corners first, its points (which need the corners) closer to their use.
    constexpr size_t kAhead = 16;
    for (size_t i = 0; i < candidates.size(); ++i) {
      if (i + 2 * kAhead < candidates.size()) {
        const int32_t f = candidates[i + 2 * kAhead].second;
        __builtin_prefetch(&m.face_alive[size_t(f / 3)]);
        __builtin_prefetch(&m.corner[size_t(f)]);
        __builtin_prefetch(&m.opposite[size_t(f)]);
      }
      if (i + kAhead < candidates.size()) {
        const int32_t f = candidates[i + kAhead].second;
        __builtin_prefetch(&m.points[size_t(m.corner[size_t(f)])]);
        __builtin_prefetch(&m.points[size_t(m.target(f))]);
      }
      const int32_t h = candidates[i].second;
      if (m.live_vertices <= min_vertices) break;
      if (!m.face_alive[size_t(h / 3)]) continue;
      if (squared_length(m, h) >= low2) continue;
      collapsed += collapse_if_valid(m, h, high2, ring_a, ring_b);
    }
    total += collapsed;
    if (collapsed == 0) break;
  }
  return total;
}

int64_t collapse_to_vertex_count(ClosedMesh& m, int64_t target_vertices) {
  constexpr double kNoBound = std::numeric_limits<double>::infinity();
  // A min-heap of (squared length, halfedge), distinct keys, so the order is deterministic. An
  // entry is stale once its edge changed: a collapse moves one vertex, and every edge around it
  // is pushed again with its new length; a popped entry whose length is not its edge's current
  // one is skipped.
  using Entry = std::pair<double, int32_t>;
  std::vector<Entry> heap;
  reserve_in_huge_pages(heap, m.corner.size() / 2);
  for (size_t h = 0; h < m.corner.size(); ++h)
    if (m.face_alive[h / 3] && int32_t(h) < m.opposite[h])
      heap.emplace_back(squared_length(m, int32_t(h)), int32_t(h));
  const auto later = std::greater<Entry>();
  std::make_heap(heap.begin(), heap.end(), later);
  std::vector<int32_t> ring_a, ring_b;
  int64_t collapsed = 0;
  while (!heap.empty() && m.live_vertices > target_vertices) {
    std::pop_heap(heap.begin(), heap.end(), later);
    const auto [l2, h] = heap.back();
    heap.pop_back();
    if (!m.face_alive[size_t(h / 3)] || squared_length(m, h) != l2) continue;
    const int32_t b = m.target(h);
    if (!collapse_if_valid(m, h, kNoBound, ring_a, ring_b)) continue;
    ++collapsed;
    const int32_t first = m.outgoing[size_t(b)];
    for (int32_t k = first;;) {
      const int32_t e = std::min(k, m.opposite[size_t(k)]);
      heap.emplace_back(squared_length(m, e), e);
      std::push_heap(heap.begin(), heap.end(), later);
      k = m.rotate(k);
      if (k == first) break;
    }
  }
  return collapsed;
}

PolygonSoup to_soup(const ClosedMesh& m) {
  PolygonSoup soup;
  std::vector<int32_t> index(m.points.size(), -1);
  soup.points.reserve(size_t(m.live_vertices));
  for (size_t v = 0; v < m.points.size(); ++v)
    if (m.outgoing[v] >= 0) {
      index[v] = int32_t(soup.points.size());
      soup.points.push_back(m.points[v]);
    }
  soup.faces.reserve(size_t(m.live_faces));
  for (size_t f = 0; f < m.face_alive.size(); ++f)
    if (m.face_alive[f])
      soup.faces.push_back({index[size_t(m.corner[3 * f])], index[size_t(m.corner[3 * f + 1])],
                            index[size_t(m.corner[3 * f + 2])]});
  return soup;
}

}  // namespace angiomesh::mesh
