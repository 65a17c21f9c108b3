// junction_probe: meshes the junction patches of a segmented mesh one by one and prints, per
// patch, what mesh_junction did. A developer's tool for the failures the pipeline reports as
// kept_as_triangles_junctions (not installed, not built by default: `ninja junction_probe`).
//
//   junction_probe SEGMENTATION.ply H [SEGMENT…]     (the --intermediates 06-segmentation.ply)
//   junction_probe PATCH.ply H                       (one patch, e.g. written by --dump)
//   options: --dump DIR  writes each probed patch as DIR/patch-<first segment>.ply
//            --max-faces N  skips larger patches (10000, the pipeline's junction_max_faces)
//            --detail    prints the singularities and folded uv triangles of each patch
//            --recombine  meshes by the quad fallback instead (recombine.h) and prints its quads'
//                        angle deviation and irregular vertices; --coarse X, --smooth N,
//                        --pair D, --rescue D, --fold D and --valence W set its coarse_scale,
//                        smoothing_iterations, max_pair_deviation, rescue_pair_deviation,
//                        max_pair_fold and valence_weight; --coarse-max N its
//                        coarse_max_faces (50000), --decimate its decimate_large,
//                        --decimate-scale X its decimate_scale (1.6; the pipeline's is 2),
//                        --greedy-pairs turns its regular_pairs off
//            --write DIR  writes each result mesh as DIR/quads-<first segment>.ply
//            -v          debug log (the recombination's steps and times)
//
// A patch is an edge-connected component of the non-tube faces (junction and endpoint segments
// joined across the interfaces between them, as the pipeline's stage 7 builds them), its faces in
// index order and its vertices in order of first use (segmentation::extract's order), so the
// mesher sees the same patch as in the pipeline. H is the pipeline's target_edge_length (mm).
#include "angiomesh/junctions/cross_field.h"
#include "angiomesh/junctions/cut_graph.h"
#include "angiomesh/junctions/parametrisation.h"
#include "angiomesh/junctions/patch_internal.h"
#include "angiomesh/junctions/junction_mesher.h"
#include "angiomesh/junctions/recombine.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <optional>
#include <cstdlib>
#include <cstdio>
#include <deque>
#include <map>
#include <set>
#include <string>
#include <vector>

