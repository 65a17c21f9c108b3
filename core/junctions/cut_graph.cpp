#include "angiomesh/junctions/cut_graph.h"

#include "angiomesh/util/error.h"

#include <deque>
#include <numbers>
#include <numeric>

namespace angiomesh::junctions {
namespace {

constexpr double kQuarter = std::numbers::pi / 2;

int32_t corner_of(const TriMesh& mesh, OpenMesh::FaceHandle f, OpenMesh::VertexHandle v) {
  int32_t k = 0;
  for (auto w : mesh.fv_range(f)) {
    if (w == v) return 3 * f.idx() + k;
    ++k;
  }
  throw InternalError("junctions", "cut graph: vertex not in its face");
}

int32_t find(std::vector<int32_t>& parent, int32_t x) {
  while (parent[size_t(x)] != x) x = parent[size_t(x)] = parent[size_t(parent[size_t(x)])];
  return x;
}

class Cutter {
 public:
  Cutter(const TriMesh& mesh, const CrossField& field) : mesh_(mesh) { out_.field = field; }

  CutGraph run() {
    check_input();
    dual_spanning_tree();
    prune();
    comb();
    wedges();
    return std::move(out_);
  }

 private:
  void check_input() {
    if (mesh_.n_faces() == 0) throw InvalidInput("junctions", "cut graph: the patch has no faces");
    if (out_.field.theta.size() != mesh_.n_faces() ||
        out_.field.period_jump.size() != mesh_.n_edges())
      throw InvalidInput("junctions", "cut graph: the cross field was not computed on this patch");
    for (auto f : mesh_.faces())
      for (auto h : mesh_.fh_range(f))
        if (mesh_.is_boundary(mesh_.opposite_halfedge_handle(h))) {
          root_ = f.idx();
          return;
        }
    throw InvalidInput("junctions", "cut graph: the patch has no boundary (a junction has at "
                                    "least one interface)");
  }

  // Breadth-first over faces; every edge the tree does not cross is cut.
  void dual_spanning_tree() {
    out_.cut.assign(mesh_.n_edges(), 1);
    std::vector<char> seen(mesh_.n_faces(), 0);
    std::deque<int32_t> queue{root_};
    seen[size_t(root_)] = 1;
    size_t reached = 1;
    while (!queue.empty()) {
      const auto f = OpenMesh::FaceHandle(queue.front());
      queue.pop_front();
      for (auto h : mesh_.fh_range(f)) {
        const auto g = mesh_.face_handle(mesh_.opposite_halfedge_handle(h));
        if (!g.is_valid() || seen[size_t(g.idx())]) continue;
        seen[size_t(g.idx())] = 1;
        ++reached;
        out_.cut[size_t(mesh_.edge_handle(h).idx())] = 0;
        queue.push_back(g.idx());
      }
    }
    if (reached != mesh_.n_faces())
      throw InvalidInput("junctions", "cut graph: the patch is not connected (" +
                                          std::to_string(reached) + " of " +
                                          std::to_string(mesh_.n_faces()) + " faces reached)");
  }

  // Removes dangling cut edges whose free end is neither a singularity nor on the boundary.
  void prune() {
    std::vector<char> keep(mesh_.n_vertices(), 0);
    for (const auto& s : out_.field.singularities) keep[size_t(s.vertex)] = 1;
    std::vector<int32_t> degree(mesh_.n_vertices(), 0);
    for (auto e : mesh_.edges())
      if (out_.cut[size_t(e.idx())]) {
        ++degree[size_t(e.v0().idx())];
        ++degree[size_t(e.v1().idx())];
      }
    std::deque<int32_t> queue;
    for (auto v : mesh_.vertices())
      if (degree[size_t(v.idx())] == 1 && !keep[size_t(v.idx())]) queue.push_back(v.idx());
    while (!queue.empty()) {
      const auto v = OpenMesh::VertexHandle(queue.front());
      queue.pop_front();
      if (degree[size_t(v.idx())] != 1 || mesh_.is_boundary(v)) continue;
      for (auto h : mesh_.voh_range(v)) {
        const auto e = mesh_.edge_handle(h);
        if (!out_.cut[size_t(e.idx())]) continue;
        out_.cut[size_t(e.idx())] = 0;
        --degree[size_t(v.idx())];
        const auto w = mesh_.to_vertex_handle(h);
        if (--degree[size_t(w.idx())] == 1 && !keep[size_t(w.idx())]) queue.push_back(w.idx());
        break;
      }
    }
    for (auto e : mesh_.edges())
      out_.cut_edges += out_.cut[size_t(e.idx())] && !mesh_.is_boundary(e);
  }