namespace {

using namespace angiomesh;

struct Patch {
  std::vector<int32_t> segments;
  TriMesh mesh;
};

std::vector<Patch> patches_of(const PolygonSoup& soup) {
  const auto segment_it = soup.face_ints.find("segment");
  const auto kind_it = soup.face_ints.find("kind");
  const size_t nf = soup.faces.size();
  if (segment_it == soup.face_ints.end() || kind_it == soup.face_ints.end()) {
    Patch p;
    p.mesh = mesh::to_trimesh(soup);
    return {std::move(p)};
  }
  const auto& segment = segment_it->second;
  const auto& kind = kind_it->second;
  std::map<std::pair<int32_t, int32_t>, std::vector<int32_t>> edge_faces;
  for (size_t f = 0; f < nf; ++f) {
    if (kind[f] == 0) continue;
    const auto& face = soup.faces[f];
    for (size_t k = 0; k < face.size(); ++k) {
      const int32_t a = face[k], b = face[(k + 1) % face.size()];
      edge_faces[{std::min(a, b), std::max(a, b)}].push_back(int32_t(f));
    }
  }
  std::vector<int32_t> component(nf, -1);
  std::vector<Patch> out;
  for (size_t f0 = 0; f0 < nf; ++f0) {
    if (kind[f0] == 0 || component[f0] >= 0) continue;
    const int32_t c = int32_t(out.size());
    std::vector<int32_t> faces;
    std::deque<int32_t> queue{int32_t(f0)};
    component[f0] = c;
    while (!queue.empty()) {
      const int32_t f = queue.front();
      queue.pop_front();
      faces.push_back(f);
      const auto& face = soup.faces[size_t(f)];
      for (size_t k = 0; k < face.size(); ++k) {
        const int32_t a = face[k], b = face[(k + 1) % face.size()];
        for (int32_t g : edge_faces[{std::min(a, b), std::max(a, b)}])
          if (component[size_t(g)] < 0) {
            component[size_t(g)] = c;
            queue.push_back(g);
          }
      }
    }
    std::sort(faces.begin(), faces.end());
    Patch p;
    std::set<int32_t> segs;
    std::map<int32_t, TriMesh::VertexHandle> local;
    for (int32_t f : faces) {
      segs.insert(segment[size_t(f)]);
      std::vector<TriMesh::VertexHandle> corners;
      for (int32_t v : soup.faces[size_t(f)]) {
        auto [it, added] = local.try_emplace(v);
        if (added) {
          const auto& q = soup.points[size_t(v)];
          it->second = p.mesh.add_vertex({q.x(), q.y(), q.z()});
        }
        corners.push_back(it->second);
      }
      p.mesh.add_face(corners);
    }
    p.segments.assign(segs.begin(), segs.end());
    out.push_back(std::move(p));
  }
  return out;
}

int64_t boundary_singularities_near(const TriMesh& m, const junctions::CrossField& field) {
  // Interior singular vertices with a boundary vertex as a neighbour.
  int64_t n = 0;
  for (const auto& s : field.singularities) {
    if (s.on_boundary) continue;
    bool near = false;
    for (auto w : m.vv_range(TriMesh::VertexHandle(s.vertex))) near |= m.is_boundary(w);
    n += near;
  }
  return n;
}

// Rings from the boundary per vertex (0 on it), by BFS.
std::vector<int32_t> boundary_rings(const TriMesh& m) {
  std::vector<int32_t> d(m.n_vertices(), -1);
  std::deque<int32_t> q;
  for (auto v : m.vertices())
    if (m.is_boundary(v)) {
      d[size_t(v.idx())] = 0;
      q.push_back(v.idx());
    }
  while (!q.empty()) {
    const int32_t v = q.front();
    q.pop_front();
    for (auto w : m.vv_range(TriMesh::VertexHandle(v)))
      if (d[size_t(w.idx())] < 0) {
        d[size_t(w.idx())] = d[size_t(v)] + 1;
        q.push_back(w.idx());
      }
  }
  return d;
}

// The chain step by step, printing singularities (rings from the boundary, uv of their wedges)
// and the folded uv triangles.
void detail(const TriMesh& input, double h) {
  const TriMesh m = junctions::split_chords(input);
  junctions::CrossFieldOptions fo;
  if (const char* sweeps = std::getenv("PROBE_SWEEPS")) fo.smoothing_sweeps = std::atoi(sweeps);
  const auto field = junctions::cross_field(m, fo);
  const auto cut = junctions::cut_graph(m, field);
  junctions::ParametrisationOptions po;
  po.target_edge_length = h;
  const auto param = junctions::parametrise(m, field, cut, po);
  const auto rings = boundary_rings(m);
  po.rounding = junctions::Rounding::kNone;
  const auto relaxed = junctions::parametrise(m, field, cut, po);
  std::printf("detail: %zu faces, %lld solves (%lld factorised), %lld passes, %lld flipped, "
              "energy %.4g (relaxed %.4g), %.3f s\n",
              m.n_faces(), (long long)param.solves, (long long)param.full_solves,
              (long long)param.stiffening_iterations,
              (long long)param.flipped_faces, param.energy, param.relaxed_energy, param.seconds);
  for (const auto& s : field.singularities) {
    std::printf("  singularity v%d index %+d/4 rings %d uv", s.vertex, s.quarter_turns,
                rings[size_t(s.vertex)]);
    for (size_t w = 0; w < cut.wedge_vertex.size(); ++w)
      if (cut.wedge_vertex[w] == s.vertex)
        std::printf(" (%.3f, %.3f) relaxed (%.3f, %.3f)", param.wedge_uv[w].x(),
                    param.wedge_uv[w].y(), relaxed.wedge_uv[w].x(), relaxed.wedge_uv[w].y());
    std::printf("\n");
  }
  for (auto f : m.faces()) {
    std::array<Eigen::Vector2d, 3> p;
    for (int k = 0; k < 3; ++k) p[size_t(k)] = param.corner_uv[size_t(3 * f.idx() + k)];
    const Eigen::Vector2d a = p[1] - p[0], b = p[2] - p[0];
    const double area = a.x() * b.y() - a.y() * b.x();
    if (area > 0) continue;
    std::printf("  flipped f%d area %.3g:", f.idx(), area);
    size_t k = 0;
    for (auto v : m.fv_range(f)) {
      std::printf(" v%d r%d (%.3f, %.3f)", v.idx(), rings[size_t(v.idx())], p[k].x(), p[k].y());
      ++k;
    }
    std::printf("\n");
  }
  // Per boundary loop: runs of edges on a u = const or v = const iso-line.
  for (const auto& loop : junctions::boundary_loops(m)) {
    std::printf("  loop of %zu:", loop.size());
    int last = -1, run = 0;
    for (size_t i = 0; i <= loop.size(); ++i) {
      int c = -2;
      if (i < loop.size()) {
        const auto hb = m.find_halfedge(TriMesh::VertexHandle(loop[i]),
                                        TriMesh::VertexHandle(loop[(i + 1) % loop.size()]));
        const auto hi = m.opposite_halfedge_handle(hb);
        const auto f = m.face_handle(hi);
        Eigen::Vector2d a, b;
        size_t k = 0;
        for (auto v : m.fv_range(f)) {
          if (v == m.from_vertex_handle(hi)) a = param.corner_uv[size_t(3 * f.idx()) + k];
          if (v == m.to_vertex_handle(hi)) b = param.corner_uv[size_t(3 * f.idx()) + k];
          ++k;
        }
        c = std::abs(a.x() - b.x()) < 1e-9 ? 0 : std::abs(a.y() - b.y()) < 1e-9 ? 1 : -1;
        if (c == last) {
          ++run;
          continue;
        }
      }
      if (last != -3 && run > 0)
        std::printf(" %s%d@v%d", last == 0 ? "u" : last == 1 ? "v" : "?", run,
                    loop[(i + loop.size() - size_t(run)) % loop.size()]);
      last = c;
      run = 1;
    }
    std::printf("\n");
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  std::string dump;
  bool details = false, variants = false;
  if (const auto it = std::find(args.begin(), args.end(), "--variants"); it != args.end()) {
    variants = true;
    args.erase(it);
  }
  size_t max_faces = 10000;  // the pipeline's junction_max_faces default
  for (size_t i = 0; i + 1 < args.size(); ++i)
    if (args[i] == "--max-faces") {
      max_faces = size_t(std::stoll(args[i + 1]));
      args.erase(args.begin() + long(i), args.begin() + long(i) + 2);
      break;
    }
  if (const auto it = std::find(args.begin(), args.end(), "--detail"); it != args.end()) {
    details = true;
    args.erase(it);
  }
  if (const auto it = std::find(args.begin(), args.end(), "-v"); it != args.end()) {
    spdlog::set_level(spdlog::level::debug);
    args.erase(it);
  }
  std::optional<junctions::RecombineOptions> recombine;
  if (const auto it = std::find(args.begin(), args.end(), "--recombine"); it != args.end()) {
    recombine.emplace();
    args.erase(it);
    if (const auto d = std::find(args.begin(), args.end(), "--decimate"); d != args.end()) {
      recombine->decimate_large = true;
      args.erase(d);
    }
    if (const auto d = std::find(args.begin(), args.end(), "--greedy-pairs"); d != args.end()) {
      recombine->regular_pairs = false;
      args.erase(d);
    }
  }
  for (const char* option : {"--coarse", "--smooth", "--pair", "--rescue", "--fold", "--valence",
                             "--coarse-max", "--decimate-scale"})
    for (size_t i = 0; i + 1 < args.size(); ++i)
      if (args[i] == option && recombine) {
        if (args[i] == "--coarse") recombine->coarse_scale = std::stod(args[i + 1]);
        else if (args[i] == "--pair") recombine->max_pair_deviation = std::stod(args[i + 1]);
        else if (args[i] == "--rescue")
          recombine->rescue_pair_deviation = std::stod(args[i + 1]);
        else if (args[i] == "--fold")
          recombine->max_pair_fold = std::stod(args[i + 1]);
        else if (args[i] == "--valence") recombine->valence_weight = std::stod(args[i + 1]);
        else if (args[i] == "--coarse-max") recombine->coarse_max_faces = std::stoll(args[i + 1]);
        else if (args[i] == "--decimate-scale")
          recombine->decimate_scale = std::stod(args[i + 1]);
        else recombine->smoothing_iterations = std::stoi(args[i + 1]);
        args.erase(args.begin() + long(i), args.begin() + long(i) + 2);
        break;
      }
  std::string write;
  for (size_t i = 0; i + 1 < args.size(); ++i)
    if (args[i] == "--write") {
      write = args[i + 1];
      args.erase(args.begin() + long(i), args.begin() + long(i) + 2);
      break;
    }
  for (size_t i = 0; i + 1 < args.size(); ++i)
    if (args[i] == "--dump") {
      dump = args[i + 1];
      args.erase(args.begin() + long(i), args.begin() + long(i) + 2);
      break;
    }
  if (args.size() < 2) {
    std::fprintf(stderr, "usage: junction_probe SEGMENTATION.ply|PATCH.ply H [SEGMENT…] "
                         "[--dump DIR]\n");
    return 2;
  }
  const double h = std::stod(args[1]);
  std::set<int32_t> only;
  for (size_t i = 2; i < args.size(); ++i) only.insert(std::stoi(args[i]));
  const auto patches = patches_of(mesh::read(args[0]));
  int64_t failed = 0, probed = 0;
  double total_seconds = 0, total_param = 0;
  for (const auto& p : patches) {
    if (!only.empty() && (p.segments.empty() || !only.count(p.segments.front()))) continue;
    if (p.mesh.n_faces() > max_faces) continue;
    const auto loops = junctions::boundary_loops(p.mesh);
    if (!dump.empty())
      mesh::write(mesh::to_soup(p.mesh),
                  dump + "/patch-" + std::to_string(p.segments.empty() ? 0 : p.segments[0]) +
                      ".ply");
    std::string segs;
    for (int32_t s : p.segments) segs += (segs.empty() ? "" : ",") + std::to_string(s);
    if (recombine) {
      recombine->target_edge_length = h;
      const auto r = junctions::recombine_junction(p.mesh, loops, *recombine);
      const auto report = mesh::report(mesh::to_soup(r.mesh), nullptr, {false});
      ++probed;
      failed += !r.failure.empty();
      total_seconds += r.stats.seconds;
      std::printf("segments %-8s k %zu faces %6zu -> quads %6lld irregular %5lld angle dev %5.2f "
                  "minJ %6.3f hausdorff %.3f attempts %lld %.3f s %s\n",
                  segs.c_str(), loops.size(), p.mesh.n_faces(), (long long)r.stats.quads,
                  (long long)r.stats.irregular_vertices, report.angle_deviation_mean,
                  r.stats.min_scaled_jacobian, r.stats.hausdorff, (long long)r.stats.attempts,
                  r.stats.seconds, r.failure.empty() ? "ok" : ("FAIL: " + r.failure).c_str());
      if (!write.empty())
        mesh::write(mesh::to_soup(r.mesh),  // by the first segment: a nidus lists 90
                    write + "/quads-" +
                        std::to_string(p.segments.empty() ? 0 : p.segments.front()) + ".ply");
      continue;
    }
    const auto field = junctions::cross_field(p.mesh);
    if (details) detail(p.mesh, h);
    junctions::JunctionOptions options;
    options.target_edge_length = h;
    auto result = junctions::mesh_junction(p.mesh, loops, options);
    if (result.failure.empty()) {
      const auto inverted =
          mesh::report(mesh::to_soup(result.mesh), nullptr, {false}).inverted_faces;
      if (inverted > 0) result.failure = std::to_string(inverted) + " quads concave (report)";
    }
    if (variants && !result.failure.empty()) {
      for (double scale : {0.9, 0.8, 1.1, 1.25, 0.95, 1.05}) {
        options.target_edge_length = h * scale;
        auto r = junctions::mesh_junction(p.mesh, loops, options);
        if (r.failure.empty() &&
            mesh::report(mesh::to_soup(r.mesh), nullptr, {false}).inverted_faces > 0)
          r.failure = "concave";
        std::printf("   h x %.2f: %s\n", scale, r.failure.empty() ? "ok" : r.failure.c_str());
      }
    }
    ++probed;
    failed += !result.failure.empty();
    total_seconds += result.stats.seconds;
    total_param += result.stats.parametrisation_seconds;
    std::printf("segments %-8s k %zu faces %5zu sing %3zu near-boundary %2lld flipped %3lld "
                "quads %4lld minJ %6.3f %.3f s (param %.3f) %s\n",
                segs.c_str(), loops.size(), p.mesh.n_faces(), field.singularities.size(),
                (long long)boundary_singularities_near(p.mesh, field),
                (long long)result.stats.flipped_uv_faces, (long long)result.stats.quads,
                result.stats.min_scaled_jacobian, result.stats.seconds,
                result.stats.parametrisation_seconds,
                result.failure.empty() ? "ok" : ("FAIL: " + result.failure).c_str());
  }
  std::printf("%lld patches, %lld failed, %.2f s (param %.2f s)\n", (long long)probed,
              (long long)failed, total_seconds, total_param);
  return 0;
}