  // Quarter turns per face so that the period jump is 0 across the edge each face is reached by.
  void comb() {
    auto& field = out_.field;
    std::vector<char> seen(mesh_.n_faces(), 0);
    std::deque<int32_t> queue{root_};
    seen[size_t(root_)] = 1;
    while (!queue.empty()) {
      const auto f = OpenMesh::FaceHandle(queue.front());
      queue.pop_front();
      for (auto h : mesh_.fh_range(f)) {
        const auto e = mesh_.edge_handle(h);
        const auto g = mesh_.face_handle(mesh_.opposite_halfedge_handle(h));
        if (!g.is_valid() || seen[size_t(g.idx())] || out_.cut[size_t(e.idx())]) continue;
        seen[size_t(g.idx())] = 1;
        const int32_t f0 = mesh_.face_handle(mesh_.halfedge_handle(e, 0)).idx();
        const double jump = field.theta[size_t(mesh_.face_handle(mesh_.halfedge_handle(e, 1)).idx())] +
                            field.transport[size_t(e.idx())] - field.theta[size_t(f0)];
        const double p = std::round(jump / kQuarter);
        field.theta[size_t(g.idx())] += (g.idx() == f0 ? p : -p) * kQuarter;
        queue.push_back(g.idx());
      }
    }
    update_jumps_and_singularities(mesh_, field);
    out_.rotation.resize(mesh_.n_edges());
    for (size_t e = 0; e < mesh_.n_edges(); ++e)
      out_.rotation[e] = ((field.period_jump[e] % 4) + 4) % 4;
  }

  // Corners of one vertex joined across uncut edges form a wedge.
  void wedges() {
    const int32_t corners = int32_t(3 * mesh_.n_faces());
    std::vector<int32_t> parent(static_cast<size_t>(corners));
    std::iota(parent.begin(), parent.end(), 0);
    for (auto e : mesh_.edges()) {
      if (mesh_.is_boundary(e) || out_.cut[size_t(e.idx())]) continue;
      const auto f0 = mesh_.face_handle(mesh_.halfedge_handle(e, 0));
      const auto f1 = mesh_.face_handle(mesh_.halfedge_handle(e, 1));
      for (auto v : {e.v0(), e.v1()}) {
        const int32_t a = find(parent, corner_of(mesh_, f0, v));
        const int32_t b = find(parent, corner_of(mesh_, f1, v));
        if (a != b) parent[size_t(std::max(a, b))] = std::min(a, b);
      }
    }
    out_.corner_wedge.assign(size_t(corners), -1);
    std::vector<int32_t> wedge_of_root(size_t(corners), -1);
    for (auto f : mesh_.faces()) {
      int32_t k = 0;
      for (auto v : mesh_.fv_range(f)) {
        const int32_t c = 3 * f.idx() + k++;
        const int32_t r = find(parent, c);
        if (wedge_of_root[size_t(r)] < 0) {
          wedge_of_root[size_t(r)] = int32_t(out_.wedge_vertex.size());
          out_.wedge_vertex.push_back(v.idx());
        }
        out_.corner_wedge[size_t(c)] = wedge_of_root[size_t(r)];
      }
    }
  }

  const TriMesh& mesh_;
  CutGraph out_;
  int32_t root_ = 0;
};

}  // namespace

CutGraph cut_graph(const TriMesh& patch, const CrossField& field) {
  return Cutter(patch, field).run();
}

TriMesh cut_open(const TriMesh& patch, const CutGraph& cut) {
  TriMesh disk;
  std::vector<TriMesh::VertexHandle> vertices;
  vertices.reserve(cut.wedge_vertex.size());
  for (int32_t v : cut.wedge_vertex)
    vertices.push_back(disk.add_vertex(patch.point(OpenMesh::VertexHandle(v))));
  for (auto f : patch.faces()) {
    const size_t c = 3 * size_t(f.idx());
    disk.add_face(vertices[size_t(cut.corner_wedge[c])], vertices[size_t(cut.corner_wedge[c + 1])],
                  vertices[size_t(cut.corner_wedge[c + 2])]);
  }
  return disk;
}

}  // namespace angiomesh::junctions
